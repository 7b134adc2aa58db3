"""Manifold point-to-point loss."""

from __future__ import annotations

import torch
from torch import Tensor, nn


def pairwise_distances(e: Tensor, floor: float = 1e-12) -> Tensor:
    """Euclidean distances [N, N] with a gradient that stays finite at coincident points.

    ``||e_i - e_j||^2`` is clamped below at ``floor`` before the square root, so duplicates
    (and the diagonal) get distance ``sqrt(floor)`` and zero gradient instead of NaN.
    """
    sq = (e * e).sum(-1)  # [N]
    d2 = sq[:, None] + sq[None, :] - 2.0 * (e @ e.T)  # [N, N]
    return d2.clamp_min(floor).sqrt()


def manifold_loss(e: Tensor, s: Tensor, delta: float = 2.0) -> Tensor:
    """``mean_{i != j} (delta (1 - s_ij) - ||e_i - e_j||)^2``.

    Parameters
    ----------
    e : Tensor [N, D]
        Unit embeddings (gradient flows through these only).
    s : Tensor [N, N]
        Manifold similarities, used as fixed targets (detached here).
    delta : float
        Distance assigned to fully dissimilar pairs (2 = diameter of the unit sphere).

    Returns
    -------
    Tensor []: the loss (0 for N < 2).
    """
    N = e.shape[0]
    if N < 2:
        return e.sum() * 0.0
    target = delta * (1.0 - s.detach().to(e.dtype))  # [N, N]
    r2 = (target - pairwise_distances(e)) ** 2  # [N, N]
    # sum over i != j: all entries minus the diagonal (cheaper than boolean indexing)
    return (r2.sum() - torch.diagonal(r2).sum()) / (N * (N - 1))


class ManifoldLoss(nn.Module):
    """Module wrapper of :func:`manifold_loss` with a fixed ``delta``."""

    def __init__(self, delta: float = 2.0) -> None:
        super().__init__()
        self.delta = delta

    def forward(self, e: Tensor, s: Tensor) -> Tensor:
        """See :func:`manifold_loss`."""
        return manifold_loss(e, s, self.delta)
