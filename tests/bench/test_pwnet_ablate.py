"""ppa ablate: resumable, parallel sweeps (with an injected, fast discovery function)."""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np
import pytest

from core.bench.ablate import AblateConfig, ablate, parse_values, point_path, ppa_discover
from core.errors import PPAError
from core.pwnet.prototypes import Prototypes

CALLS: list = []


def fake_discover(task, dcfg) -> Prototypes:
    """Stand-in for PPA: the m-th training sample of every class, as a dataset row (records
    each call)."""
    CALLS.append(dcfg.m)
    rows = task.train_rows
    lab = task.ds.labels[rows]
    idx = [int(rows[np.flatnonzero(lab == c)[dcfg.m]]) for c in range(task.n_classes)]
    return Prototypes(np.asarray(idx), np.arange(task.n_classes), "ppa")


def crashing_discover(ds, dcfg) -> Prototypes:
    """Dies on m = 3, as a crash or a kill in the middle of a sweep would."""
    if dcfg.m == 3:
        raise RuntimeError("simulated crash")
    return fake_discover(ds, dcfg)


def marker_discover(ds, dcfg) -> Prototypes:
    """For worker processes: leave a file per call (a list would stay in the child)."""
    Path(os.environ["PW_ABLATE_MARKS"], f"{os.getpid()}-{dcfg.m}").write_text("")
    return fake_discover(ds, dcfg)


def _cfg(run, values, **kw):
    base = dict(param="m", values=values, trainings=1, episodes=1, pwnet_epochs=1, workers=1,
                progress=False)
    base.update(kw)
    return AblateConfig(run=run, **base)


def test_interrupted_ablation_resumes_without_recomputing(cp_run):
    CALLS.clear()
    cfg = _cfg(cp_run, ("2", "3", "4"))
    with pytest.raises(PPAError, match=r"1 of 3 points failed.*m=3.*simulated crash.*rerun"):
        ablate(cfg, discover=crashing_discover)
    assert point_path(cfg, 2).exists() and point_path(cfg, 4).exists()
    assert not point_path(cfg, 3).exists()
    stamp = {v: point_path(cfg, v).stat().st_mtime_ns for v in (2, 4)}
    CALLS.clear()
    res = ablate(cfg, discover=fake_discover)
    assert CALLS == [3] and res["computed"] == [3]
    assert {v: point_path(cfg, v).stat().st_mtime_ns for v in (2, 4)} == stamp
    assert [p["settings"]["value"] for p in res["points"]] == [2, 3, 4]
    csv = Path(res["csv"]).read_text().splitlines()
    assert csv[0].startswith("m,reward_mean,reward_se") and len(csv) == 4
    assert Path(res["plot"]).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    # other settings are not "finished": they are recomputed
    CALLS.clear()
    ablate(_cfg(cp_run, ("2",), episodes=2), discover=fake_discover)
    assert CALLS == [2]
    point = json.loads(point_path(cfg, 2).read_text())
    assert point["settings"]["episodes"] == 2 and point["discovery"]["m"] == 2


@pytest.mark.slow
def test_ablation_runs_points_in_processes(cp_run, tmp_path, monkeypatch):
    marks_dir = tmp_path / "marks"
    marks_dir.mkdir()
    monkeypatch.setenv("PW_ABLATE_MARKS", str(marks_dir))
    res = ablate(_cfg(cp_run, ("2", "5"), workers=2), discover=marker_discover)
    assert sorted(res["computed"]) == [2, 5]
    marks = sorted(p.name for p in marks_dir.iterdir())
    assert len(marks) == 2 and len({m.split("-")[0] for m in marks}) == 2  # two processes
    assert {p["settings"]["value"] for p in res["points"]} == {2, 5}


