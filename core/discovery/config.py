"""Hyper-parameters of prototype discovery (Principal Prototype Analysis on manifold)."""

from __future__ import annotations

from dataclasses import asdict, dataclass, fields
from typing import Any


@dataclass
class DiscoveryConfig:
    """Every knob of stage 2 (prototype discovery); the defaults are the paper's."""

    m: int = 3
    """Dimension of every local linear patch (PCA rank); the initial set is the anchor plus m-1 neighbours."""

    T: float = 0.9
    """Reconstruction-quality threshold: every member x of a patch needs 1 - ||x - x_hat|| / r >= T."""

    delta: float = 2.0
    """Scale of the manifold loss: target distance delta * (1 - s); 2 is the diameter of the unit sphere."""

    n_alpha: float = 4.0
    """Exponent N_alpha of the orthogonal-distance factor (1 + o^2)^-N_alpha of the similarity."""

    n_beta: float = 0.5
    """Exponent N_beta of the projected-distance factor (1 + p)^-N_beta of the similarity."""

    alpha: float = 32.0
    """Proxy-Anchor scale alpha (sharpness of the log-sum-exp)."""

    eps: float = 0.1
    """Proxy-Anchor margin epsilon (a distance between unit vectors)."""

    gamma: float = 0.99
    """Momentum of the proxy copy: theta_m <- gamma theta_m + (1 - gamma) theta_q after every step."""

    k: int = 20
    """Number of further neighbours tried, in order of distance, when growing a patch."""

    n_anchors: int = 16
    """Anchors (patches) per mini-batch; the paper leaves this open (the authors use one per label)."""

    epochs: int = 200
    """Training epochs over the dataset."""

    batch_size: int = 128
    """Mini-batch size N."""

    lr: float = 1e-3
    """Learning rate of both Adam optimisers (network and proxies)."""

    lr_decay: float = 0.97
    """ExponentialLR factor, applied once per epoch to both optimisers."""

    embed_dim: int = 50
    """Output size of h_theta (the prototype / embedding size)."""

    prototypes_per_class: int = 1
    """Proxies (hence prototypes) per class K; the paper's main results use 1."""

    seed: int = 0
    """Seed of initialisation, shuffling and anchor sampling (same seed, same prototypes on CPU)."""

    device: str = "auto"
    """Torch device: "auto" (CUDA when available, else CPU), "cpu", "cuda", "cuda:1", ..."""

    def to_dict(self) -> dict[str, Any]:
        """Return the config as a plain JSON-able dict."""
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> DiscoveryConfig:
        """Build a config from a dict, ignoring unknown keys (forward compatibility)."""
        names = {f.name for f in fields(cls)}
        return cls(**{k: v for k, v in d.items() if k in names})
