"""Explanation-quality measures against naive twins written from their formulas, a planted
sanity check, and the ``ppa quality`` command on a real run."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from core.bench.quality import (
    band,
    coverage,
    deletion,
    nearest_prototype,
    percentile_among,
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


def _finite(draws):
    return [float(x) for x in draws if x is not None and not math.isnan(x)]


def naive_percentile(v, draws):
    xs = _finite(draws)
    if v is None or math.isnan(v) or not xs:
        return None
    below = sum(1 for x in xs if x < v)
    ties = sum(1 for x in xs if x == v)
    return (below + ties / 2) / len(xs)


def naive_quantile(xs, q):
    """Linear interpolation between order statistics at rank (n - 1) q / 100."""
    s = sorted(xs)
    h = (len(s) - 1) * q / 100
    lo = math.floor(h)
    hi = min(lo + 1, len(s) - 1)
    return s[lo] + (h - lo) * (s[hi] - s[lo])


def naive_band(draws):
    xs = _finite(draws)
    n = len(xs)
    if n == 0:
        return {"n": 0, "mean": None, "sd": None, "p2.5": None, "p50": None, "p97.5": None}
    mean = sum(xs) / n
    sd = math.sqrt(sum((x - mean) ** 2 for x in xs) / (n - 1)) if n > 1 else None
    return {"n": n, "mean": mean, "sd": sd, "p2.5": naive_quantile(xs, 2.5),
            "p50": naive_quantile(xs, 50), "p97.5": naive_quantile(xs, 97.5)}


def _approx(d):
    return {k: v if v is None else pytest.approx(v, rel=1e-12, abs=1e-15) for k, v in d.items()}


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


BAND_CASES = {
    "random": np.random.default_rng(5).normal(size=100).tolist(),
    "ties": [0.0, 1.0, 1.0, 1.0, 2.0, 2.0, 3.0, 0.0],
    "all_equal": [0.25] * 7,
    "one_draw": [0.4],
    "two_draws": [0.9, 0.1],
    "with_gaps": [0.3, None, float("nan"), 0.7, 0.5],
    "none_finite": [None, float("nan")],
    "empty": [],
}


@pytest.mark.parametrize("case", list(BAND_CASES))
def test_percentile_and_band_equal_the_naive_twins(case):
    draws = BAND_CASES[case]
    xs = _finite(draws)
    probes = [*xs, *(x + 1e-9 for x in xs), -1e9, 1e9, 0.0, 1.0, 0.25, None, float("nan")]
    want = [naive_percentile(v, draws) for v in probes]
    got = percentile_among(probes, draws)
    assert got == [None if w is None else pytest.approx(w, rel=1e-12) for w in want]
    assert band(draws) == _approx(naive_band(draws))


def test_percentile_and_band_on_degenerate_draws_by_hand():
    # ties count half: 2 below, 3 equal of 8 -> (2 + 1.5) / 8
    assert percentile_among([1.0], BAND_CASES["ties"]) == [3.5 / 8]
    # every draw equal: exactly on them is the middle, above is 1, below 0
    assert percentile_among([0.25, 0.3, 0.2], [0.25] * 7) == [0.5, 1.0, 0.0]
    assert band([0.25] * 7) == {"n": 7, "mean": 0.25, "sd": 0.0, "p2.5": 0.25, "p50": 0.25,
                                "p97.5": 0.25}
    # one draw: no sd, every percentile is the draw
    assert band([0.4]) == {"n": 1, "mean": 0.4, "sd": None, "p2.5": 0.4, "p50": 0.4, "p97.5": 0.4}
    assert percentile_among([0.4, 0.5], [0.4]) == [0.5, 1.0]
    assert percentile_among([0.4], []) == [None]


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


QUICK = ["--epochs", "1", "--random-draws", "12", "--deletion-draws", "3"]


def _seed_files(run: Path) -> dict[str, int]:
    return {p.name: p.stat().st_mtime_ns for p in (run / "discovery_seeds").glob("*.json")}


@pytest.mark.slow
def test_quality_command_measures_every_source(small_run, capsys):
    from ppa_viewer.cli import main

    before = _seed_files(small_run)
    # every source but ppa-stable, whose seed groups fit real discoveries at the run's epochs
    # (tests/pwnet/test_ppa_stable.py measures it)
    assert main(["quality", str(small_run), "--sources", "ppa", "heuristic", "kmeans", "learned",
                 "random", "--stability-seeds", "2", "--stability-epochs", "1", *QUICK]) == 0
    table = capsys.readouterr().out
    res = json.loads((small_run / "eval" / "quality.json").read_text())
    assert res["schema_version"] == 2
    assert set(res["sources"]) == {"ppa", "heuristic", "kmeans", "learned", "random"}
    for src, e in res["sources"].items():
        assert f"| {src} |" in table
        assert 0.0 <= e["agreement"] <= 1.0 and 0.0 <= e["coverage"]["mean"] <= 1.0
        assert 0.0 <= e["deletion"]["change_rate"] <= 1.0
        assert e["stability"]["seeds"] == 2 and 0.0 <= e["stability"]["overlap"] <= 1.0
    assert res["sources"]["heuristic"]["stability"]["overlap"] == 1.0  # deterministic source
    # other epochs than the run's: refitted, and for_seed's cache (the run's config) untouched
    st = res["sources"]["ppa"]["stability"]
    assert st["epochs"] == 1 and st["discovery_from"] == ["fitted, not cached"] * 2
    assert _seed_files(small_run) == before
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


@pytest.mark.slow
def test_quality_names_what_it_measured(small_run):
    """Dataset (the eval JSONs' sha256), split, discovery (config and its files' sha256) and
    the commit with the tree's state."""
    import hashlib

    from core.discovery.run import read_discovery_config
    from core.pwnet.task import load_task
    from ppa_viewer.cli import main

    assert main(["quality", str(small_run), "--sources", "random", "--stability-seeds", "0",
                 *QUICK]) == 0
    assert main(["evaluate", str(small_run), "--method", "random", "--trainings", "1",
                 "--episodes", "1", "--epochs", "1", "--parallel-episodes", "1",
                 "--no-progress"]) == 0
    res = json.loads((small_run / "eval" / "quality.json").read_text())
    ev = json.loads((small_run / "eval" / "random.json").read_text())
    recorded = ev["trainings"][0]["prototype_set"]
    assert res["dataset"] == recorded["dataset"] and len(res["dataset"]["sha256"]) == 64
    assert res["split"] == recorded["split"]
    task = load_task(small_run)
    assert res["split"]["held_episodes"] == task.held_out_episodes().tolist()
    h = hashlib.sha256()
    for name in ("config.json", "prototypes.json"):
        h.update(name.encode() + (small_run / "discovery" / name).read_bytes())
    assert res["discovery"]["sha256"] == h.hexdigest()
    assert res["discovery"]["config"] == read_discovery_config(small_run).to_dict()
    code = res["provenance"]["code"]
    assert len(code["commit"]) == 40 and res["clean_tree"] is (not code["dirty"])


