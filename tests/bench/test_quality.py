"""Explanation-quality measures against naive twins written from their formulas, a planted
sanity check, and the ``ppa quality`` command on a real run."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from core.bench.quality import (
    coverage,
    deletion,
    nearest_prototype,
    prototype_agreement,
    stability,
)

# -- naive twins ---------------------------------------------------------------------------


def naive_nearest(Z, P):
    out = []
    for z in Z:
        best, arg = math.inf, -1
        for j, p in enumerate(P):
            d = sum((float(a) - float(b)) ** 2 for a, b in zip(z, p, strict=True))
            if d < best:
                best, arg = d, j
        out.append(arg)
    return out


def naive_agreement(Z, y, P, PL):
    j = naive_nearest(Z, P)
    return sum(PL[j[i]] == y[i] for i in range(len(Z))) / len(Z)


def naive_coverage(Z, y, P, PL, C):
    j = naive_nearest(Z, P)
    per = []
    for c in range(C):
        idx = [i for i in range(len(Z)) if y[i] == c]
        per.append(None if not idx else sum(PL[j[i]] == c for i in idx) / len(idx))
    vals = [v for v in per if v is not None]
    return per, sum(vals) / len(vals)


def naive_deletion_discrete(S, W):
    changed, drop = 0, 0.0
    for s in S:
        logits = [sum(s[j] * W[j][o] for j in range(len(s))) for o in range(len(W[0]))]
        a = max(range(len(logits)), key=lambda o: (logits[o], -o))
        k = max(range(len(s)), key=lambda j: (s[j] * W[j][a], -j))
        after = [logits[o] - s[k] * W[k][o] for o in range(len(logits))]
        a2 = max(range(len(after)), key=lambda o: (after[o], -o))
        changed += a2 != a

        def soft(v, o):
            m = max(v)
            return math.exp(v[o] - m) / sum(math.exp(x - m) for x in v)

        drop += soft(logits, a) - soft(after, a)
    return changed / len(S), drop / len(S)


def naive_stability(sets, Z):
    mean = Z.mean(0)
    r = math.sqrt(sum(float(((z - mean) ** 2).sum()) for z in Z) / len(Z))
    same, dist = [], []
    for a in range(len(sets)):
        for b in range(a + 1, len(sets)):
            for c in sets[a]:
                if c in sets[b]:
                    same.append(sets[a][c] == sets[b][c])
                    dist.append(math.sqrt(float(((Z[sets[a][c]] - Z[sets[b][c]]) ** 2).sum())) / r)
    return sum(same) / len(same), sum(dist) / len(dist)


# -- agreement with the twins on random and degenerate inputs -------------------------------

CASES = {
    "random": dict(n=60, k=5, d=4, dup=False),
    "one_prototype": dict(n=20, k=1, d=3, dup=False),
    "duplicate_prototypes": dict(n=30, k=4, d=2, dup=True),  # exact ties: lowest j wins
    "one_state": dict(n=1, k=3, d=5, dup=False),
}


def make_case(n, k, d, dup, seed=0):
    rng = np.random.default_rng(seed)
    Z = rng.normal(size=(n, d))
    P = rng.normal(size=(k, d))
    if dup:
        P[1] = P[0]
        Z[:5] = P[0]  # states exactly on a prototype
    C = 3
    return Z, rng.integers(0, C, n), P, rng.integers(0, C, k), C


@pytest.mark.parametrize("case", list(CASES))
def test_nearest_agreement_and_coverage_equal_the_naive_twins(case):
    Z, y, P, PL, C = make_case(**CASES[case])
    assert nearest_prototype(Z, P).tolist() == naive_nearest(Z, P)
    assert prototype_agreement(Z, y, P, PL) == pytest.approx(naive_agreement(Z, y, P, PL))
    per, mean = naive_coverage(Z, y, P, PL, C)
    got = coverage(Z, y, P, PL, C)
    assert got["per_class"] == pytest.approx(per) and got["mean"] == pytest.approx(mean)


@pytest.mark.parametrize("seed", [0, 1, 2])
@pytest.mark.parametrize("per_class", [1, 3])
def test_discrete_deletion_equals_the_naive_twin(seed, per_class):
    rng = np.random.default_rng(seed)
    C = 4
    labels = np.repeat(np.arange(C), per_class)
    W = np.eye(C)[labels]  # PW-Net's fixed W' for discrete actions
    S = np.log((rng.exponential(2.0, (50, len(labels))) + 1) / 1e-5)  # positive, like sim
    change, drop = naive_deletion_discrete(S.tolist(), W.tolist())
    got = deletion(S, W, "discrete")
    assert got["change_rate"] == pytest.approx(change) and got["score_drop"] == pytest.approx(drop)


def test_box_deletion_removes_the_largest_term():
    S = np.array([[2.0, 0.5], [0.1, 3.0]])
    W = np.array([[1.0, 0.0], [0.0, -1.0]])
    got = deletion(S, W, "box", squash=np.tanh, classes=lambda a: np.abs(a).argmax(1))
    # state 0 loses prototype 0: tanh([2, -0.5]) -> tanh([0, -0.5]); class 0 -> 1
    # state 1 loses prototype 1: tanh([0.1, -3]) -> tanh([0.1, 0]);  class 1 -> 0
    want = (((np.tanh([2, -0.5]) - np.tanh([0, -0.5])) ** 2).sum()
            + ((np.tanh([0.1, -3]) - np.tanh([0.1, 0])) ** 2).sum()) / 2
    assert got == {"change_rate": 1.0, "score_drop": pytest.approx(want)}


def test_box_deletion_needs_its_squash():
    with pytest.raises(ValueError, match="needs squash and classes"):
        deletion(np.ones((2, 2)), np.eye(2), "box")


def test_stability_equals_the_naive_twin():
    rng = np.random.default_rng(3)
    Z = rng.normal(size=(40, 3))
    sets = [{0: 1, 1: 5, 2: 9}, {0: 1, 1: 6}, {0: 2, 1: 5, 2: 9}]
    overlap, dist = naive_stability(sets, Z)
    got = stability(sets, Z)
    assert got["overlap"] == pytest.approx(overlap) and got["z_distance"] == pytest.approx(dist)
    assert stability([{0: 3}, {0: 3}], Z) == {"overlap": 1.0, "z_distance": 0.0, "pairs": 1}
    assert math.isnan(stability([{0: 3}], Z)["overlap"])  # one seed: nothing to compare


def test_a_planted_good_set_beats_random_prototypes():
    """Overlapping, elongated classes: the state nearest each class mean explains the class
    better than a random member of it (which is often out in the tail)."""
    rng = np.random.default_rng(0)
    C, n = 3, 400
    centres = np.array([[0.0, 0.0], [2.5, 0.0], [1.2, 2.2]])
    Z = np.concatenate([c + rng.normal(size=(n, 2)) * [1.5, 0.6] for c in centres])
    y = np.repeat(np.arange(C), n)
    good = np.array([int(np.argmin(((Z - Z[y == c].mean(0)) ** 2).sum(1))) for c in range(C)])
    labels = np.arange(C)
    g_agree = prototype_agreement(Z, y, Z[good], labels)
    g_cov = coverage(Z, y, Z[good], labels, C)["mean"]
    rand_agree, rand_cov = [], []
    for s in range(30):
        r = np.random.default_rng(100 + s)
        rows = np.array([r.choice(np.flatnonzero(y == c)) for c in range(C)])
        rand_agree.append(prototype_agreement(Z, y, Z[rows], labels))
        rand_cov.append(coverage(Z, y, Z[rows], labels, C)["mean"])
    assert g_agree > np.mean(rand_agree) + 0.05 and g_agree > np.percentile(rand_agree, 80)
    assert g_cov > np.mean(rand_cov) + 0.05


# -- the command on a real run ---------------------------------------------------------------

POLICY = Path(__file__).resolve().parents[2] / "assets" / "policies" / "CartPole-v1"


@pytest.fixture(scope="module")
def small_run(tmp_path_factory) -> Path:
    from core.data.config import CollectConfig
    from core.data.dataset import collect_run
    from core.discovery.config import DiscoverConfig
    from core.discovery.run import discover_run

    run = tmp_path_factory.mktemp("quality") / "run"
    collect_run(CollectConfig(policy=POLICY, out=run, steps=1500, n_envs=4, frames=False,
                              progress=False))
    discover_run(DiscoverConfig(run=run, epochs=2, progress=False))
    return run


@pytest.mark.slow
def test_quality_command_measures_every_source(small_run, capsys):
    from ppa_viewer.cli import main

    assert main(["quality", str(small_run), "--stability-seeds", "2", "--stability-epochs", "1",
                 "--epochs", "1"]) == 0
    table = capsys.readouterr().out
    res = json.loads((small_run / "eval" / "quality.json").read_text())
    assert set(res["sources"]) == {"ppa", "heuristic", "kmeans", "learned", "random"}
    for src, e in res["sources"].items():
        assert f"| {src} |" in table
        assert 0.0 <= e["agreement"] <= 1.0 and 0.0 <= e["coverage"]["mean"] <= 1.0
        assert 0.0 <= e["deletion"]["change_rate"] <= 1.0
        assert e["stability"]["seeds"] == 2 and 0.0 <= e["stability"]["overlap"] <= 1.0
    assert res["sources"]["heuristic"]["stability"]["overlap"] == 1.0  # deterministic source
    # (a) and (d) again by the naive twins, from the stored prototypes on the held-out rows
    # split anew, in z and (the run has a discovery) in h_theta
    from core.pwnet.task import load_task

    task = load_task(small_run, res["holdout"])
    held, ds = task.held_rows, task.ds
    assert len(held) == res["held_out_states"] > 0
    E = np.load(small_run / "discovery" / "embedding.npy")
    y = ds.labels[held]
    for src, e in res["sources"].items():
        idx = [r["index"] for r in e["prototypes"]]
        PL = [r["class"] for r in e["prototypes"]]
        assert PL == [int(ds.labels[i]) for i in idx] or src == "kmeans", src
        for space, key in ((ds.latents, ""), (E, "_embedding")):
            assert e["agreement" + key] == naive_agreement(space[held], y, space[idx], PL), (src, key)
            per, mean = naive_coverage(space[held], y, space[idx], PL, task.n_classes)
            assert e["coverage" + key]["per_class"] == per
            assert e["coverage" + key]["mean"] == pytest.approx(mean, rel=1e-12)
    assert res["threads"]["requested"] == 1
    assert res["provenance"]["packages"]["torch"] and "commit" in res["provenance"]["code"]


@pytest.mark.parametrize(("args", "message"), [
    (["--sources", "nope"], "--sources: unknown prototype source(s) ['nope']"),
    (["--stability-seeds", "-1"], "--stability-seeds and --epochs must be >= 0, got -1"),
])
def test_quality_refuses_bad_arguments(tmp_path, args, message, capsys):
    """Refused before the run is read (an empty folder here: no run to collect first)."""
    from ppa_viewer.cli import main

    assert main(["quality", str(tmp_path), *args]) == 2
    assert message in capsys.readouterr().err


def test_docs_quality_regenerates_byte_for_byte():
    """docs/quality.md is exactly what its documented command makes from docs/quality/*.json."""
    from core.bench.quality_doc import build

    root = Path(__file__).resolve().parents[2] / "docs"
    if not list((root / "quality").glob("*.json")):
        pytest.skip("no committed quality results")
    assert (root / "quality.md").read_text() == build(root / "quality")


def test_quality_doc_command(tmp_path):
    from core.bench.quality_doc import main

    res = {"env_id": "Fake-v0", "held_out_states": 3, "sources": {"ppa": {
        "agreement": 0.5, "coverage": {"mean": 0.25}, "deletion": {"change_rate": 1.0,
                                                                    "score_drop": 0.1}}}}
    (tmp_path / "Fake-v0.json").write_text(json.dumps(res))
    assert main([str(tmp_path), str(tmp_path / "q.md")]) == 0
    text = (tmp_path / "q.md").read_text()
    assert "## Fake-v0" in text and "| ppa | 0.500 | 1.000 | 0.100 | – | – | 0.250 | – | – |" in text
    assert main([str(tmp_path)]) == 2
