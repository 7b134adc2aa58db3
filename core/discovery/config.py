"""Hyper-parameters of prototype discovery (Principal Prototype Analysis on manifold)."""

from __future__ import annotations

import dataclasses
from dataclasses import asdict, dataclass, fields
from pathlib import Path
from typing import Annotated, Any

import tyro

from core.threads import DEFAULT_THREADS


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
    """Patch candidates: further nearest neighbours tried, in order of distance, when growing a
    patch (``n_candidates`` of :func:`~core.discovery.patches.build_patches`). Named ``k`` as in
    the paper, the ``--k`` flag and stored ``discovery/config.json`` files; not the ``k`` of
    prototype records (a prototype's rank within its class) nor K (``prototypes_per_class``)."""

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
    """K: proxies (hence prototypes) per class; the paper's main results use 1. Not ``k``."""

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


_D = DiscoveryConfig


@dataclass
class DiscoverConfig:
    """Discover prototypes for a run: PPA on manifold over RUN/dataset, saved to RUN/discovery."""

    run: Annotated[Path, tyro.conf.Positional]
    """Run directory (holds dataset/; discovery/ is written there)."""

    m: int = _D.m
    """Dimension of every local linear patch (PCA rank)."""
    T: float = _D.T
    """Reconstruction-quality threshold every patch member must reach."""
    delta: float = _D.delta
    """Scale of the manifold loss (2 = diameter of the unit sphere)."""
    n_alpha: float = _D.n_alpha
    """Decay exponent of the orthogonal-distance factor of the similarity."""
    n_beta: float = _D.n_beta
    """Decay exponent of the projected-distance factor of the similarity."""
    alpha: float = _D.alpha
    """Proxy-Anchor scale."""
    eps: float = _D.eps
    """Proxy-Anchor margin (a distance between unit vectors)."""
    gamma: float = _D.gamma
    """Momentum of the proxy copy theta_m."""
    k: int = _D.k
    """Patch candidates: further nearest neighbours tried when growing a patch (not K)."""
    n_anchors: int = _D.n_anchors
    """Anchors (patches) per mini-batch."""
    epochs: int = _D.epochs
    """Training epochs."""
    batch_size: int = _D.batch_size
    """Mini-batch size."""
    lr: float = _D.lr
    """Learning rate of both Adam optimisers."""
    lr_decay: float = _D.lr_decay
    """ExponentialLR factor per epoch."""
    embed_dim: int = _D.embed_dim
    """Embedding (prototype) size."""
    prototypes_per_class: Annotated[int | None, tyro.conf.arg(help_behavior_hint="")] = None
    """K: prototypes per class (not --k, the patch candidates), recorded for the run
    (RUN/settings.json) and read by every later stage (default: the run's recorded K, else 1)."""
    seed: int = _D.seed
    """Seed (same seed, same prototypes on CPU)."""
    device: str = _D.device
    """Torch device: auto, cpu, cuda, cuda:1, ..."""
    threads: int = DEFAULT_THREADS
    """CPU threads for torch, numba and BLAS, recorded in the output (1 is fastest on a shared machine)."""
    holdout: Annotated[float | None, tyro.conf.arg(help_behavior_hint="")] = None
    """Fraction of episodes held out of discovery (every round(1/holdout)-th), recorded for the
    run (RUN/settings.json) and read by every later stage, so held-out states never become
    prototypes (default: the run's recorded split, else 0.2)."""
    viewer_patches: int = 64
    """Number of patches (random anchors over the whole dataset) saved for the viewer."""
    progress: bool = True
    """Show a progress bar."""

    def discovery_config(self, prototypes_per_class: int | None = None) -> DiscoveryConfig:
        """The :class:`DiscoveryConfig` part of this command's arguments, with K resolved
        (``prototypes_per_class``: the run's; default: the flag, else the paper's 1)."""
        names = [f.name for f in dataclasses.fields(DiscoveryConfig)]
        values = {n: getattr(self, n) for n in names}
        k = prototypes_per_class if prototypes_per_class is not None else self.prototypes_per_class
        values["prototypes_per_class"] = _D.prototypes_per_class if k is None else k
        return DiscoveryConfig(**values)
