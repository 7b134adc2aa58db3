"""Grounding: each learned proxy becomes a real training sample of its own class."""

from __future__ import annotations

import numpy as np


def ground_proxies(embeddings: np.ndarray, labels: np.ndarray, proxies: np.ndarray,
                   proxy_labels: np.ndarray) -> np.ndarray:
    """Nearest sample of the proxy's own class, in embedding space, per proxy.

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
    (see :func:`missing_classes`).
    """
    emb = np.asarray(embeddings, dtype=np.float64)
    labels = np.asarray(labels)
    q = np.asarray(proxies, dtype=np.float64)
    q = q / np.maximum(np.linalg.norm(q, axis=1, keepdims=True), 1e-12)
    out = np.full(len(q), -1, dtype=np.int64)
    for p, (vec, c) in enumerate(zip(q, proxy_labels, strict=True)):
        idx = np.flatnonzero(labels == c)
        if idx.size == 0:
            continue
        d2 = np.sum((emb[idx] - vec) ** 2, axis=1)
        out[p] = idx[int(np.argmin(d2))]
    return out


def missing_classes(labels: np.ndarray, n_classes: int) -> list[int]:
    """Classes in ``range(n_classes)`` with no sample in ``labels`` (they get no prototype)."""
    counts = np.bincount(np.asarray(labels, dtype=np.int64), minlength=n_classes)
    return [int(c) for c in np.flatnonzero(counts[:n_classes] == 0)]