@pytest.mark.slow
def test_ablation_with_the_real_discovery(cp_run):
    res = ablate(_cfg(cp_run, ("0.95",), param="gamma", epochs=1), discover=ppa_discover)
    p = res["points"][0]
    assert p["discovery"]["gamma"] == 0.95 and p["discovery"]["epochs"] == 1
    assert len(p["trainings"][0]["prototypes"]) == 2


def test_bad_ablation_arguments(cp_run, tmp_path):
    with pytest.raises(PPAError, match="cannot ablate 'lr_x'.*m, gamma, n_alpha"):
        parse_values("lr_x", ("1",))
    with pytest.raises(PPAError, match="not a valid int for m"):
        parse_values("m", ("2.5",))
    with pytest.raises(PPAError, match="duplicates"):
        parse_values("T", ("0.9", "0.90"))
    assert parse_values("T", ("0.8", "0.9")) == [0.8, 0.9]
    with pytest.raises(PPAError, match="invalid"):
        ablate(_cfg(cp_run, ("0",)), discover=fake_discover)
    bad = _cfg(cp_run, ("2",))
    bad.parallel_episodes = 0
    with pytest.raises(PPAError, match="--parallel-episodes must be at least 1, got 0"):
        ablate(bad, discover=fake_discover)
    with pytest.raises(PPAError, match="no dataset"):
        ablate(_cfg(tmp_path / "none", ("2",)), discover=fake_discover)


SEEN: list = []


def recording_discover(task, dcfg) -> Prototypes:
    SEEN.append(len(task.train_rows))
    out = fake_discover(task, dcfg)
    assert not np.isin(out.indices, task.held_rows).any()
    return out


def test_sweep_discovery_sees_the_training_rows_only(cp_run):
    """The one split holds for sweeps too: discovery is handed the run's training rows."""
    from core.pwnet.task import load_task

    SEEN.clear()
    cfg = _cfg(cp_run, ("2",))
    ablate(cfg, discover=recording_discover)
    task = load_task(cp_run, cfg.holdout, None)
    assert SEEN == [len(task.train_rows)] and len(task.held_rows) > 0