@pytest.mark.slow
def test_random_band_and_percentiles_equal_the_naive_twins(small_run):
    """The draws are the random source with seeds 0..N-1 (fill rule as every source); their
    band and every source's percentile among them, again by the naive twins."""
    from core.pwnet.config import PWNetConfig
    from core.pwnet.prototypes import select_prototypes
    from core.pwnet.task import load_task
    from ppa_viewer.cli import main

    assert main(["quality", str(small_run), "--sources", "heuristic", "random",
                 "--stability-seeds", "0", *QUICK]) == 0
    res = json.loads((small_run / "eval" / "quality.json").read_text())
    rand = res["random_draws"]
    assert rand["draws"] == 12 and rand["deletion_draws"] == 3 and rand["seeds"] == [0, 11]
    vals = rand["values"]
    # CartPole, K = 1: the change rate is 1 by construction and is left out
    assert res["change_rate_informative"] is False and "deletion_change_rate" not in vals
    assert [len(vals[m]) for m in sorted(vals)] == [12, 12, 12, 12, 3]
    assert set(rand["seconds_per_draw"]) == {"agreement_coverage", "deletion"}
    task = load_task(small_run)
    held, ds = task.held_rows, task.ds
    y = ds.labels[held]
    for s in (0, 7):  # draw s is the random source with seed s, filled as every source
        p = select_prototypes("random", task, None, s, PWNetConfig(epochs=1), "heuristic")
        assert vals["agreement"][s] == naive_agreement(ds.latents[held], y, ds.latents[p.indices],
                                                       p.labels.tolist())
    # draw 0's deletion drop is the random source's own (seed 0, the same PW-Net)
    assert vals["deletion_score_drop"][0] == res["sources"]["random"]["deletion"]["score_drop"]
    for m, v in vals.items():
        assert rand["bands"][m] == _approx(naive_band(v)), m
    for src, e in res["sources"].items():
        one = {"agreement": e["agreement"], "agreement_embedding": e["agreement_embedding"],
               "coverage": e["coverage"]["mean"], "coverage_embedding": e["coverage_embedding"]["mean"],
               "deletion_score_drop": e["deletion"]["score_drop"]}
        assert e["random_percentile"] == {m: naive_percentile(one[m], vals[m]) for m in vals}, src


