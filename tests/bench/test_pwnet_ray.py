"""``--backend ray``: sweeps and evaluations as Ray tasks, exactly once, the same as local.

The Ray tests start a local Ray instance of 2 CPUs (no dashboard) once for the module and shut
it down at the end; they are skipped, with the reason, where the ray extra is not installed
(``pip install -e '.[ray]'``; CI installs it).
"""

from __future__ import annotations

import functools
import json
import os
import signal
import sys
from collections import Counter
from pathlib import Path

import pytest

from core.bench import ablate as ablate_mod
from core.bench.ablate import AblateConfig, ablate, point_path, ppa_discover
from core.bench.backend import RAY_MISSING, LocalBackend, Resources, check_backend, make_backend
from core.bench.config import EvaluateConfig
from core.bench.eval_parts import part_path
from core.bench.evaluation import evaluate
from core.errors import PPAError
from core.threads import set_threads
from ppa_viewer.cli import main

VALUES = ("2", "3", "4")
KILLED = 3  # the point whose first attempt kills its own worker


def killing_discover(task, dcfg, marks: str):
    """PPA discovery that, on its first attempt for m = KILLED, SIGKILLs its own process."""
    marks_dir = Path(marks)
    Path(marks_dir, f"call-{dcfg.m}-{os.getpid()}-{len(list(marks_dir.iterdir()))}").write_text("")
    first = not Path(marks_dir, f"killed-{dcfg.m}").exists()
    if dcfg.m == KILLED and first:
        Path(marks_dir, f"killed-{dcfg.m}").write_text(str(os.getpid()))
        os.kill(os.getpid(), signal.SIGKILL)
    return ppa_discover(task, dcfg)


def _sweep(run, **kw) -> AblateConfig:
    base = dict(param="m", values=VALUES, epochs=1, trainings=2, episodes=2, pwnet_epochs=1,
                workers=1, progress=False, parallel_episodes=2)
    base.update(kw)
    return AblateConfig(run=run, **base)


def _numbers(point: dict) -> dict:
    """What a point computes (not when, where or how fast)."""
    return {"reward": point["reward"], "fidelity": point["fidelity"],
            "returns": [t["returns"] for t in point["trainings"]],
            "lengths": [t["lengths"] for t in point["trainings"]],
            "fid": [t["fidelity"] for t in point["trainings"]],
            "loss": [t["final_loss"] for t in point["trainings"]],
            "prototypes": [t["prototypes"] for t in point["trainings"]],
            "discovery_seeds": point["discovery_seeds"], "stability": point["stability"]}


@pytest.fixture(scope="module")
def ray_cluster():
    ray = pytest.importorskip("ray", reason=f"the ray extra is not installed ({RAY_MISSING})")
    # "local": a fresh instance even where `ray start` left one on this machine
    ray.init(address="local", num_cpus=2, include_dashboard=False, log_to_driver=False,
             configure_logging=False)
    yield ray
    ray.shutdown()


@pytest.fixture
def two_runs(cp_master, tmp_path):
    import shutil

    runs = tmp_path / "local", tmp_path / "ray"
    for r in runs:
        shutil.copytree(cp_master, r)
    return runs


@pytest.mark.slow
def test_ray_sweep_survives_a_killed_worker_and_matches_local(ray_cluster, two_runs, tmp_path,
                                                              monkeypatch):
    local_run, ray_run = two_runs
    writes: Counter = Counter()
    real_write = ablate_mod.atomic_write_json

    def counting_write(path, obj):
        writes[Path(path)] += 1
        real_write(path, obj)

    monkeypatch.setattr(ablate_mod, "atomic_write_json", counting_write)
    local = ablate(_sweep(local_run), discover=ppa_discover)
    marks = tmp_path / "marks"
    marks.mkdir()
    cfg = _sweep(ray_run, backend="ray", max_retries=2)
    res = ablate(cfg, discover=functools.partial(killing_discover, marks=str(marks)))
    # the worker of m=3 died once, in its first training's discovery, and Ray reran the task;
    # the others ran once: one discovery per training (2 trainings, seeds 0 and 1)
    calls = Counter(int(p.name.split("-")[1]) for p in marks.iterdir() if p.name.startswith("call-"))
    assert (marks / f"killed-{KILLED}").exists() and calls == {2: 2, 3: 3, 4: 2}
    # every point exactly once: one file each, written once, by the driver
    stored = sorted(p.name for p in (ray_run / "ablate" / "m").glob("m=*.json"))
    assert stored == [f"m={v}.json" for v in VALUES]
    assert [writes[point_path(cfg, int(v))] for v in VALUES] == [1, 1, 1]
    assert sorted(res["computed"]) == [2, 3, 4]
    csv = (ray_run / "ablate" / "m" / "results.csv").read_text().splitlines()[1:]
    assert sorted(line.split(",")[0] for line in csv) == list(VALUES)
    # the same numbers as the local sweep, stored JSON against stored JSON
    for v in VALUES:
        a = json.loads(point_path(_sweep(local_run), int(v)).read_text())
        b = json.loads(point_path(cfg, int(v)).read_text())
        assert _numbers(a) == _numbers(b), v
        assert a["backend"]["name"] == "local" and b["backend"]["name"] == "ray"
        assert b["backend"]["cpus_per_task"] == 1 and b["threads"]["requested"] == 1
        assert b["threads"]["torch"] == 1
    assert [p["reward"] for p in local["points"]] == [p["reward"] for p in res["points"]]
    # the run moves between backends: local resumes the Ray sweep without recomputing
    again = ablate(_sweep(ray_run), discover=ppa_discover)
    assert again["computed"] == [] and len(again["points"]) == 3


