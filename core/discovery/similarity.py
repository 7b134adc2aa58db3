"""Manifold similarity between points, from local linear patches.

For a pair (i, j), with ``P_j`` the basis of the patch assigned to point j and ``e_j`` as the
patch's origin::

    proj  = e_j + P_j P_j^T (e_i - e_j)
    o     = ||e_i - proj||                  (orthogonal distance to j's patch)
    p     = ||proj - e_j|| = ||P_j^T (e_i - e_j)||   (distance along it; P_j orthonormal)
    s'(i, j) = (1 + o^2)^(-N_alpha) * (1 + p)^(-N_beta)
    s(i, j)  = (s'(i, j) + s'(j, i)) / 2,   s(i, i) = 1.

Patch assignment (our choice; the paper is silent): a point uses the patch of its nearest
anchor among the patches that contain it; a point in no patch uses the patch of its nearest
anchor overall. Ties go to the lower patch position (why: docs/method.md, "Similarity and
the nearest-anchor choice").

Vectorised without an N x N x d tensor: with the projections ``E P`` [N, n, m],
``p^2 = ||P^T e_i - P^T e_j||^2`` (P = P_a(j)) from one gathered N x N x m difference (m is
small; an earlier ``[N, n m] x [n m, N]`` product for the cross term cost n/m times more), and
``o^2 = ||e_i - e_j||^2 - p^2`` (clamped at 0). When numba imports, the N x N part runs
fused in :func:`core.discovery._numba_kernels.fused_manifold_similarity` (same arithmetic, ~2x cheaper).
"""

from __future__ import annotations

import numpy as np
import torch
from torch import Tensor

from core.discovery import _numba_kernels
from core.discovery._blas import single_blas
from core.discovery.patches import Patches, _sq_dists_to


def _two_a(a: float) -> int:
    """``2a`` when it is a small integer (repeated squaring applies), else -1."""
    two_a = 2.0 * a
    return int(round(two_a)) if two_a == round(two_a) and 0 <= two_a <= 32 else -1


def _inv_pow(x: np.ndarray, a: float) -> np.ndarray:
    """``x ** -a`` for x >= 1, by repeated squaring when 2a is a small integer (3x cheaper)."""
    two_a = 2.0 * a
    if two_a != round(two_a) or not 0 <= two_a <= 32:
        return np.exp(-a * np.log(x))
    r = 1.0 / x
    out = np.sqrt(r) if int(round(two_a)) % 2 else np.ones_like(x)
    e = int(round(two_a)) // 2
    while e:
        if e & 1:
            out = out * r
        e >>= 1
        if e:
            r = r * r
    return out


def _assign_np(X: np.ndarray, anchors: np.ndarray, members: np.ndarray,
               sq_dists: np.ndarray | None = None) -> np.ndarray:
    if sq_dists is not None and sq_dists.shape == (len(anchors), len(X)):
        d2 = sq_dists.T  # [N, n], from build_patches
    else:
        d2 = _sq_dists_to(X, X[anchors]).T  # differences: exact ties for duplicates
    contain = np.zeros(d2.shape, dtype=bool)
    rows, cols = np.nonzero(members >= 0)
    contain[members[rows, cols], rows] = True
    inside = np.where(contain, d2, np.inf).argmin(1)  # first minimum: lower patch on ties
    return np.where(contain.any(1), inside, d2.argmin(1))


def assign_patches(points: Tensor, patches: Patches) -> Tensor:
    """Index of the patch each point uses: [N] int64 (see module docstring for the rule).

    Parameters
    ----------
    points : Tensor [N, d]
        The points the patches were built on.
    patches : Patches
    """
    X = points.detach().to("cpu", torch.float64).numpy()
    a = _assign_np(X, patches.anchors.cpu().numpy(), patches.members.cpu().numpy(),
                   patches.sq_dists)
    return torch.from_numpy(a).to(points.device)


@torch.no_grad()
def manifold_similarity(points: Tensor, patches: Patches, n_alpha: float = 4.0,
                        n_beta: float = 0.5) -> Tensor:
    """Symmetric manifold similarity matrix s [N, N] (float64, no gradient), diagonal 1.

    Computed in numpy float64 on the CPU (tiny arrays: per-op overhead dominates) and
    returned on the device of ``points``.

    Parameters
    ----------
    points : Tensor [N, d]
        Embeddings the patches were built on.
    patches : Patches
        Output of :func:`~core.discovery.patches.build_patches` on ``points``.
    n_alpha, n_beta : float
        Decay exponents of the orthogonal and projected factors.
    """
    with single_blas():
        s = _similarity_np(points.detach().to("cpu", torch.float64).numpy(), patches,
                           n_alpha, n_beta)
    return torch.from_numpy(s).to(points.device)


def _similarity_np(X: np.ndarray, patches: Patches, n_alpha: float, n_beta: float) -> np.ndarray:
    N, d = X.shape
    B = patches.bases.cpu().numpy()  # [n, d, m]
    n, _, m = B.shape
    a = _assign_np(X, patches.anchors.cpu().numpy(), patches.members.cpu().numpy(),
                   patches.sq_dists)  # [N]
    XP = (X @ B.transpose(1, 0, 2).reshape(d, n * m)).reshape(N, n, m)  # P_a^T e_i
    if _numba_kernels.ready():  # the same arithmetic, fused (no N x N temporaries)
        return _numba_kernels.fused_manifold_similarity(XP, a, (X * X).sum(-1), X @ X.T, float(n_alpha),
                                         _two_a(n_alpha), float(n_beta), _two_a(n_beta))
    # p^2 = ||P_a(j)^T e_i - P_a(j)^T e_j||^2, gathered per column j (N x N x m, no N x n m
    # x N product and no cancellation)
    diff = XP[:, a, :] - XP[np.arange(N), a][None, :, :]  # [N(i), N(j), m]
    p2 = np.einsum("ijk,ijk->ij", diff, diff)
    sq = (X * X).sum(-1)
    d2 = sq[:, None] + sq[None, :] - 2.0 * (X @ X.T)  # [N, N] ||e_i - e_j||^2
    o2 = np.maximum(d2 - p2, 0.0)
    s1 = _inv_pow(1.0 + o2, n_alpha) * _inv_pow(1.0 + np.sqrt(p2), n_beta)  # s'(i, j)
    s = 0.5 * (s1 + s1.T)
    np.fill_diagonal(s, 1.0)
    return s