@pytest.mark.slow
def test_ppa_stability_reuses_for_seeds_cache(tmp_path, small_run):
    """At the run's discovery epochs ppa's stability seeds are for_seed's: the first call fits
    and caches the seeds that are not the run's own, the second refits none, and ppa evaluate
    finds them cached too."""
    import shutil

    from core.pwnet.sources.ppa import for_seed
    from core.pwnet.task import load_task
    from ppa_viewer.cli import main

    run = Path(shutil.copytree(small_run, tmp_path / "run"))
    shutil.rmtree(run / "discovery_seeds", ignore_errors=True)
    args = ["quality", str(run), "--sources", "ppa", "--stability-seeds", "3", *QUICK]
    assert main(args) == 0
    st = json.loads((run / "eval" / "quality.json").read_text())["sources"]["ppa"]["stability"]
    assert st["discovery_from"] == ["RUN/discovery", "fitted", "fitted"]
    assert st["seed_values"] == [0, 1, 2] and st["epochs"] == 2
    cached = _seed_files(run)
    assert set(cached) == {"seed=1.json", "seed=2.json"}
    assert main(args) == 0
    again = json.loads((run / "eval" / "quality.json").read_text())["sources"]["ppa"]["stability"]
    assert again["discovery_from"] == ["RUN/discovery", "cache", "cache"]
    assert {k: again[k] for k in ("overlap", "z_distance")} == {k: st[k] for k in ("overlap", "z_distance")}
    assert _seed_files(run) == cached  # nothing refitted, nothing rewritten
    task = load_task(run)
    assert [for_seed(task, s)[1]["discovery_from"] for s in (1, 2)] == ["cache", "cache"]


@pytest.mark.parametrize(("args", "message"), [
    (["--sources", "nope"], "--sources: unknown prototype source(s) ['nope']"),
    (["--stability-seeds", "-1"], "--stability-seeds and --epochs must be >= 0, got -1"),
    (["--random-draws", "0"], "--random-draws must be >= 1, got 0"),
    (["--deletion-draws", "-1"], "--deletion-draws must be in 0..100 (at most --random-draws), got -1"),
    (["--random-draws", "10", "--deletion-draws", "11"],
     "--deletion-draws must be in 0..10 (at most --random-draws), got 11"),
    (["--stability-epochs", "0"], "--stability-epochs must be >= 1, got 0"),
])
def test_quality_refuses_bad_arguments(tmp_path, args, message, capsys):
    """Refused before the run is read (an empty folder here: no run to collect first)."""
    from ppa_viewer.cli import main

    assert main(["quality", str(tmp_path), *args]) == 2
    assert f"ppa quality: error: {message}" in capsys.readouterr().err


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


