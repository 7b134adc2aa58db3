"""Tensor primitives shared by more than one stage."""

from __future__ import annotations

import torch
from torch import Tensor


def row_norm(h: Tensor, eps: float = 1e-5) -> Tensor:
    """What ``nn.InstanceNorm1d(H)`` does to a 2-D batch ``[..., H]``: standardise each row.

    ``row_norm(h) = (h - mean(h)) / sqrt(var(h) + eps)`` over the last axis, with the biased
    variance and no affine parameters. On a ``[B, H]`` input, InstanceNorm1d reads it as
    unbatched (channels = B, length = H) and normalises every row across its H features; this
    does the same on any leading shape (a batch of one included) without the channel-count
    warning. Used by h_theta (discovery) and by PW-Net's projections.
    """
    mean = h.mean(dim=-1, keepdim=True)  # [..., 1]
    var = h.var(dim=-1, unbiased=False, keepdim=True)  # [..., 1]
    return (h - mean) / torch.sqrt(var + eps)
