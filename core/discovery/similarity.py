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
anchor overall. Ties go to the lower patch position.

Vectorised without an N x N x d tensor: ``c_ij = P_a(j)^T e_i - P_a(j)^T e_j`` comes from the
projections ``E P`` [N, n, m]; ``p^2 = ||c_ij||^2`` and ``o^2 = ||e_i - e_j||^2 - p^2``.
"""

from __future__ import annotations

import torch
from torch import Tensor

from .patches import Patches, _sq_dists_to


def assign_patches(points: Tensor, patches: Patches) -> Tensor:
    """Index of the patch each point uses: [N] int64 (see module docstring for the rule).

    Parameters
    ----------
    points : Tensor [N, d]
        The points the patches were built on.
    patches : Patches
    """
    X = points.detach().to(torch.float64)
    d2 = _sq_dists_to(X, X[patches.anchors]).T  # [N, n]: squared distance point -> anchor
    contain = patches.membership(X.shape[0])  # [N, n]
    inf = torch.full_like(d2, float("inf"))
    inside = torch.where(contain, d2, inf).argmin(1)
    overall = d2.argmin(1)
    return torch.where(contain.any(1), inside, overall)


@torch.no_grad()
def manifold_similarity(points: Tensor, patches: Patches, n_alpha: float = 4.0,
                        n_beta: float = 0.5) -> Tensor:
    """Symmetric manifold similarity matrix s [N, N] (float64, no gradient), diagonal 1.

    Parameters
    ----------
    points : Tensor [N, d]
        Embeddings the patches were built on.
    patches : Patches
        Output of :func:`~core.discovery.patches.build_patches` on ``points``.
    n_alpha, n_beta : float
        Decay exponents of the orthogonal and projected factors.
    """
    X = points.detach().to(torch.float64)  # [N, d]
    N = X.shape[0]
    a = assign_patches(X, patches)  # [N]
    XP = torch.einsum("id,adm->iam", X, patches.bases)  # [N, n, m]: P_a^T e_i
    ar = torch.arange(N, device=X.device)
    # c[i, j] = P_a(j)^T e_i - P_a(j)^T e_j
    c = XP[:, a, :] - XP[ar, a, :][None, :, :]  # [N(i), N(j), m]
    p2 = (c * c).sum(-1)  # [N, N]
    sq = (X * X).sum(-1)
    d2 = (sq[:, None] + sq[None, :] - 2.0 * (X @ X.T)).clamp_min(0.0)  # [N, N]
    o2 = (d2 - p2).clamp_min(0.0)
    s1 = (1.0 + o2).pow(-n_alpha) * (1.0 + p2.sqrt()).pow(-n_beta)  # s'(i, j)
    s = 0.5 * (s1 + s1.T)
    s.fill_diagonal_(1.0)
    return s