def _v2(env_id="Fake-v0", dirty=False, informative=False):
    """A schema-2 quality JSON, by hand: two sources and a 4-draw random band."""
    bands = {"agreement": band([0.2, 0.4, 0.4, 0.6]), "deletion_score_drop": band([0.1, 0.3])}
    if informative:
        bands["deletion_change_rate"] = band([0.5, 0.7])

    def source(agree, drop, change):
        return {"agreement": agree, "coverage": {"mean": agree}, "agreement_embedding": None,
                "coverage_embedding": None, "deletion": {"change_rate": change, "score_drop": drop},
                "random_percentile": {"agreement": percentile_among([agree], [0.2, 0.4, 0.4, 0.6])[0],
                                      "deletion_score_drop": percentile_among([drop], [0.1, 0.3])[0],
                                      **({"deletion_change_rate": 0.5} if informative else {})},
                "stability": {"overlap": 0.5, "z_distance": 0.25, "seeds": 5,
                              "seed_values": [0, 1, 2, 3, 4], "epochs": 200,
                              "discovery_from": ["RUN/discovery", "cache", "cache", "cache", "cache"]}}

    return {"schema": "ppa-quality", "schema_version": 2, "env_id": env_id, "held_out_states": 3,
            "dataset": {"path": "runs/x/dataset", "sha256": "ab" * 32, "rows": 20000},
            "split": {"holdout": 0.2, "held_episodes": [4, 9]},
            "discovery": {"config": {"epochs": 200, "seed": 0}, "sha256": "cd" * 32},
            "provenance": {"code": {"commit": "0123456789abcdef" * 2 + "01234567", "dirty": dirty}},
            "clean_tree": not dirty, "change_rate_informative": informative,
            "random_draws": {"draws": 4, "deletion_draws": 2, "bands": bands},
            "sources": {"ppa": source(0.4, 0.3, 1.0), "kmeans": source(0.7, 0.05, 1.0)}}


def test_quality_doc_renders_the_new_fields():
    """Random band and each value's percentile in it, the dataset and discovery sha256, the
    tree's state, what is not comparable, and the change rate only where it can differ."""
    from core.bench.quality import quality_table

    text = quality_table(_v2())
    assert ("Fake-v0: 3 held-out states; dataset sha256 `abababababab` (20000 rows), holdout 0.2 "
            "(2 held-out episodes), discovery sha256 `cdcdcdcdcdcd` (200 epochs, seed 0), "
            "commit `0123456789` (clean tree)") in text
    assert ("| source | agreement (a) | deletion drop (b)† | stability overlap (c) | "
            "stability z-dist (c) |") in text
    assert "| ppa | 0.400 (0.50) | 0.300 (0.75) | 0.500 | 0.250 |" in text  # ties count half
    assert "| kmeans | 0.700 (1.00) | 0.050 (not comparable) | 0.500 | 0.250 |" in text
    assert "| random ×4: mean ± sd | 0.400 ± 0.163 | 0.200 ± 0.141 | – | – |" in text
    assert "| random: 2.5 / 50 / 97.5 % | 0.215 / 0.400 / 0.585 | 0.105 / 0.200 / 0.295 | – | – |" in text
    assert "deletion over the first 2 draws only" in text
    assert "favour ppa by construction" in text and "not comparable" in text
    assert "change rate is 1 by construction" in text and "deletion change (b)" not in text
    assert "Stability (c): 5 seeds (0..4), ppa at 200-epoch discoveries (RUN/discovery, cache)." in text
    assert "(**DIRTY tree**)" in quality_table(_v2(dirty=True))
    box = quality_table(_v2(informative=True))
    assert "deletion change (b)" in box and "change rate is 1 by construction" not in box
    assert "| ppa | 0.400 (0.50) | 0.300 (0.75) | 1.000 (0.50) | 0.500 | 0.250 |" in box