@pytest.mark.slow
def test_ray_evaluate_matches_local_and_resumes_across_backends(ray_cluster, two_runs,
                                                                monkeypatch):
    local_run, ray_run = two_runs
    kw = dict(method="heuristic", trainings=2, episodes=2, epochs=1, parallel_episodes=2,
              progress=False)
    local = evaluate(EvaluateConfig(run=local_run, **kw))
    assert not part_path(local_run, "heuristic", 0).parent.exists()  # parts go once written
    # an interrupted local evaluation: training 0 stored, then finished on Ray
    import core.bench.evaluation as ev

    monkeypatch.setattr(ev, "clear_parts", lambda run, method: None)
    evaluate(EvaluateConfig(run=ray_run, **{**kw, "trainings": 1}))
    assert part_path(ray_run, "heuristic", 0).exists()
    monkeypatch.undo()
    remote = evaluate(EvaluateConfig(run=ray_run, backend="ray", **kw))
    assert remote["backend"]["name"] == "ray" and remote["backend"]["resumed_trainings"] == [0]
    assert remote["config"]["backend"] == "ray"
    for key in ("reward", "fidelity"):
        assert remote[key] == local[key]
    for a, b in zip(local["trainings"], remote["trainings"]):
        assert (a["returns"], a["fidelity"], a["prototypes"]) == (b["returns"], b["fidelity"],
                                                                  b["prototypes"])
    assert not part_path(ray_run, "heuristic", 0).parent.exists()


@pytest.mark.slow
def test_ray_task_declaring_more_cpus_than_a_node_is_refused(ray_cluster, cp_run):
    with pytest.raises(PPAError, match="--threads 3: each Ray task declares that many CPUs"):
        ablate(_sweep(cp_run, values=("2",), backend="ray", threads=3), discover=ppa_discover)
    with pytest.raises(PPAError, match="--gpus-per-task 1: the Ray cluster has no GPU"):
        ablate(_sweep(cp_run, values=("2",), backend="ray", gpus_per_task=1.0),
               discover=ppa_discover)
    set_threads(1)  # the refused call set 3 in this process


def test_unknown_backend_is_refused(cp_run, capsys):
    with pytest.raises(PPAError, match=r"unknown --backend 'foo'; choose one of local, ray"):
        check_backend("foo")
    with pytest.raises(PPAError, match="unknown --backend 'foo'"):
        ablate(_sweep(cp_run, backend="foo"), discover=ppa_discover)
    with pytest.raises(PPAError, match="unknown --backend 'foo'"):
        evaluate(EvaluateConfig(run=cp_run, method="heuristic", backend="foo", progress=False))
    assert main(["ablate", str(cp_run), "--param", "m", "--values", "2", "--backend", "foo"]) == 2
    assert "unknown --backend 'foo'" in capsys.readouterr().err


def test_address_without_ray_backend_is_refused(cp_run):
    with pytest.raises(PPAError, match="--address joins a Ray cluster: it needs --backend ray"):
        ablate(_sweep(cp_run, address="127.0.0.1:6379"), discover=ppa_discover)
    with pytest.raises(PPAError, match="needs --backend ray"):
        evaluate(EvaluateConfig(run=cp_run, address="auto", progress=False))


def test_unreachable_address_is_refused_quickly(cp_run):
    pytest.importorskip("ray", reason=f"the ray extra is not installed ({RAY_MISSING})")
    with pytest.raises(PPAError, match=r"--address 127\.0\.0\.1:1: no Ray cluster answers there"):
        make_backend("ray", "127.0.0.1:1")
    with pytest.raises(PPAError, match="is not HOST:PORT"):
        make_backend("ray", "head-without-port")
    with pytest.raises(PPAError, match="no Ray cluster answers"):
        evaluate(EvaluateConfig(run=cp_run, method="heuristic", backend="ray",
                                address="127.0.0.1:1", progress=False))


def test_bad_retries_and_gpus_are_refused(cp_run):
    pytest.importorskip("ray", reason=f"the ray extra is not installed ({RAY_MISSING})")
    with pytest.raises(PPAError, match="--max-retries must be a whole number >= 0, got -1"):
        ablate(_sweep(cp_run, backend="ray", max_retries=-1), discover=ppa_discover)
    with pytest.raises(PPAError, match="--gpus-per-task must be >= 0, got -1"):
        ablate(_sweep(cp_run, backend="ray", gpus_per_task=-1.0), discover=ppa_discover)


def test_missing_ray_says_how_to_install_it(cp_run, monkeypatch):
    monkeypatch.setitem(sys.modules, "ray", None)  # import ray -> ImportError
    with pytest.raises(PPAError, match=r"install the ray extra: pip install -e '\.\[ray\]'"):
        evaluate(EvaluateConfig(run=cp_run, method="heuristic", backend="ray", progress=False))


def test_local_backend_yields_every_item_once_with_errors_reported():
    out = sorted(LocalBackend(1).map_unordered(_half, [2, 4, 0], Resources()),
                 key=lambda o: o.index)
    assert [o.value for o in out] == [1.0, 2.0, None]
    assert out[2].error.startswith("ZeroDivisionError")


def _half(x: int) -> float:
    return x / x * x / 2
