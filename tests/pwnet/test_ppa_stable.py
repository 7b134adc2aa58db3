"""The stable PPA source: S discovery seeds vote among fixed candidate states of each class."""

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


def naive_candidates(Z, rows, m):
    """From the formula: k-means centres (random_state 0) of the class, each snapped to its
    nearest class row not taken by an earlier centre."""
    from sklearn.cluster import KMeans

    k = min(m, len({tuple(z) for z in Z[rows]}))
    if k <= 1:
        return [int(rows[0])]
    centres = KMeans(n_clusters=k, n_init=4, random_state=0).fit(Z[rows]).cluster_centers_
    out = []
    for mu in centres:
        best = min((i for i in rows if int(i) not in out),
                   key=lambda i: (float(np.sum((Z[i] - mu) ** 2)), list(rows).index(i)))
        out.append(int(best))
    return out


def naive_vote(task, seeds):
    """Each seed's class-c prototype votes for its nearest candidate; most votes wins, ties to
    the candidate nearest the seeds' mean, then the lower row (K = 1)."""
    Z = task.ds.latents.astype(np.float64)
    out = {}
    for c in range(task.n_classes):
        rows = np.array([i for i in task.train_rows if task.ds.labels[i] == c])
        pts = []
        for s in seeds:
            p, _ = for_seed(task, s)
            pts += [Z[i] for i, cl in zip(p.indices, p.labels, strict=True) if cl == c]
        if not pts or len(rows) == 0:
            continue
        cand = naive_candidates(Z, rows, ppa_stable.CANDIDATES)
        votes = {k: 0 for k in cand}
        for q in pts:
            votes[min(cand, key=lambda k: float(np.sum((q - Z[k]) ** 2)))] += 1
        m = np.mean(pts, axis=0)
        out[c] = min(cand, key=lambda k: (-votes[k], float(np.sum((Z[k] - m) ** 2)), k))
    return out


@pytest.mark.slow
def test_vote_matches_its_naive_twin_and_groups_follow_the_seed(run: Path) -> None:
    task = load_task(run)
    S = ppa_stable.GROUP
    for group in (0, 1):
        got = ppa_stable.select(task, seed=group)
        seeds = list(range(group * S, (group + 1) * S))
        assert got.meta["discovery_seeds"] == seeds
        assert got.meta["design"] == ppa_stable.design()
        assert dict(zip(got.labels.tolist(), got.indices.tolist(), strict=True)) == \
            naive_vote(task, seeds)
        assert not np.isin(got.indices, task.held_rows).any()  # training states only
        assert all(v >= 0 for v in got.meta["seed_spread"].values())
        assert all(1 <= v[0] <= S for v in got.meta["votes"].values())
    assert sorted(p.name for p in (run / "discovery_seeds").iterdir()) == \
        [f"seed={s}.json" for s in sorted(range(1, 2 * S), key=str)]


def test_candidates_are_distinct_class_rows_whatever_the_seeds(run: Path) -> None:
    """Step 1 involves no seed: the same rows for any seed group, all of the class."""
    task = load_task(run)
    Z = task.ds.latents.astype(np.float64)
    for c in range(task.n_classes):
        rows = task.train_rows[task.ds.labels[task.train_rows] == c]
        if len(rows) == 0:
            continue
        got = ppa_stable.candidates(Z, rows, 3)
        assert got.tolist() == naive_candidates(Z, rows, 3)
        assert len(set(got.tolist())) == len(got) and np.isin(got, rows).all()


@pytest.mark.parametrize("points, want", [
    ([[0.0, 0.0], [0.1, 0.0], [5.0, 5.0]], [0]),  # a majority
    ([[4.9, 5.0]], [2]),                           # one voter
    ([[0.0, 0.0], [5.0, 5.0]], [2]),               # a tie: the candidate nearest the mean (2.5,2.5)
])
def test_vote_on_hand_made_points(points, want) -> None:
    Z = np.array([[0.0, 0.0], [10.0, 0.0], [4.0, 4.0]])
    got, votes = ppa_stable.vote(Z, np.array([0, 1, 2]), np.array(points), K=1)
    assert got == want and votes[0] >= 1


def test_degenerate_class_of_identical_states_gives_its_first_row() -> None:
    Z = np.ones((5, 3))
    assert ppa_stable.candidates(Z, np.array([3, 1, 4]), 3).tolist() == [3]


@pytest.mark.slow
def test_pwnet_and_evaluate_take_the_stable_source(run: Path) -> None:
    assert main(["pwnet", str(run), "--prototypes", "ppa-stable", "--epochs", "1"]) == 0
    pset = json.loads((run / "pwnet" / "ppa-stable" / "prototypes.json").read_text())
    assert pset["source"] == "ppa-stable"
    assert pset["source_config"]["meta"]["discovery_seeds"] == [0, 1, 2]
    assert main(["evaluate", str(run), "--method", "ppa-stable", "--trainings", "2",
                 "--episodes", "1", "--epochs", "1", "--no-progress"]) == 0
    ev = json.loads((run / "eval" / "ppa-stable.json").read_text())
    seeds = [t["prototype_set"]["source_config"]["meta"]["discovery_seeds"] for t in ev["trainings"]]
    assert seeds == [[0, 1, 2], [3, 4, 5]]


@pytest.mark.slow
def test_quality_measures_the_stable_source_over_disjoint_seed_groups(run: Path, capsys) -> None:
    assert main(["quality", str(run), "--sources", "ppa-stable", "--stability-seeds", "2",
                 "--random-draws", "2", "--deletion-draws", "0", "--epochs", "1"]) == 0
    q = json.loads((run / "eval" / "quality.json").read_text())
    st = q["sources"]["ppa-stable"]["stability"]
    S = ppa_stable.GROUP
    assert st["discovery_seed_groups"] == [list(range(S)), list(range(S, 2 * S))]
    assert 0 <= st["overlap"] <= 1 and st["pairs"] >= 1
    assert f"2 disjoint groups of {S} discovery seeds (0..{2 * S - 1})" in capsys.readouterr().out


def test_the_design_is_recorded_and_keys_stored_trainings(tmp_path, monkeypatch):
    """A stored ppa-stable training of another vote design is another training (not reused)."""
    from core.bench.eval_parts import inputs_fingerprint

    (tmp_path / "dataset").mkdir()
    (tmp_path / "dataset" / "manifest.json").write_text("{}")
    now = inputs_fingerprint(tmp_path, "ppa-stable")
    assert ppa_stable.design() == f"{ppa_stable.GROUP}x{ppa_stable.CANDIDATES}"
    monkeypatch.setattr(ppa_stable, "CANDIDATES", ppa_stable.CANDIDATES + 1)
    assert inputs_fingerprint(tmp_path, "ppa-stable") != now
    assert inputs_fingerprint(tmp_path, "ppa") == inputs_fingerprint(tmp_path, "ppa")
    assert ppa_stable.meta_design({"discovery_seeds": [4, 5, 6], "candidates_per_prototype": 3}) == "3x3"
    assert ppa_stable.meta_design({}) is None