def test_quality_doc_mixes_old_and_new_json(tmp_path):
    """Old JSONs alone render as they always did; beside a new one they get the new head and
    a line saying they used the earlier protocol, their tables unchanged."""
    from core.bench.quality import quality_table
    from core.bench.quality_doc import HEAD, HEAD_V2, OLD_PROTOCOL, build

    # an earlier-protocol JSON: one random draw, no band of draws (docs/quality/ has none left)
    new = json.loads((Path(__file__).resolve().parents[2] / "docs" / "quality" /
                      "CartPole-v1.json").read_text())
    old = {k: v for k, v in new.items() if k != "random_draws"}
    (tmp_path / "CartPole-v1.json").write_text(json.dumps(old))
    assert build(tmp_path) == "\n".join([HEAD, "## CartPole-v1", "", quality_table(old), ""])
    (tmp_path / "Fake-v0.json").write_text(json.dumps(_v2()))
    assert build(tmp_path) == "\n".join([HEAD_V2, "## CartPole-v1", "", OLD_PROTOCOL, "",
                                         quality_table(old), "", "## Fake-v0", "",
                                         quality_table(_v2()), ""])


def _quality_sh(runs: Path, docs: Path, *envs: str, dirty_ok: bool = True):
    """``bash docs/quality.sh ENV...`` on ``runs``/``docs``, with this checkout's code."""
    import os
    import subprocess
    import sys

    root = Path(__file__).resolve().parents[2]
    env = {**os.environ, "QUALITY_RUNS": str(runs), "QUALITY_DOCS": str(docs),
           "PYTHONPATH": f"{root}{os.pathsep}{os.environ.get('PYTHONPATH', '')}",
           "PATH": f"{Path(sys.executable).parent}{os.pathsep}{os.environ['PATH']}",
           "QUALITY_ALLOW_DIRTY": "1" if dirty_ok else "0"}
    return subprocess.run(["bash", str(root / "docs" / "quality.sh"), *envs], env=env,
                          capture_output=True, text=True, timeout=900)


def _tables_like(run: Path, docs: Path, slug: str) -> None:
    """``docs/runs/<slug>`` as docs/reproduce.sh leaves it: an eval JSON and the discovery."""
    import shutil

    from ppa_viewer.cli import main

    if not (run / "eval" / "random.json").exists():
        assert main(["evaluate", str(run), "--method", "random", "--trainings", "1",
                     "--episodes", "1", "--epochs", "1", "--parallel-episodes", "1",
                     "--no-progress"]) == 0
    (docs / "runs" / slug / "eval").mkdir(parents=True)
    (docs / "runs" / slug / "discovery").mkdir()
    shutil.copy(run / "eval" / "random.json", docs / "runs" / slug / "eval")
    for name in ("config.json", "prototypes.json"):
        shutil.copy(run / "discovery" / name, docs / "runs" / slug / "discovery")


@pytest.mark.slow
def test_quality_sh_measures_the_tables_run_end_to_end(tmp_path, small_run):
    """One command: the run checked against the tables' records, measured with ppa quality's
    defaults, its JSON copied to docs/quality/<slug>.json and docs/quality.md rendered."""
    import shutil

    from core.bench.quality_doc import build

    runs, docs = tmp_path / "runs", tmp_path / "docs"
    run = Path(shutil.copytree(small_run, runs / "CartPole-v1"))
    _tables_like(run, docs, "CartPole-v1")
    done = _quality_sh(runs, docs, "CartPole-v1")
    assert done.returncode == 0, done.stderr
    assert "the tables' dataset (sha256" in done.stdout
    res = json.loads((docs / "quality" / "CartPole-v1.json").read_text())
    assert res == json.loads((run / "eval" / "quality.json").read_text())
    assert res["random_draws"]["draws"] == 100 and res["random_draws"]["deletion_draws"] == 20
    assert res["sources"]["ppa"]["stability"]["seeds"] == 5
    assert res["dataset"]["sha256"] == json.loads((docs / "runs" / "CartPole-v1" / "eval" /
                                                   "random.json").read_text()
                                                   )["trainings"][0]["prototype_set"]["dataset"]["sha256"]
    assert (docs / "quality.md").read_text() == build(docs / "quality")
    assert res["clean_tree"] is (not res["provenance"]["code"]["dirty"])


