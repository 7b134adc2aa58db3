"""Hyper-parameters of PW-Net (docs/method.md, "PW-Net") and of the ``ppa pwnet`` command."""

from __future__ import annotations

from dataclasses import asdict, dataclass, fields
from pathlib import Path
from typing import Annotated, Any

import tyro

from core.threads import DEFAULT_THREADS

PROJECTIONS = ("per_prototype", "shared", "identity")
SOURCES = ("ppa", "ppa-stable", "heuristic", "human", "kmeans", "learned", "random")


@dataclass
class PWNetConfig:
    """Training knobs of a PW-Net; the defaults are PW-Net's (Kenny et al.), see docs/method.md."""

    hidden: int = 50
    """Width of every projection h_j = Linear(d_z, H) -> InstanceNorm1d -> ReLU -> Linear(H, H)."""
    epochs: int = 10
    """Training epochs over the (training part of the) dataset."""
    lr: float = 1e-2
    """Adam learning rate."""
    lr_decay: float = 0.97
    """ExponentialLR factor, applied once per epoch."""
    weight_decay: float = 0.0
    """Adam weight decay (PW-Net* uses 1e-8)."""
    batch_size: int = 128
    """Mini-batch size."""
    projection: str = "per_prototype"
    """``per_prototype`` (one h_j per prototype, the PW-Net), ``shared`` (one h for all, PW-Net*)
    or ``identity`` (similarity measured in z space directly, the k-means baseline)."""
    train_head: bool = False
    """Train W' as well (only the continuous k-means baseline does); otherwise W' is a fixed buffer."""
    seed: int = 0
    """Seed of the projections' initialisation and of the mini-batch order."""

    def to_dict(self) -> dict[str, Any]:
        """The config as a JSON-able dict."""
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> PWNetConfig:
        """Build a config from a dict, ignoring unknown keys."""
        names = {f.name for f in fields(cls)}
        return cls(**{k: v for k, v in d.items() if k in names})


@dataclass
class PWNetRunConfig:
    """Train one PW-Net on a run's dataset with the prototypes of one source; save it to RUN/pwnet/SRC/."""

    run: Annotated[Path, tyro.conf.Positional, tyro.conf.arg(metavar="RUN")]
    """Run directory (holds dataset/, and discovery/ for the ppa source)."""
    prototypes: str = "ppa"
    """Prototype source: ppa (RUN/discovery/prototypes.json), ppa-stable (3 discovery seeds vote
    among fixed candidate states), heuristic, human (the set a person curated: RUN/pwnet/human/prototypes.json),
    kmeans, learned (PW-Net*) or random."""
    prototypes_per_class: Annotated[int | None, tyro.conf.arg(help_behavior_hint="")] = None
    """Prototypes per action class K (heuristic, kmeans, learned, random; ppa takes what
    discovery found). Default: the run's recorded K (RUN/settings.json), else 1; a value that
    disagrees with the recorded one is refused."""
    fill_missing: Annotated[str | None, tyro.conf.arg(help_behavior_hint="")] = None
    """Missing-class rule, the same for every source: none (a class the source gives no prototype
    keeps none) or heuristic (it gets the heuristic source's prototype); recorded in the output.
    Default: the run's recorded rule (RUN/settings.json), else heuristic; a value that disagrees
    with the recorded one is refused."""
    seed: int = 0
    """Seed of the PW-Net training (and of the random / learned / kmeans sources)."""
    epochs: int = 10
    """PW-Net training epochs."""
    holdout: Annotated[float | None, tyro.conf.arg(help_behavior_hint="")] = None
    """Fraction of the dataset's episodes held out of training (fidelity is measured on them).
    Default: the run's recorded split (RUN/settings.json), else 0.2; a value that disagrees
    with the recorded one is refused."""
    policy: Annotated[Path | None, tyro.conf.arg(help_behavior_hint="")] = None
    """Black-box policy to take the encoder from (default: the one the dataset was collected with)."""
    threads: int = DEFAULT_THREADS
    """CPU threads for torch, numba and BLAS, recorded in the output (1 is fastest on a shared machine)."""
