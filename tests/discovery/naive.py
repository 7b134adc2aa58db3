"""Naive twin of patches and similarities, written straight from docs/method.md
("Patches", "Similarity and the nearest-anchor choice") with Python loops.

Reference for the vectorised kernel in ``core.discovery`` (tests and benchmark). numpy
float64; one SVD per tried candidate, explicit projections per pair. Constants (radius
floor, rank tolerance) are the ones the spec's edge cases need and match the kernel's.
"""

from __future__ import annotations

import math

import numpy as np

RADIUS_EPS = 1e-12
RANK_RTOL = 1e-9


def _quality_ok(pts: np.ndarray, m: int, T: float) -> bool:
    mean = pts.mean(axis=0)
    Y = pts - mean
    r = math.sqrt(float(np.mean(np.sum(Y * Y, axis=1))))
    if r <= RADIUS_EPS:
        return True  # a patch of identical points has quality 1
    q = min(m, len(pts) - 1)
    _, _, vt = np.linalg.svd(Y, full_matrices=False)
    V = vt[:q].T  # [d, q]
    for x in pts:
        x_hat = mean + V @ (V.T @ (x - mean))
        quality = 1.0 - float(np.linalg.norm(x - x_hat)) / r
        if quality < T:
            return False
    return True


def _basis(pts: np.ndarray, m: int) -> np.ndarray:
    Y = pts - pts.mean(axis=0)
    d = pts.shape[1]
    _, sv, vt = np.linalg.svd(Y, full_matrices=False)
    total = float(np.sum(sv**2))
    P = np.zeros((d, m))
    if math.sqrt(total / len(pts)) <= RADIUS_EPS:
        return P  # identical points: no direction
    for c in range(min(m, len(sv))):
        if sv[c] ** 2 > RANK_RTOL * total:
            P[:, c] = vt[c]
    return P


def naive_patches(E: np.ndarray, anchors, m: int = 3, n_candidates: int = 20, T: float = 0.9):
    """Greedy patches per anchor: list of (member list, centre [d], basis [d, m])."""
    E = np.asarray(E, dtype=np.float64)
    N = len(E)
    out = []
    for a in anchors:
        a = int(a)
        dist = []
        for j in range(N):
            dist.append(-1.0 if j == a else math.sqrt(float(np.sum((E[j] - E[a]) ** 2))))
        order = sorted(range(N), key=lambda j: (dist[j], j))
        X = order[:m]
        for c in order[m:m + n_candidates]:
            trial = X + [c]
            if _quality_ok(E[trial], m, T):
                X = trial
        out.append((X, E[X].mean(axis=0), _basis(E[X], m)))
    return out


def naive_similarity(E: np.ndarray, anchors, patches, n_alpha: float = 4.0,
                     n_beta: float = 0.5) -> np.ndarray:
    """s [N, N] from naive patches: nearest containing anchor's patch, else nearest anchor."""
    E = np.asarray(E, dtype=np.float64)
    N = len(E)
    assign = []
    for i in range(N):
        best, best_d, best_any, best_any_d = -1, math.inf, -1, math.inf
        for p, a in enumerate(anchors):
            dd = float(np.sum((E[i] - E[int(a)]) ** 2))
            if dd < best_any_d:
                best_any, best_any_d = p, dd
            if i in patches[p][0] and dd < best_d:
                best, best_d = p, dd
        assign.append(best if best >= 0 else best_any)
    s1 = np.zeros((N, N))
    for i in range(N):
        for j in range(N):
            P = patches[assign[j]][2]
            proj = E[j] + P @ (P.T @ (E[i] - E[j]))
            o = float(np.linalg.norm(E[i] - proj))
            pd = float(np.linalg.norm(proj - E[j]))
            s1[i, j] = (1 + o * o) ** (-n_alpha) * (1 + pd) ** (-n_beta)
    s = np.zeros((N, N))
    for i in range(N):
        for j in range(N):
            s[i, j] = 1.0 if i == j else (s1[i, j] + s1[j, i]) / 2
    return s
