"""The stable PPA source: each class grounded at the consensus of S discovery seeds."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from core.pwnet.sources import ppa_stable
from core.pwnet.sources.ppa import for_seed
from core.pwnet.task import load_task
from ppa_viewer.cli import main

from ..conftest import private_copy


@pytest.fixture
def run(acro_discovered, tmp_path) -> Path:
    return private_copy(acro_discovered, tmp_path)


def naive_consensus(task, seeds):
    """From the formula: mean of the seeds' class-c prototypes in z, nearest training state of c."""
    Z = task.ds.latents.astype(np.float64)
    out = {}
    for c in range(task.n_classes):
        pts = []
        for s in seeds:
            p, _ = for_seed(task, s)
            pts += [Z[i] for i, cl in zip(p.indices, p.labels, strict=True) if cl == c]
        train_c = [i for i in task.train_rows if task.ds.labels[i] == c]
        if not pts or not train_c:
            continue
        m = np.mean(pts, axis=0)
        out[c] = min(train_c, key=lambda i: (float(np.sum((Z[i] - m) ** 2)), i))
    return out


@pytest.mark.slow
def test_consensus_matches_its_naive_twin_and_groups_follow_the_seed(run: Path) -> None:
    task = load_task(run)
    for group in (0, 1):
        got = ppa_stable.select(task, seed=group)
        seeds = list(range(group * ppa_stable.GROUP, (group + 1) * ppa_stable.GROUP))
        assert got.meta["discovery_seeds"] == seeds
        assert dict(zip(got.labels.tolist(), got.indices.tolist(), strict=True)) == \
            naive_consensus(task, seeds)
        assert not np.isin(got.indices, task.held_rows).any()  # training states only
        assert all(v >= 0 for v in got.meta["seed_spread"].values())
    assert sorted(p.name for p in (run / "discovery_seeds").iterdir()) == \
        [f"seed={s}.json" for s in sorted(range(1, 10), key=str)]


def test_one_seed_consensus_is_that_seeds_prototype_snapped(run: Path) -> None:
    task = load_task(run)
    one = ppa_stable.consensus(task, [0])
    disc = json.loads((run / "discovery" / "prototypes.json").read_text())
    assert sorted(zip(one.labels.tolist(), one.indices.tolist(), strict=True)) == \
        sorted((p["class"], p["index"]) for p in disc if p["index"] >= 0)


@pytest.mark.slow
def test_pwnet_and_evaluate_take_the_stable_source(run: Path) -> None:
    assert main(["pwnet", str(run), "--prototypes", "ppa-stable", "--epochs", "1"]) == 0
    pset = json.loads((run / "pwnet" / "ppa-stable" / "prototypes.json").read_text())
    assert pset["source"] == "ppa-stable"
    assert pset["source_config"]["meta"]["discovery_seeds"] == [0, 1, 2, 3, 4]
    assert main(["evaluate", str(run), "--method", "ppa-stable", "--trainings", "2",
                 "--episodes", "1", "--epochs", "1", "--no-progress"]) == 0
    ev = json.loads((run / "eval" / "ppa-stable.json").read_text())
    seeds = [t["prototype_set"]["source_config"]["meta"]["discovery_seeds"] for t in ev["trainings"]]
    assert seeds == [[0, 1, 2, 3, 4], [5, 6, 7, 8, 9]]