def seeded_discover(task, dcfg) -> Prototypes:
    """Stand-in for PPA whose prototypes depend on the seed: class c's (m + seed // 2)-th
    training sample, so seeds 0 and 1 agree and seed 2 differs."""
    rows = task.train_rows
    lab = task.ds.labels[rows]
    idx = [int(rows[np.flatnonzero(lab == c)[dcfg.m + dcfg.seed // 2]]) for c in range(task.n_classes)]
    return Prototypes(np.asarray(idx), np.arange(task.n_classes), "ppa")


def _rows(training) -> dict[int, int]:
    return {int(p["class"]): int(p["index"]) for p in training["prototypes"]}


def test_each_training_of_a_point_has_its_own_discovery_seed(cp_run):
    """Training t trains on discovery seed seed + t (an independent call gives the same rows);
    stability and the distinct sets agree with a naive count."""
    from core.pwnet.task import load_task

    cfg = _cfg(cp_run, ("2",), trainings=3, seed=0)
    p = ablate(cfg, discover=seeded_discover)["points"][0]
    task = load_task(cp_run, cfg.holdout, None)
    assert p["discovery_seeds"] == [0, 1, 2] and p["settings"]["discovery_seeds"] == "per-training"
    for t, tr in enumerate(p["trainings"]):
        assert tr["seed"] == t and tr["discovery_seed"] == t
        want = seeded_discover(task, type("C", (), {"m": 2, "seed": t})())
        assert _rows(tr) == dict(zip(want.labels.tolist(), want.indices.tolist(), strict=True))
    sets = [_rows(tr) for tr in p["trainings"]]
    distinct = {tuple(sorted(s.items())) for s in sets}
    Z = task.ds.latents.astype(np.float64)
    r = np.sqrt(((Z - Z.mean(0)) ** 2).sum(1).mean())
    same, dist = [], []
    for a in range(3):
        for b in range(a + 1, 3):
            for c in sets[a]:
                same.append(sets[a][c] == sets[b][c])
                dist.append(np.linalg.norm(Z[sets[a][c]] - Z[sets[b][c]]) / r)
    st = p["stability"]
    assert st["distinct_sets"] == len(distinct) == 2 and st["seeds"] == 3
    assert st["overlap"] == pytest.approx(np.mean(same)) == pytest.approx(1 / 3)
    assert st["z_distance"] == pytest.approx(np.mean(dist)) and st["pairs"] == len(same)
    csv = Path(ablate(cfg, discover=seeded_discover)["csv"]).read_text().splitlines()
    assert csv[0].endswith("stability_overlap,stability_z_distance,distinct_sets")
    assert csv[1].endswith(f"{st['overlap']},{st['z_distance']},2")


def test_a_point_of_the_old_protocol_is_recomputed(cp_run):
    """A stored point without per-training discovery seeds is not taken as finished."""
    cfg = _cfg(cp_run, ("2",))
    ablate(cfg, discover=fake_discover)
    path = point_path(cfg, 2)
    old = json.loads(path.read_text())
    del old["settings"]["discovery_seeds"]
    path.write_text(json.dumps(old))
    CALLS.clear()
    # the point is not taken; its training, stored under the protocol's settings, is
    assert ablate(cfg, discover=fake_discover)["computed"] == [2] and CALLS == []
    path.write_text(json.dumps(old))
    import shutil

    shutil.rmtree(cp_run / "ablate" / "shared")
    assert ablate(cfg, discover=fake_discover)["computed"] == [2] and CALLS == [2]


def test_paper_grid(cp_run):
    from core.bench.ablate import PAPER_GRID, sweep_values

    assert sweep_values(_cfg(cp_run, (), paper_grid=True)) == PAPER_GRID["m"] == tuple("2345678")
    assert {k: len(v) for k, v in PAPER_GRID.items()} == {
        "m": 7, "gamma": 5, "n_beta": 6, "n_alpha": 6, "T": 6, "delta": 7, "alpha": 7, "eps": 5,
        "prototypes_per_class": 5}
    for param, vals in PAPER_GRID.items():
        parse_values(param, vals)
    with pytest.raises(PPAError, match="not both"):
        sweep_values(_cfg(cp_run, ("2",), paper_grid=True))
    with pytest.raises(PPAError, match="paper sweeps"):
        sweep_values(_cfg(cp_run, (), param="lr", paper_grid=True))


@pytest.mark.slow
def test_per_training_seeds_with_the_real_discovery(cp_run):
    """Training t's prototypes are those of an independent ``discover`` call with seed t."""
    import dataclasses

    from core.bench.ablate import _discovery_config
    from core.pwnet.sources.ppa import discover
    from core.pwnet.task import load_task

    cfg = _cfg(cp_run, ("0.95",), param="gamma", epochs=1, trainings=2)
    p = ablate(cfg, discover=ppa_discover)["points"][0]
    task = load_task(cp_run, cfg.holdout, None)
    dcfg = _discovery_config(cfg, 0.95, "cpu", task.prototypes_per_class)
    for t, tr in enumerate(p["trainings"]):
        want = discover(task, dataclasses.replace(dcfg, seed=t))
        assert tr["discovery_seed"] == t
        assert _rows(tr) == dict(zip(want.labels.tolist(), want.indices.tolist(), strict=True))


SEEDS: list = []


def seed_crash_discover(task, dcfg) -> Prototypes:
    """Records each discovery seed; dies on seed 1 while PW_ABLATE_CRASH is set."""
    SEEDS.append(dcfg.seed)
    if dcfg.seed == 1 and os.environ.get("PW_ABLATE_CRASH"):
        raise RuntimeError("simulated crash")
    return seeded_discover(task, dcfg)


def test_a_point_stopped_mid_way_resumes_at_its_next_training(cp_run, monkeypatch):
    from core.bench.ablate import parts_dir

    cfg = _cfg(cp_run, ("2",), trainings=3)
    monkeypatch.setenv("PW_ABLATE_CRASH", "1")
    SEEDS.clear()
    with pytest.raises(PPAError, match="1 of 1 points failed.*simulated crash"):
        ablate(cfg, discover=seed_crash_discover)
    assert SEEDS == [0, 1] and not point_path(cfg, 2).exists()
    assert sorted(p.name for p in parts_dir(cfg, 2).iterdir()) == ["training=0.json"]
    monkeypatch.delenv("PW_ABLATE_CRASH")
    SEEDS.clear()
    p = ablate(cfg, discover=seed_crash_discover)["points"][0]
    assert SEEDS == [1, 2]  # training 0 was kept
    assert [tr["discovery_seed"] for tr in p["trainings"]] == [0, 1, 2]
    assert p["stability"]["distinct_sets"] == 2 and not parts_dir(cfg, 2).exists()


def test_one_training_has_no_stability_and_the_csv_still_reads(cp_run):
    from core.bench.figures import read_sweeps

    cfg = _cfg(cp_run, ("2",))
    p = ablate(cfg, discover=seeded_discover)["points"][0]
    assert p["stability"]["overlap"] is None and p["stability"]["distinct_sets"] == 1
    assert "NaN" not in point_path(cfg, 2).read_text()
    [row] = read_sweeps(cp_run)["m"]
    assert np.isnan(row["stability_overlap"]) and row["distinct_sets"] == 1


def test_default_points_share_the_runs_discovery_seeds(cp_run):
    """A point at the run's own discovery config takes seed s from RUN/discovery (s = 0) or
    the RUN/discovery_seeds cache (fitted once, then read), with the very prototypes a fresh
    fit gives; any other value fits afresh and caches nothing."""
    import dataclasses

    from core.discovery.run import read_discovery_config
    from core.pwnet.sources.ppa import discover
    from core.pwnet.task import load_task
    from ppa_viewer.cli import main

    assert main(["discover", str(cp_run), "--epochs", "1", "--no-progress"]) == 0
    task = load_task(cp_run)
    base = read_discovery_config(cp_run)
    for seed in (0, 1):
        dcfg = dataclasses.replace(base, seed=seed, device="cpu")
        got = ppa_discover(task, dcfg)
        fresh = discover(task, dcfg)
        np.testing.assert_array_equal(got.indices, fresh.indices)
        np.testing.assert_array_equal(got.labels, fresh.labels)
    assert [p.name for p in (cp_run / "discovery_seeds").iterdir()] == ["seed=1.json"]
    other = dataclasses.replace(base, seed=2, gamma=0.5)
    ppa_discover(task, other)
    assert not (cp_run / "discovery_seeds" / "seed=2.json").exists()


def test_one_setting_reached_by_two_sweeps_is_computed_once(cp_run):
    """m = 3 and gamma = 0.99 are both the default setting: the second sweep takes the first's
    training from RUN/ablate/shared/ and discovers nothing; a non-default value still does."""
    from core.discovery import DiscoveryConfig

    d = DiscoveryConfig()
    CALLS.clear()
    a = ablate(_cfg(cp_run, (str(d.m),)), discover=fake_discover)["points"][0]
    assert CALLS == [d.m]
    b = ablate(_cfg(cp_run, (repr(d.gamma),), param="gamma"), discover=fake_discover)["points"][0]
    assert CALLS == [d.m]  # nothing discovered again
    assert b["reward"] == a["reward"] and b["settings"]["param"] == "gamma"
    assert b["trainings"][0]["returns"] == a["trainings"][0]["returns"]
    ablate(_cfg(cp_run, ("0.5",), param="gamma"), discover=fake_discover)
    assert CALLS == [d.m, d.m]  # gamma = 0.5 is a setting of its own
