"""The numba kernel of UMAP's SGD epoch (:func:`core.data.umap_layout.optimize_layout`).

One epoch's sampled edges, in edge order, each moving its two ends at once and then its head
away from its negative samples, exactly as umap-learn's ``optimize_layout_euclidean``
(legacy layout) does; the negative samples are drawn by the caller (numpy, seeded), so a
seed fixes the layout. Compiled with ``cache=True`` into the project's numba cache (see
:mod:`core.discovery._numba_kernels`): one small function, a few seconds the first time on a
machine, then loaded. Imported only through :mod:`core.data.umap_layout`.
"""

from __future__ import annotations

import numba
import numpy as np

CLIP = 4.0  # umap-learn's gradient clip


@numba.njit(cache=True, nogil=True)
def sgd_edges(Y: np.ndarray, head: np.ndarray, tail: np.ndarray, act: np.ndarray, n_neg: np.ndarray,
              neg_tail: np.ndarray, a: float, b: float, alpha: float, gamma: float) -> None:
    """Apply edges ``act`` (indices into ``head``/``tail``) to ``Y`` [n, dim] in place.

    Edge ``i`` pulls ``Y[head[i]]`` and ``Y[tail[i]]`` together by
    ``clip(-2ab d^{2(b-1)} / (1 + a d^{2b}) (y_h - y_t)) * alpha`` (the tail moves the other
    way), then pushes ``Y[head[i]]`` away from its ``n_neg[q]`` negative samples (the next
    entries of ``neg_tail``) by ``clip(2 gamma b / ((0.001 + d^2)(1 + a d^{2b})) (y_h - y_m))
    * alpha``, skipping a sample of the head itself; clip is to ±4.
    """
    dim = Y.shape[1]
    p = 0
    for q in range(act.shape[0]):
        i = act[q]
        j = head[i]
        k = tail[i]
        d2 = 0.0
        for c in range(dim):
            diff = Y[j, c] - Y[k, c]
            d2 += diff * diff
        coeff = 0.0
        if d2 > 0.0:
            coeff = -2.0 * a * b * d2 ** (b - 1.0) / (a * d2 ** b + 1.0)
        for c in range(dim):
            g = min(max(coeff * (Y[j, c] - Y[k, c]), -CLIP), CLIP)
            Y[j, c] += g * alpha
            Y[k, c] -= g * alpha
        for _ in range(n_neg[q]):
            m = neg_tail[p]
            p += 1
            if m == j:
                continue
            d2 = 0.0
            for c in range(dim):
                diff = Y[j, c] - Y[m, c]
                d2 += diff * diff
            if d2 <= 0.0:
                continue
            coeff = 2.0 * gamma * b / ((0.001 + d2) * (a * d2 ** b + 1.0))
            for c in range(dim):
                Y[j, c] += min(max(coeff * (Y[j, c] - Y[m, c]), -CLIP), CLIP) * alpha