@pytest.mark.slow
def test_quality_sh_refuses_a_run_that_is_not_the_tables(tmp_path, small_run):
    import shutil

    runs, docs = tmp_path / "runs", tmp_path / "docs"
    run = Path(shutil.copytree(small_run, runs / "CartPole-v1"))
    _tables_like(run, docs, "CartPole-v1")
    # the tables' evaluation was made on another dataset
    ev = docs / "runs" / "CartPole-v1" / "eval" / "random.json"
    doc = json.loads(ev.read_text())
    doc["trainings"][0]["prototype_set"]["dataset"]["sha256"] = "0" * 64
    ev.write_text(json.dumps(doc))
    done = _quality_sh(runs, docs, "CartPole-v1")
    assert done.returncode == 1 and "not the tables' run" in done.stderr
    assert not (docs / "quality").exists()
    # the dataset is the tables' but the discovery is not
    shutil.copy(run / "eval" / "random.json", ev)
    (docs / "runs" / "CartPole-v1" / "discovery" / "prototypes.json").write_text("[]")
    done = _quality_sh(runs, docs, "CartPole-v1")
    assert done.returncode == 1 and "not the tables' discovery" in done.stderr
    done = _quality_sh(runs, docs, "Acrobot-v1")
    assert done.returncode == 1 and "make it with docs/reproduce.sh Acrobot-v1" in done.stderr


def test_quality_sh_refuses_a_dirty_tree(tmp_path):
    """In a checkout of its own: clean passes the check (and stops at the missing run), a
    changed tracked file is refused, QUALITY_ALLOW_DIRTY=1 warns and goes on."""
    import shutil
    import subprocess

    repo = tmp_path / "repo"
    (repo / "docs").mkdir(parents=True)
    shutil.copy(Path(__file__).resolve().parents[2] / "docs" / "quality.sh", repo / "docs")
    (repo / "notes.txt").write_text("committed\n")
    git = ["git", "-C", str(repo), "-c", "user.name=t", "-c", "user.email=t@t"]
    subprocess.run([*git, "init", "-q"], check=True)
    subprocess.run([*git, "add", "."], check=True)
    subprocess.run([*git, "commit", "-qm", "init"], check=True)

    def run(**env):
        import os

        return subprocess.run(["bash", str(repo / "docs" / "quality.sh"), "CartPole-v1"],
                              env={**os.environ, "QUALITY_RUNS": str(tmp_path / "runs"), **env},
                              capture_output=True, text=True, timeout=60)

    missing = "has no discovery: make it with docs/reproduce.sh CartPole-v1"
    done = run()
    assert done.returncode == 1 and missing in done.stderr and "dirty" not in done.stderr
    (repo / "notes.txt").write_text("changed\n")
    done = run()
    assert done.returncode == 1 and missing not in done.stderr
    assert ("docs/quality.sh: the tree is dirty (above): commit first, or QUALITY_ALLOW_DIRTY=1"
            in done.stderr and "notes.txt" in done.stderr)
    done = run(QUALITY_ALLOW_DIRTY="1")
    assert done.returncode == 1 and missing in done.stderr
    assert "WARNING: the tree is dirty; every JSON records clean_tree false" in done.stderr
