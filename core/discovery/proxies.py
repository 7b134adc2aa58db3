"""Class proxies: the trained theta_q and its momentum copy theta_m."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from torch import Tensor, nn


class Proxies(nn.Module):
    """K proxies per class, ``theta_q`` (trained by its own Adam) and ``theta_m`` (momentum).

    ``theta_m`` starts equal to ``theta_q`` and after every optimiser step is updated::

        theta_m <- gamma * theta_m + (1 - gamma) * theta_q

    Proxy ``p`` belongs to class ``p // K`` (``labels``).

    Parameters
    ----------
    n_classes : int
    dim : int
        Embedding size D.
    per_class : int
        K.
    gamma : float
        Momentum.
    generator : torch.Generator, optional
        Source of the random (standard normal) initialisation.
    """

    def __init__(self, n_classes: int, dim: int, per_class: int = 1, gamma: float = 0.99,
                 generator: torch.Generator | None = None) -> None:
        super().__init__()
        P = n_classes * per_class
        init = torch.randn(P, dim, generator=generator)  # [P, D]
        self.theta_q = nn.Parameter(init.clone())
        self.register_buffer("theta_m", init.clone())
        self.register_buffer("labels", torch.arange(n_classes).repeat_interleave(per_class))
        self.gamma = gamma
        self.per_class = per_class

    @torch.no_grad()
    def momentum_update(self) -> None:
        """``theta_m <- gamma theta_m + (1 - gamma) theta_q`` (in place)."""
        self.theta_m.mul_(self.gamma).add_(self.theta_q.detach(), alpha=1.0 - self.gamma)

    def forward(self) -> Tensor:
        """The trained proxies theta_q [P, D]."""
        return self.theta_q


@dataclass(frozen=True)
class ProxyArrays:
    """Trained proxies as arrays, as ``RUN/discovery/proxies.npz`` holds them."""

    theta_q: np.ndarray  # [P, D] float32, as trained (not normalised)
    theta_m: np.ndarray  # [P, D] float32, the momentum copy (what grounding reads)
    labels: np.ndarray  # [P] int64, class of each proxy

    def save(self, path: str | Path) -> None:
        """Write ``proxies.npz`` (keys ``theta_q``, ``theta_m``, ``proxy_labels``)."""
        np.savez(path, theta_q=self.theta_q, theta_m=self.theta_m, proxy_labels=self.labels)

    @classmethod
    def load(cls, path: str | Path) -> ProxyArrays:
        """Read ``proxies.npz``; raises ValueError when the shapes do not agree."""
        with np.load(path, allow_pickle=False) as f:
            q, m = f["theta_q"].astype(np.float32), f["theta_m"].astype(np.float32)
            labels = f["proxy_labels"].astype(np.int64)
        if q.ndim != 2 or q.shape != m.shape or labels.shape != (len(q),):
            raise ValueError(f"{path}: theta_q {q.shape}, theta_m {m.shape} and proxy_labels "
                             f"{labels.shape} do not agree (expected [P, D], [P, D], [P])")
        return cls(q, m, labels)
