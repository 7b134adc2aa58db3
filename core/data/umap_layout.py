"""UMAP (McInnes, Healy & Melville 2018) for the viewer, without umap-learn's minutes of compile.

umap-learn (0.6.1) compiles its numba kernels on first use, and importing it compiles
pynndescent's eagerly typed ones: on this shared 2-core machine (colleagues' jobs, load 1-7),
10k LunarLander latents with numba's cache empty (a newcomer's install), ``import umap`` took
125 s and the fit 168 s more; ``benchmarks/umap.py`` measures both layouts side by side. The algorithm itself is small; this module runs the same steps
with numpy and one small numba kernel, so the first layout costs about what later ones do:

1. **Neighbours**: the exact ``k`` nearest rows (Euclidean, the row itself first), blockwise
   ``|x|² - 2 x·y + |y|²`` in float32, the chosen ones' distances then exact (:func:`exact_knn`); umap-learn's own choice below 4,096 rows,
   and exact is cheap here up to :data:`EXACT_KNN_MAX` rows (beyond it pynndescent's
   approximate graph is used, umap-learn's choice for every large set).
2. **Fuzzy graph**: per row ``rho`` = distance to the nearest non-identical neighbour and
   ``sigma`` with ``sum_j exp(-max(d_ij - rho, 0) / sigma) = log2(k)`` by bisection
   (:func:`smooth_knn_dist`), memberships ``w_ij = exp(-max(d_ij - rho_i, 0) / sigma_i)``,
   fuzzy union ``W + Wᵀ - W∘Wᵀ`` (:func:`fuzzy_graph`); edges below ``max / n_epochs`` drop.
3. **Initial layout**: the PCA of the rows, scaled to ``[0, 10]`` per axis, with 1e-4 noise
   (umap-learn's ``init="pca"``; spectral init solves an eigenproblem per connected
   component and is the slow part on graphs that fall apart).
4. **Optimisation**: the cross-entropy's SGD with umap-learn's edge schedule (an edge of
   weight ``w`` is sampled every ``max(w) / w`` epochs, each sample with
   ``negative_sample_rate`` negative samples drawn uniformly), the curve
   ``1 / (1 + a d^{2b})`` fitted to ``min_dist`` (:func:`find_ab_params`), gradients clipped
   to ±4, learning rate falling linearly from 1 to 0, the edges applied one after another
   in a small numba kernel (:mod:`core.data._umap_sgd`, compiled once per machine in a
   few seconds, cached; umap-learn's compile of its whole layout machinery is what costs
   minutes) with the negative samples drawn by numpy from the seed.

Quality against umap-learn's default layout is measured by ``benchmarks/umap.py``
(trustworthiness and k-NN preservation on a subsample) and bounded in
``tests/data/test_umap_layout.py``. A seed fixes the layout; ``progress`` sees the fraction
done and may raise to stop the fit between two epochs.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
from scipy import sparse
from scipy.optimize import curve_fit

EXACT_KNN_MAX = 40_000  # rows up to which the neighbours are exact (O(n² d) flops, blockwise)
BLOCK_ENTRIES = 2 ** 24  # distances per block of the exact search (64 MB of float32)
SMOOTH_K_TOLERANCE = 1e-5
MIN_K_DIST_SCALE = 1e-3
Progress = Callable[[float, str], None]  # (fraction done in [0, 1], stage) -> None; may raise


def exact_knn(X: np.ndarray, k: int, progress: Progress | None = None) -> tuple[np.ndarray, np.ndarray]:
    """The ``k`` nearest rows of every row, itself first: ([n, k] int64, [n, k] float32).

    Parameters
    ----------
    X : [n, d] rows (Euclidean distances).
    k : neighbours per row, the row itself included (``1 <= k <= n``).
    progress : called with the fraction of rows searched after each block.

    Returns
    -------
    Indices and distances, each row sorted by distance with the row itself in column 0 (at
    distance 0, also when a duplicate row ties with it).
    """
    X64 = np.ascontiguousarray(X, dtype=np.float64)
    X32 = np.ascontiguousarray(X, dtype=np.float32)  # candidates in float32: half the matmul
    n = len(X64)
    if not 1 <= k <= n:
        raise ValueError(f"exact_knn: k must be in [1, {n}] for {n} rows, got {k}")
    sq = np.einsum("ij,ij->i", X32, X32)
    idx = np.empty((n, k), np.int64)
    dist = np.empty((n, k), np.float32)
    block = max(16, min(2048, BLOCK_ENTRIES // n))
    for s in range(0, n, block):
        e = min(s + block, n)
        d2 = sq[s:e, None] - 2.0 * (X32[s:e] @ X32.T) + sq[None, :]
        np.maximum(d2, 0.0, out=d2)
        d2[np.arange(e - s), np.arange(s, e)] = -1.0  # the row itself sorts first
        part = np.argpartition(d2, k - 1, axis=1)[:, :k] if k < n else np.tile(np.arange(n), (e - s, 1))
        # the expansion above cancels digits (a duplicate row lands at ~1e-4, not 0): the
        # chosen neighbours' distances are recomputed directly in float64, sorted by those
        exact = np.sqrt(((X64[part] - X64[s:e, None, :]) ** 2).sum(-1))
        exact[part == np.arange(s, e)[:, None]] = -1.0  # the row itself stays first
        order = exact.argsort(axis=1, kind="stable")
        idx[s:e] = np.take_along_axis(part, order, axis=1)
        dist[s:e] = np.maximum(np.take_along_axis(exact, order, axis=1), 0.0)
        if progress is not None:
            progress(e / n, "neighbours")
    return idx, dist


def smooth_knn_dist(dist: np.ndarray, n_iter: int = 64) -> tuple[np.ndarray, np.ndarray]:
    """Per row ``sigma`` and ``rho`` of UMAP's fuzzy neighbourhoods (all rows at once).

    ``rho_i`` is the smallest non-zero distance of row ``i`` (0 if none); ``sigma_i`` solves
    ``sum_{j >= 1} exp(-max(d_ij - rho_i, 0) / sigma_i) = log2(k)`` (column 0, the row
    itself, is left out) by ``n_iter`` bisection steps, floored at 1e-3 times the row's mean
    distance (the whole set's mean for a row with ``rho = 0``), as umap-learn does.

    Parameters
    ----------
    dist : [n, k] neighbour distances, column 0 the row itself.
    n_iter : bisection steps.

    Returns
    -------
    ``sigma`` [n] and ``rho`` [n], float64.
    """
    d = np.asarray(dist, dtype=np.float64)
    n, k = d.shape
    target = np.log2(k)
    pos = np.where(d > 0.0, d, np.inf)
    rho = pos.min(axis=1)
    rho[~np.isfinite(rho)] = 0.0
    lo, hi, mid = np.zeros(n), np.full(n, np.inf), np.ones(n)
    live = np.ones(n, bool)
    shifted = d[:, 1:] - rho[:, None]
    for _ in range(n_iter):
        psum = np.where(shifted > 0, np.exp(-shifted / mid[:, None]), 1.0).sum(axis=1)
        live &= np.abs(psum - target) >= SMOOTH_K_TOLERANCE
        if not live.any():
            break
        down = live & (psum > target)
        up = live & ~down
        hi = np.where(down, mid, hi)
        lo = np.where(up, mid, lo)
        mid = np.where(down | (up & np.isfinite(hi)), (lo + hi) / 2.0, np.where(up, mid * 2.0, mid))
    floor = MIN_K_DIST_SCALE * np.where(rho > 0.0, d.mean(axis=1), d.mean())
    return np.maximum(mid, floor), rho


def fuzzy_graph(idx: np.ndarray, dist: np.ndarray) -> sparse.csr_matrix:
    """UMAP's symmetric fuzzy graph ``W + Wᵀ - W∘Wᵀ`` of a k-NN graph: [n, n] CSR, float64.

    ``W_ij = exp(-max(d_ij - rho_i, 0) / sigma_i)`` for ``j`` among ``i``'s neighbours
    (:func:`smooth_knn_dist`), 0 for ``j = i``.
    """
    n, k = idx.shape
    sigma, rho = smooth_knn_dist(dist)
    val = np.exp(-np.maximum(dist.astype(np.float64) - rho[:, None], 0.0) / sigma[:, None])
    rows = np.repeat(np.arange(n), k)
    val = val.ravel()
    val[idx.ravel() == rows] = 0.0
    W = sparse.csr_matrix((val, (rows, idx.ravel())), shape=(n, n))
    W.eliminate_zeros()
    Wt = W.T.tocsr()
    G = (W + Wt - W.multiply(Wt)).tocsr()
    G.eliminate_zeros()
    return G


def find_ab_params(spread: float = 1.0, min_dist: float = 0.1) -> tuple[float, float]:
    """``a, b`` of ``1 / (1 + a x^{2b})`` least-squares fitted to 1 below ``min_dist`` and
    ``exp(-(x - min_dist) / spread)`` above, on ``[0, 3 spread]`` (umap-learn's curve)."""
    xv = np.linspace(0.0, spread * 3.0, 300)
    yv = np.where(xv < min_dist, 1.0, np.exp(-(xv - min_dist) / spread))
    (a, b), _ = curve_fit(lambda x, a, b: 1.0 / (1.0 + a * x ** (2 * b)), xv, yv)
    return float(a), float(b)


def pca_init(X: np.ndarray, n_components: int, rng: np.random.Generator) -> np.ndarray:
    """Initial layout: the rows' principal components, scaled to ``[0, 10]`` per axis, with
    normal noise of 1e-4 (so coinciding rows can part): [n, n_components] float32."""
    X64 = np.asarray(X, dtype=np.float64)
    Xc = X64 - X64.mean(0)
    comps = np.linalg.eigh(Xc.T @ Xc)[1][:, ::-1].T[:n_components]  # d x d: cheap for d <= hundreds
    if len(comps) < n_components:  # fewer input dimensions than components
        comps = np.vstack([comps, np.zeros((n_components - len(comps), X64.shape[1]))])
    Y = Xc @ comps.T
    Y = Y * (10.0 / max(float(np.abs(Y).max()), 1e-12))
    Y = Y + rng.normal(0.0, 1e-4, Y.shape)
    span = Y.max(0) - Y.min(0)
    return (10.0 * (Y - Y.min(0)) / np.where(span > 0, span, 1.0)).astype(np.float32)


def _kernel():
    """The compiled epoch kernel (numba's cache in the user's cache folder, never the tree)."""
    from core.discovery._numba_kernels import point_cache_out_of_tree

    point_cache_out_of_tree()
    from core.data._umap_sgd import sgd_edges

    return sgd_edges


def epoch_samples(e: int, eps: np.ndarray, eps_neg: np.ndarray, next_s: np.ndarray,
                  next_neg: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The edges sampled at epoch ``e`` and their negative-sample counts (umap-learn's
    schedule); advances ``next_s`` and ``next_neg`` in place.

    Edge ``i`` is due when ``next_s[i] <= e`` (then ``next_s[i] += eps[i]``) and brings
    ``floor((e - next_neg[i]) / eps_neg[i])`` negative samples (``next_neg[i]`` moves on by
    that many ``eps_neg[i]``).
    """
    act = np.flatnonzero(next_s <= e)
    next_s[act] += eps[act]
    n_neg = np.maximum(np.floor((e - next_neg[act]) / eps_neg[act]), 0).astype(np.int64)
    next_neg[act] += n_neg * eps_neg[act]
    return act, n_neg


def optimize_layout(Y: np.ndarray, graph: sparse.spmatrix, n_epochs: int, a: float, b: float,
                    rng: np.random.Generator, negative_sample_rate: int = 5, gamma: float = 1.0,
                    progress: Progress | None = None) -> np.ndarray:
    """Run UMAP's SGD for ``n_epochs`` on the fuzzy ``graph`` from the layout ``Y`` (in place).

    Edge ``i`` of weight ``w_i`` is sampled every ``eps_i = max(w) / w_i`` epochs, each time
    with ``negative_sample_rate`` negative samples on average (:func:`epoch_samples`) drawn
    uniformly from all rows by ``rng``; the learning rate is ``1 - e / n_epochs`` at epoch
    ``e``. ``progress(e / n_epochs, "layout")`` after every epoch.
    """
    coo = graph.tocoo()
    head, tail = coo.row.astype(np.int64), coo.col.astype(np.int64)
    eps = coo.data.max() / coo.data
    eps_neg = eps / negative_sample_rate
    next_s, next_neg = eps.copy(), eps_neg.copy()
    sgd_edges = _kernel()
    n = len(Y)
    for e in range(n_epochs):
        act, n_neg = epoch_samples(e, eps, eps_neg, next_s, next_neg)
        neg_tail = rng.integers(0, n, int(n_neg.sum()))
        sgd_edges(Y, head, tail, act, n_neg, neg_tail, a, b, 1.0 - e / n_epochs, gamma)
        if progress is not None:
            progress((e + 1) / n_epochs, "layout")
    return Y


def umap_layout(X: np.ndarray, n_neighbors: int = 15, min_dist: float = 0.1, n_components: int = 3,
                seed: int = 0, n_epochs: int = 200, progress: Progress | None = None) -> np.ndarray:
    """UMAP layout of ``X`` [n, d]: [n, n_components] float32 (see the module docstring).

    Parameters
    ----------
    X : rows to lay out (at least 3).
    n_neighbors : neighbours of each row's fuzzy neighbourhood, itself included (umap-learn's
        meaning), capped at ``n - 1``.
    min_dist : the layout's minimum distance between neighbours (the curve's flat part).
    n_components : layout dimensions.
    seed : fixes the initial noise and the negative samples: same seed, same layout.
    n_epochs : SGD epochs (umap-learn's default: 200 above 10,000 rows, 500 up to it).
    progress : ``progress(fraction, stage)``, stages ``neighbours`` (first 20 %), ``graph``,
        ``init`` and ``layout`` (the rest); an exception it raises stops the fit.
    """
    X = np.ascontiguousarray(X, dtype=np.float32)
    n = len(X)
    if n < 3:
        raise ValueError(f"umap_layout: needs at least 3 rows, got {n}")
    if n_epochs < 1:
        raise ValueError(f"umap_layout: n_epochs must be >= 1, got {n_epochs}")
    if not 0.0 <= min_dist <= 1.0:
        raise ValueError(f"umap_layout: min_dist must be in [0, 1] (the curve's spread is 1), "
                         f"got {min_dist}")
    k = int(max(2, min(n_neighbors, n - 1)))

    def report(lo: float, hi: float) -> Progress | None:
        return None if progress is None else (lambda f, stage: progress(lo + (hi - lo) * f, stage))

    if n <= EXACT_KNN_MAX:
        idx, dist = exact_knn(X, k, report(0.0, 0.2))
    else:  # pragma: no cover - large sets only (pynndescent compiles on first use)
        from pynndescent import NNDescent

        idx, dist = NNDescent(X, n_neighbors=k, random_state=seed, n_jobs=1).neighbor_graph
        if progress is not None:
            progress(0.2, "neighbours")
    graph = fuzzy_graph(idx, dist)
    graph.data[graph.data < graph.data.max() / float(n_epochs)] = 0.0
    graph.eliminate_zeros()
    if progress is not None:
        progress(0.22, "graph")
    rng = np.random.default_rng(seed)
    Y = pca_init(X, n_components, rng)
    if progress is not None:
        progress(0.24, "init")
    a, b = find_ab_params(1.0, min_dist)
    optimize_layout(Y, graph, n_epochs, a, b, rng, progress=report(0.24, 1.0))
    return Y
