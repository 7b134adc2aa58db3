"""PPA's training t uses discovery seed t: its ± includes discovery, as random's and PW-Net*'s do."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from core.discovery import PPA
from core.discovery.run import read_discovery_config
from core.pwnet.task import load_task
from ppa_viewer.cli import main

from ..conftest import private_copy

EVAL = ["--trainings", "3", "--episodes", "1", "--epochs", "1", "--parallel-episodes", "1",
        "--no-progress"]


@pytest.fixture
def run(acro_discovered, tmp_path) -> Path:
    return private_copy(acro_discovered, tmp_path)


def _naive_seed(run: Path, seed: int) -> list[tuple[int, int]]:
    """PPA refitted by hand on X[train] with the run's config and ``seed``; (class, row) pairs."""
    import dataclasses

    task = load_task(run)
    train = task.train_rows
    cfg = dataclasses.replace(read_discovery_config(run), seed=seed)
    est = PPA(cfg).fit(task.ds.latents[train], task.ds.labels[train], task.n_classes,
                       progress=False)
    return sorted((int(c), int(train[i])) for i, c in zip(est.prototypes_, est.prototype_labels_)
                  if i >= 0)


def _pairs(training: dict) -> list[tuple[int, int]]:
    return sorted((int(p["class"]), int(p["index"])) for p in training["prototypes"]
                  if not p.get("filled"))


@pytest.mark.slow
def test_training_t_uses_discovery_seed_t_and_the_seeds_are_cached(run: Path) -> None:
    assert main(["evaluate", str(run), "--method", "ppa", *EVAL]) == 0
    ev = json.loads((run / "eval" / "ppa.json").read_text())
    tr = ev["trainings"]
    assert [t["discovery_seed"] for t in tr] == [0, 1, 2]
    assert [t["discovery_from"] for t in tr] == ["RUN/discovery", "fitted", "fitted"]
    assert ev["config"]["discovery_seeds"] == "per-training"
    disc = json.loads((run / "discovery" / "prototypes.json").read_text())
    assert _pairs(tr[0]) == sorted((p["class"], p["index"]) for p in disc if p["index"] >= 0)
    for t in (1, 2):  # each seed's prototypes are PPA's own with that seed, on the training rows
        assert _pairs(tr[t]) == _naive_seed(run, t)
        assert (run / "discovery_seeds" / f"seed={t}.json").exists()
    assert len({tuple(_pairs(t)) for t in tr}) >= 2  # the seeds do move prototypes here
    (run / "eval" / "ppa.json").unlink()
    assert main(["evaluate", str(run), "--method", "ppa", *EVAL]) == 0
    again = json.loads((run / "eval" / "ppa.json").read_text())["trainings"]
    assert [t["discovery_from"] for t in again] == ["RUN/discovery", "cache", "cache"]
    assert [_pairs(t) for t in again] == [_pairs(t) for t in tr]
    assert [t["returns"] for t in again] == [t["returns"] for t in tr]


@pytest.mark.slow
def test_fixed_uses_the_runs_discovery_for_every_training(run: Path) -> None:
    assert main(["evaluate", str(run), "--method", "ppa", "--discovery-seeds", "fixed", *EVAL]) == 0
    tr = json.loads((run / "eval" / "ppa.json").read_text())["trainings"]
    assert len({tuple(_pairs(t)) for t in tr}) == 1 and "discovery_seed" not in tr[0]
    assert not (run / "discovery_seeds").exists()


def test_a_stale_cached_seed_is_refitted(run: Path) -> None:
    from core.pwnet.sources.ppa import for_seed

    task = load_task(run)
    first, how = for_seed(task, 5)
    assert how == {"discovery_seed": 5, "discovery_from": "fitted"}
    assert for_seed(task, 5)[1]["discovery_from"] == "cache"
    path = run / "discovery_seeds" / "seed=5.json"
    doc = json.loads(path.read_text())
    doc["key"]["config"]["epochs"] = 999  # made with another config: not this run's seed 5
    path.write_text(json.dumps(doc))
    again, how = for_seed(task, 5)
    assert how["discovery_from"] == "fitted"
    np.testing.assert_array_equal(again.indices, first.indices)


def test_an_unknown_rule_is_one_line(run: Path, capsys) -> None:
    assert main(["evaluate", str(run), "--method", "ppa", "--discovery-seeds", "each"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "unknown --discovery-seeds 'each'" in err[0]


@pytest.mark.slow
def test_fit_seeds_fills_the_cache_evaluate_reads(run: Path, capsys) -> None:
    """``backlog --fit-seeds RUN 3`` caches seeds 2 and 1 (highest first), each PPA's own with
    that seed, and ``ppa evaluate`` then takes them from the cache instead of fitting."""
    from core.bench.backlog import main as backlog

    assert backlog(["--fit-seeds", str(run), "3"]) == 0
    out = capsys.readouterr().out
    assert out.index("seed 2 fitted") < out.index("seed 1 fitted")
    for s in (1, 2):
        doc = json.loads((run / "discovery_seeds" / f"seed={s}.json").read_text())
        assert sorted((int(p["class"]), int(p["index"])) for p in doc["prototypes"]
                      if int(p["index"]) >= 0) == _naive_seed(run, s)
    assert backlog(["--fit-seeds", str(run), "3"]) == 0  # all cached: nothing fitted
    assert "fitted" not in capsys.readouterr().out
    assert main(["evaluate", str(run), "--method", "ppa", *EVAL]) == 0
    tr = json.loads((run / "eval" / "ppa.json").read_text())["trainings"]
    assert [t["discovery_from"] for t in tr] == ["RUN/discovery", "cache", "cache"]


@pytest.mark.parametrize("args", [["RUN", "x"], ["RUN", "0"], ["NOPE", "3"]])
def test_fit_seeds_refuses_bad_arguments(run: Path, tmp_path: Path, capsys, args) -> None:
    from core.bench.backlog import main as backlog

    where = {"RUN": str(run), "NOPE": str(tmp_path / "nope")}[args[0]]
    assert backlog(["--fit-seeds", where, args[1]]) == 2
    assert capsys.readouterr().err == (
        f"error: --fit-seeds needs a run with a discovery ({where}/discovery/config.json) and a "
        f"positive seed count N, got {where} {args[1]!r}\n")
