"""Class proxies: the trained theta_q and its momentum copy theta_m."""

from __future__ import annotations

import torch
from torch import Tensor, nn

from core.discovery.arrays import ProxyArrays  # noqa: F401 - re-exported: its home before arrays.py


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
