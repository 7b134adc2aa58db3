"""Per-prototype trust: naive twins of the formulas, and ``ppa trust`` on a real run."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from core.bench.prototype_trust import coverage_purity, seed_support, typicality
from ppa_viewer.cli import main

from ..conftest import private_copy

# -- naive twins, straight from the formulas ----------------------------------------------------

def naive_seed_support(P, labels, rows, seed_sets, Z, rho):
    agree, same = [], []
    for p, c, r in zip(P, labels, rows, strict=True):
        a = s = 0
        for s_rows, s_labels in seed_sets:
            ds = [np.linalg.norm(np.asarray(p, float) - np.asarray(Z[q], float))
                  for q, cq in zip(s_rows, s_labels, strict=True) if cq == c]
            a += bool(ds) and min(ds) <= rho
            s += any(q == r for q, cq in zip(s_rows, s_labels, strict=True) if cq == c)
        agree.append(a)
        same.append(s)
    return np.array(agree), np.array(same)


def naive_typicality(P, labels, Zt, yt):
    out = []
    for p, c in zip(P, labels, strict=True):
        Zc = [z for z, y in zip(Zt, yt, strict=True) if y == c]
        if not Zc:
            out.append(np.nan)
            continue
        mu = np.mean(Zc, axis=0)
        dp = np.linalg.norm(p - mu)
        out.append(np.mean([np.linalg.norm(z - mu) >= dp - 1e-12 * (1 + dp) for z in Zc]))
    return np.array(out)


def naive_coverage_purity(P, labels, Zh, yh):
    near = [int(np.argmin([np.sum((z - p) ** 2) for p in P])) for z in Zh]
    cov, pur = [], []
    for k, c in enumerate(labels):
        mine = [j == k for j, y in zip(near, yh, strict=True) if y == c]
        cov.append(np.mean(mine) if mine else np.nan)
        claimed = [y == c for j, y in zip(near, yh, strict=True) if j == k]
        pur.append(np.mean(claimed) if claimed else np.nan)
    return np.array(cov), np.array(pur)


def _data(seed: int, n: int = 120, d: int = 5, C: int = 3):
    rng = np.random.default_rng(seed)
    Z = rng.normal(size=(n, d))
    y = rng.integers(0, C, n)
    rows = np.array([int(np.flatnonzero(y == c)[0]) for c in range(C)])
    sets = [(rng.choice(n, C + 1, replace=False), rng.integers(0, C, C + 1)) for _ in range(4)]
    sets.append((rows.copy(), np.arange(C)))  # one seed grounds the very same rows
    return Z, y, rows, sets


@pytest.mark.parametrize("seed", [0, 1, 2])
@pytest.mark.parametrize("rho", [0.0, 0.5, 2.0, np.inf])
def test_seed_support_matches_its_naive_twin(seed, rho):
    Z, y, rows, sets = _data(seed)
    got = seed_support(Z[rows], np.arange(3), rows, sets, Z, rho)
    want = naive_seed_support(Z[rows], np.arange(3), rows, sets, Z, rho)
    np.testing.assert_array_equal(got[0], want[0])
    np.testing.assert_array_equal(got[1], want[1])
    assert (got[1] >= 1).all() and (got[0] >= got[1]).all()  # the same row is within any rho


def test_seed_support_degenerate_inputs():
    Z = np.zeros((4, 2))
    a, s = seed_support(Z[[0]], np.array([0]), np.array([0]), [], Z, 0.1)
    assert a.tolist() == [0] and s.tolist() == [0]  # no seeds
    a, s = seed_support(Z[[0]], np.array([0]), np.array([0]),
                        [(np.array([], int), np.array([], int)), (np.array([1]), np.array([1]))],
                        Z, 0.1)
    assert a.tolist() == [0] and s.tolist() == [0]  # an empty seed, a seed of another class only
    a, _ = seed_support(Z[[0]], np.array([0]), np.array([0]), [(np.array([3]), np.array([0]))],
                        Z, 0.0)
    assert a.tolist() == [1]  # identical points agree at radius 0


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_typicality_and_coverage_match_their_naive_twins(seed):
    Z, y, rows, _ = _data(seed)
    train, held = np.arange(0, 80), np.arange(80, 120)
    P = Z[rows]
    np.testing.assert_allclose(typicality(P, np.arange(3), Z[train], y[train]),
                               naive_typicality(P, np.arange(3), Z[train], y[train]))
    got = coverage_purity(P, np.arange(3), Z[held], y[held])
    want = naive_coverage_purity(P, np.arange(3), Z[held], y[held])
    np.testing.assert_allclose(got[0], want[0])
    np.testing.assert_allclose(got[1], want[1])


def test_typicality_and_coverage_degenerate_inputs():
    Z = np.ones((6, 3))  # every state the same
    t = typicality(Z[[0, 1]], np.array([0, 2]), Z, np.zeros(6, int))
    assert t[0] == 1.0 and np.isnan(t[1])  # a tie is typical; a class with no state is nan
    cov, pur = coverage_purity(Z[[0, 1]], np.array([0, 1]), Z[:0], np.zeros(0, int))
    assert np.isnan(cov).all() and np.isnan(pur).all()  # no held-out states
    cov, pur = coverage_purity(Z[[0, 1]], np.array([0, 1]), Z, np.zeros(6, int))
    assert cov.tolist()[0] == 1.0 and np.isnan(cov[1]) and np.isnan(pur[1])  # ties: lowest j


def test_the_central_state_is_typical_and_the_far_one_is_not():
    rng = np.random.default_rng(0)
    Z = rng.normal(size=(500, 4))
    far = int(np.argmax(np.linalg.norm(Z - Z.mean(0), axis=1)))
    near = int(np.argmin(np.linalg.norm(Z - Z.mean(0), axis=1)))
    t = typicality(Z[[near, far]], np.array([0, 0]), Z, np.zeros(500, int))
    assert t[0] == 1.0 and t[1] == pytest.approx(1 / 500)


# -- ppa trust on a real Acrobot run ------------------------------------------------------------

@pytest.fixture(scope="module")
def acro_sets(acro_discovered, tmp_path_factory) -> Path:
    """The discovered Acrobot run with heuristic and random PW-Nets."""
    run = private_copy(acro_discovered, tmp_path_factory.mktemp("trust"))
    for src in ("heuristic", "random"):
        assert main(["pwnet", str(run), "--prototypes", src, "--epochs", "1"]) == 0
    return run


@pytest.fixture
def acro(acro_sets, tmp_path) -> Path:
    return private_copy(acro_sets, tmp_path)


@pytest.mark.slow
def test_trust_is_stored_beside_every_prototype(acro: Path, capsys) -> None:
    before = json.loads((acro / "discovery" / "prototypes.json").read_text())
    assert main(["trust", str(acro), "--seeds", "3"]) == 0
    out = capsys.readouterr().out
    assert "seeds" in out and "pwnet/heuristic" in out
    disc = json.loads((acro / "discovery" / "prototypes.json").read_text())
    assert [(r["class"], r["index"]) for r in disc] == [(r["class"], r["index"]) for r in before]
    for r in disc:
        t = r["trust"]
        assert t["seeds"] == 3 and 1 <= t["seeds_agreeing"] <= 3  # seed 0 is the set itself
        assert t["same_state_seeds"] >= 1 and 0 < t["typicality"] <= 1
    heur = json.loads((acro / "pwnet" / "heuristic" / "prototypes.json").read_text())
    assert all(r["trust"]["seeds"] == 1 for r in heur["prototypes"])  # deterministic
    assert all(r["trust"]["typicality"] == 1.0 for r in heur["prototypes"])  # nearest the mean
    doc = json.loads((acro / "eval" / "trust.json").read_text())
    assert set(doc["sets"]) == {"ppa", "pwnet/heuristic", "pwnet/random"}
    seeds = sorted(p.name for p in (acro / "discovery_seeds").iterdir())
    assert seeds == ["seed=1.json", "seed=2.json"]  # seed 0 is RUN/discovery
    mtimes = [p.stat().st_mtime_ns for p in sorted((acro / "discovery_seeds").iterdir())]
    assert main(["trust", str(acro), "--seeds", "3", "--sources", "ppa"]) == 0
    assert [p.stat().st_mtime_ns for p in sorted((acro / "discovery_seeds").iterdir())] == mtimes
    again = json.loads((acro / "discovery" / "prototypes.json").read_text())
    assert [r["trust"] for r in again] == [r["trust"] for r in disc]  # same seeds, same figures


@pytest.mark.parametrize(("argv", "message"), [
    (["--seeds", "0"], "--seeds must be at least 1, got 0"),
    (["--radius", "0"], "--radius must lie in (0, 2]"),
    (["--fill-missing", "all"], "unknown --fill-missing 'all'"),
    (["--sources", "nothing"], "no prototype set to measure"),
])
def test_bad_arguments_are_one_line(acro: Path, capsys, argv, message) -> None:
    assert main(["trust", str(acro), *argv]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and message in err[0], err
