"""Synthetic latents for the discovery tests: classes on curved 2-D sheets."""

from __future__ import annotations

import numpy as np


def unit(x: np.ndarray) -> np.ndarray:
    return x / np.linalg.norm(x, axis=1, keepdims=True)


def manifold_classes(n_per_class: int, n_classes: int, dim: int = 64, seed: int = 0,
                     noise: float = 0.01):
    """Classes on separate curved 2-D manifolds (curved sheets) in R^dim.

    Class c: ``x = o_c + 3 (cos u a_c + sin u b_c) + v w_c + 0.3 v^2 t_c`` with random
    orthonormal directions per class and an offset ``o_c`` far from the others.
    Returns latents float32 [n, dim], labels int64 [n], and a function giving the distance
    of points to the noise-free manifold of a class (by dense sampling).
    """
    rng = np.random.default_rng(seed)
    Z, y, params = [], [], []
    for c in range(n_classes):
        Q, _ = np.linalg.qr(rng.normal(size=(dim, 4)))
        o = rng.normal(size=dim) * 6.0
        u = rng.uniform(0, np.pi, n_per_class)
        v = rng.uniform(-1, 1, n_per_class)
        pts = o + 3 * (np.cos(u)[:, None] * Q[:, 0] + np.sin(u)[:, None] * Q[:, 1]) \
            + v[:, None] * Q[:, 2] + 0.3 * (v ** 2)[:, None] * Q[:, 3]
        Z.append(pts + noise * rng.normal(size=pts.shape))
        y.append(np.full(n_per_class, c))
        params.append((o, Q))

    def dist_to_manifold(x: np.ndarray, c: int) -> np.ndarray:
        o, Q = params[c]
        u, v = np.meshgrid(np.linspace(0, np.pi, 200), np.linspace(-1, 1, 60))
        u, v = u.ravel(), v.ravel()
        M = o + 3 * (np.cos(u)[:, None] * Q[:, 0] + np.sin(u)[:, None] * Q[:, 1]) \
            + v[:, None] * Q[:, 2] + 0.3 * (v ** 2)[:, None] * Q[:, 3]
        d2 = ((x[:, None, :] - M[None]) ** 2).sum(-1)
        return np.sqrt(d2.min(1))

    return (np.concatenate(Z).astype(np.float32), np.concatenate(y).astype(np.int64),
            dist_to_manifold)
