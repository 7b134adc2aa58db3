"""``core.data.umap_layout``: each step against a naive twin written from its formula, and the
layout of real CartPole latents (the shipped policy's, ``cp_master``) against PCA's.

The twins loop row by row and edge by edge as UMAP's paper and umap-learn's scalar code
state them; the kernels under test are the vectorised / compiled versions.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from sklearn.manifold import trustworthiness

from core.data import umap_layout as U


@pytest.fixture(scope="module")
def latents(cp_master: Path) -> np.ndarray:
    """2,000 real CartPole latents (the shipped PPO policy's)."""
    return np.load(cp_master / "dataset" / "latents.npy").astype(np.float32)


# ------------------------------------------------------------------ naive twins


def naive_knn(X: np.ndarray, k: int) -> tuple[np.ndarray, np.ndarray]:
    """Row by row: distances to every row, the row itself first, then ascending."""
    X = X.astype(np.float64)
    idx, dist = [], []
    for i in range(len(X)):
        d = np.sqrt(((X - X[i]) ** 2).sum(1))
        others = sorted((j for j in range(len(X)) if j != i), key=lambda j: (d[j], j))[: k - 1]
        idx.append([i, *others])
        dist.append([0.0, *(d[j] for j in others)])
    return np.array(idx), np.array(dist)


def naive_sigma_rho(dist_row: np.ndarray, n_iter: int = 64) -> tuple[float, float]:
    """One row's ``sigma, rho`` by umap-learn's scalar bisection (``smooth_knn_dist``)."""
    k = len(dist_row)
    target = math.log2(k)
    nz = [d for d in dist_row if d > 0]
    rho = min(nz) if nz else 0.0
    lo, hi, mid = 0.0, math.inf, 1.0
    for _ in range(n_iter):
        psum = sum(math.exp(-(d - rho) / mid) if d - rho > 0 else 1.0 for d in dist_row[1:])
        if abs(psum - target) < U.SMOOTH_K_TOLERANCE:
            break
        if psum > target:
            hi = mid
            mid = (lo + hi) / 2
        else:
            lo = mid
            mid = mid * 2 if hi == math.inf else (lo + hi) / 2
    return mid, rho


def naive_sgd(Y: np.ndarray, head, tail, weights, n_epochs, a, b, neg_draws, rate: int = 5) -> np.ndarray:
    """umap-learn's legacy ``optimize_layout_euclidean``, edge by edge in plain Python; the
    negative samples are taken in order from ``neg_draws`` (one list per epoch)."""
    Y = Y.astype(np.float64).copy()
    eps = [max(weights) / w for w in weights]
    nxt = list(eps)
    nxt_neg = [e / rate for e in eps]
    for e in range(n_epochs):
        alpha = 1.0 - e / n_epochs
        draws = iter(neg_draws[e])
        for i in range(len(head)):
            if nxt[i] > e:
                continue
            j, k = head[i], tail[i]
            d2 = float(((Y[j] - Y[k]) ** 2).sum())
            c = -2 * a * b * d2 ** (b - 1) / (a * d2 ** b + 1) if d2 > 0 else 0.0
            for dd in range(Y.shape[1]):
                g = min(max(c * (Y[j, dd] - Y[k, dd]), -4.0), 4.0)
                Y[j, dd] += g * alpha
                Y[k, dd] -= g * alpha
            nxt[i] += eps[i]
            n_neg = max(int(math.floor((e - nxt_neg[i]) / (eps[i] / rate))), 0)
            for _ in range(n_neg):
                m = next(draws)
                if m == j:
                    continue
                d2 = float(((Y[j] - Y[m]) ** 2).sum())
                if d2 <= 0:
                    continue
                c = 2 * b / ((0.001 + d2) * (a * d2 ** b + 1))
                for dd in range(Y.shape[1]):
                    Y[j, dd] += min(max(c * (Y[j, dd] - Y[m, dd]), -4.0), 4.0) * alpha
            nxt_neg[i] += n_neg * eps[i] / rate
    return Y


# ------------------------------------------------------------------ steps vs twins


def test_exact_knn_matches_the_naive_search_and_puts_each_row_first(latents: np.ndarray,
                                                                     monkeypatch) -> None:
    X = np.vstack([latents[:150], latents[:10]])  # ten duplicated rows: ties at distance 0
    monkeypatch.setattr(U, "BLOCK_ENTRIES", 37 * len(X))  # blocks of 37 rows: 5 blocks, one short
    idx, dist = U.exact_knn(X, 8)
    n_idx, n_dist = naive_knn(X, 8)
    np.testing.assert_array_equal(idx[:, 0], np.arange(len(X)))
    np.testing.assert_allclose(dist, n_dist, atol=2e-3)  # float64 via |x|² - 2x·y + |y|²
    for i in range(len(X)):  # the same neighbours (ties may swap among equal distances)
        assert set(idx[i]) == set(n_idx[i]) or np.allclose(np.sort(dist[i]), np.sort(n_dist[i]), atol=2e-3)
    assert dist[150, 1] == 0.0 and idx[150, 1] == 0  # row 150 duplicates row 0


def test_smooth_knn_dist_matches_the_scalar_bisection(latents: np.ndarray) -> None:
    _, dist = U.exact_knn(latents[:300], 15)
    sigma, rho = U.smooth_knn_dist(dist)
    mean_all = dist.astype(np.float64).mean()
    for i in range(0, 300, 7):
        s, r = naive_sigma_rho(dist[i].astype(np.float64))
        floor = U.MIN_K_DIST_SCALE * (dist[i].mean() if r > 0 else mean_all)
        assert rho[i] == pytest.approx(r, rel=1e-12)
        assert sigma[i] == pytest.approx(max(s, floor), rel=1e-9)
    psum = np.where(dist[:, 1:] - rho[:, None] > 0, np.exp(-(dist[:, 1:] - rho[:, None]) / sigma[:, None]),
                    1.0).sum(1)
    np.testing.assert_allclose(psum, np.log2(15), atol=1e-3)  # the defining equation holds


def test_fuzzy_graph_is_the_fuzzy_union_of_the_memberships(latents: np.ndarray) -> None:
    idx, dist = U.exact_knn(latents[:120], 6)
    G = U.fuzzy_graph(idx, dist).toarray()
    sigma, rho = U.smooth_knn_dist(dist)
    W = np.zeros((120, 120))
    for i in range(120):
        for j, d in zip(idx[i], dist[i], strict=True):
            if j != i:
                W[i, j] = math.exp(-max(d - rho[i], 0.0) / sigma[i])
    np.testing.assert_allclose(G, W + W.T - W * W.T, atol=1e-12)
    np.testing.assert_allclose(G, G.T, atol=0)


def test_find_ab_params_gives_umaps_published_curve() -> None:
    a, b = U.find_ab_params(1.0, 0.1)  # umap-learn's a, b for spread 1, min_dist 0.1
    assert a == pytest.approx(1.577, abs=2e-3) and b == pytest.approx(0.895, abs=2e-3)


def test_compiled_epochs_match_the_naive_edge_by_edge_sgd(latents: np.ndarray) -> None:
    X = latents[:80]
    idx, dist = U.exact_knn(X, 5)
    coo = U.fuzzy_graph(idx, dist).tocoo()
    head, tail, w = coo.row.astype(np.int64), coo.col.astype(np.int64), coo.data
    a, b = U.find_ab_params(1.0, 0.1)
    Y0 = U.pca_init(X, 3, np.random.default_rng(3))
    n_epochs, rng = 12, np.random.default_rng(5)
    draws: list[list[int]] = []

    class Recording:  # the rng optimize_layout uses, recording each epoch's negative samples
        def integers(self, lo, hi, size):
            out = rng.integers(lo, hi, size)
            draws.append(list(out))
            return out

    Y = U.optimize_layout(Y0.astype(np.float64), coo, n_epochs, a, b, Recording())  # float64: exact
    want = naive_sgd(Y0, list(head), list(tail), list(w), n_epochs, a, b, draws)
    assert sum(len(d) for d in draws) > 500  # negative samples were drawn and applied
    np.testing.assert_allclose(Y, want, rtol=0, atol=1e-9)
    assert np.abs(Y - Y0).max() > 0.1  # the layout moved


# ------------------------------------------------------------------ the layout


def test_layout_of_real_latents_is_faithful_and_seeded(latents: np.ndarray) -> None:
    Y = U.umap_layout(latents, seed=0)
    assert Y.shape == (len(latents), 3) and Y.dtype == np.float32 and np.isfinite(Y).all()
    np.testing.assert_array_equal(Y, U.umap_layout(latents, seed=0))  # same seed, same layout
    assert not np.allclose(Y, U.umap_layout(latents, seed=1))
    # CartPole's latents are nearly linear in its 4 observations (PCA keeps 0.9997 here), so
    # the bound is absolute; benchmarks/umap.py compares with umap-learn on LunarLander's
    rows = np.random.default_rng(0).choice(len(latents), 1000, replace=False)
    tw = trustworthiness(latents[rows], Y[rows], n_neighbors=15)
    assert tw >= 0.97, tw
    shuffled = Y[np.random.default_rng(0).permutation(len(Y))]  # the same points, no structure
    assert trustworthiness(latents[rows], shuffled[rows], n_neighbors=15) < 0.7


def test_progress_runs_through_the_stages_and_can_stop_the_fit(latents: np.ndarray) -> None:
    seen: list[tuple[float, str]] = []
    U.umap_layout(latents[:500], n_epochs=20, progress=lambda f, s: seen.append((f, s)))
    fr = [f for f, _ in seen]
    assert fr == sorted(fr) and fr[-1] == 1.0 and 0 < fr[0] <= 0.2
    stages = [s for _, s in seen]
    assert stages[0] == "neighbours" and stages[-1] == "layout"
    assert stages.count("layout") == 20 and {"graph", "init"} <= set(stages)

    calls: list[float] = []

    def stop(f: float, stage: str) -> None:
        calls.append(f)
        if stage == "layout":
            raise KeyboardInterrupt("stop")

    with pytest.raises(KeyboardInterrupt, match="stop"):
        U.umap_layout(latents[:500], n_epochs=20, progress=stop)
    assert calls[-1] < 0.3  # stopped after the first epoch, not at the end


@pytest.mark.parametrize(("kw", "msg"), [
    ({"min_dist": 1.5}, "umap_layout: min_dist must be in [0, 1] (the curve's spread is 1), got 1.5"),
    ({"n_epochs": 0}, "umap_layout: n_epochs must be >= 1, got 0"),
])
def test_bad_arguments_are_refused_with_a_clear_message(latents: np.ndarray, kw, msg) -> None:
    with pytest.raises(ValueError) as e:
        U.umap_layout(latents[:50], **kw)
    assert str(e.value) == msg


def test_too_few_rows_are_refused() -> None:
    with pytest.raises(ValueError) as e:
        U.umap_layout(np.zeros((2, 4), np.float32))
    assert str(e.value) == "umap_layout: needs at least 3 rows, got 2"
