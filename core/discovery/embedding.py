"""The embedding network h_theta and its projection onto the unit sphere."""

from __future__ import annotations

import torch
from torch import Tensor, nn

from core.ops import row_norm


def normalize(x: Tensor, eps: float = 1e-12) -> Tensor:
    """Project rows onto the unit sphere, ``x / max(||x||, eps)``.

    A row of zeros stays zero (it has no direction) instead of becoming NaN.

    Parameters
    ----------
    x : Tensor [..., d]
    eps : float
        Floor on the norm.
    """
    return x / x.norm(dim=-1, keepdim=True).clamp_min(eps)


class Embedding(nn.Module):
    """``h_theta = Linear(d_z, D) -> InstanceNorm1d(D) -> ReLU``, followed by ``e = h / ||h||``.

    On a 2-D batch [B, D], ``nn.InstanceNorm1d(D)`` reads the input as unbatched (channels=B,
    length=D), so it standardises each sample across its D features (no affine parameters, no
    running statistics). We compute exactly that with :func:`core.ops.row_norm`, which also
    works for a batch of one and raises no channel-count warning.

    Parameters
    ----------
    d_z : int
        Size of the black box's latent z.
    embed_dim : int
        Output size D (50 in the paper).
    """

    def __init__(self, d_z: int, embed_dim: int = 50) -> None:
        super().__init__()
        self.linear = nn.Linear(d_z, embed_dim)
        self.d_z = d_z
        self.embed_dim = embed_dim

    def features(self, z: Tensor) -> Tensor:
        """Un-normalised ``h_theta(z)``: [B, d_z] -> [B, D]."""
        h = self.linear(z)  # [B, D]
        # standardise each sample across its features (what InstanceNorm1d does per channel row)
        h = row_norm(h)  # [B, D]
        return torch.relu(h)

    def forward(self, z: Tensor) -> Tensor:
        """Unit embeddings ``e = h_theta(z) / ||h_theta(z)||``: [B, d_z] -> [B, D]."""
        return normalize(self.features(z))
