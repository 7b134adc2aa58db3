"""Grounding: each learned proxy becomes a real training sample of its own class."""

from __future__ import annotations

import numpy as np


def ground_proxies(embeddings: np.ndarray, labels: np.ndarray, proxies: np.ndarray,
                   proxy_labels: np.ndarray) -> np.ndarray:
    """Nearest sample of the proxy's own class, in embedding space, per proxy.

    With several proxies per class (the prototype-count ablation) two proxies can share a
    nearest sample; they then get distinct ones, greedily: among a class's unassigned proxies
    and untaken samples the closest pair is matched first, ``||e_i - q_p||^2`` ascending
    (ties: lower proxy, then lower sample index). With one proxy per class this is the plain
    nearest sample. A class with fewer samples than proxies repeats its samples.

    Parameters
    ----------
    embeddings : ndarray [n, D]
        Unit embeddings of all training samples.
    labels : ndarray [n] int
        Their classes.
    proxies : ndarray [P, D]
        theta_m (normalised here).
    proxy_labels : ndarray [P] int
        Class of each proxy.

    Returns
    -------
    ndarray [P] int64: dataset index of each prototype, -1 where the class has no samples
    (see :func:`core.data.classes.missing_classes`).
    """
    emb = np.asarray(embeddings, dtype=np.float64)
    labels = np.asarray(labels)
    q = np.asarray(proxies, dtype=np.float64)
    q = q / np.maximum(np.linalg.norm(q, axis=1, keepdims=True), 1e-12)
    proxy_labels = np.asarray(proxy_labels)
    out = np.full(len(q), -1, dtype=np.int64)
    for c in np.unique(proxy_labels):
        rows = np.flatnonzero(proxy_labels == c)  # this class's proxies
        idx = np.flatnonzero(labels == c)  # [n_c] its samples
        if idx.size == 0:
            continue
        d2 = np.sum((emb[idx][None] - q[rows][:, None]) ** 2, axis=2)  # [K, n_c]
        if idx.size < len(rows):  # not enough distinct samples: plain nearest
            out[rows] = idx[np.argmin(d2, axis=1)]
            continue
        for _ in range(len(rows)):
            r, j = np.unravel_index(int(np.argmin(d2)), d2.shape)  # row-major: ties as documented
            out[rows[r]] = idx[j]
            d2[r, :] = np.inf
            d2[:, j] = np.inf
    return out
