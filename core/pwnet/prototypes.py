"""Prototype sources: which real states a PW-Net compares against.

Every source returns :class:`Prototypes` (dataset rows and their classes); all of them feed
the same PW-Net. Sources, one module each in :mod:`core.pwnet.sources`:

``ppa``        RUN/discovery/prototypes.json (Principal Prototype Analysis, stage 2).
``heuristic``  PW-Net's: canonical action -> nearest sample in action space; discrete
               actions: class mean of z -> nearest sample of that class.
``kmeans``     k-means centres snapped to real latents (see :mod:`.sources.kmeans`).
``learned``    PW-Net*: prototypes learned with the policy loss, snapped to real states.
``random``     control: random real states of each class, seeded.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np

from core.errors import PPAError
from core.pwnet.config import SOURCES, PWNetConfig

if TYPE_CHECKING:
    from core.pwnet.model import PWNet
    from core.pwnet.task import Task


@dataclass
class Prototypes:
    """Prototypes as dataset rows.

    Attributes
    ----------
    indices : ndarray of int64 [P]
        Dataset rows whose latents are the prototypes.
    labels : ndarray of int64 [P]
        The class each prototype votes for (its row of W').
    source : str
        Name of the source.
    projection : str
        PW-Net projection the source asks for (``identity`` for continuous k-means).
    train_head : bool
        Whether W' is trained (continuous k-means only).
    model : PWNet or None
        A PW-Net the source already trained (PW-Net*); ``None`` means "train the standard one".
    meta : dict
        Anything worth recording (missing classes, seeds).
    """

    indices: np.ndarray
    labels: np.ndarray
    source: str
    projection: str = "per_prototype"
    train_head: bool = False
    model: PWNet | None = None
    meta: dict[str, Any] = field(default_factory=dict)

    def to_dict(self) -> dict[str, Any]:
        """JSON-able summary."""
        return {"source": self.source, "indices": [int(i) for i in self.indices],
                "labels": [int(c) for c in self.labels], "projection": self.projection,
                "train_head": self.train_head, "meta": self.meta}


def nearest(points: np.ndarray, target: np.ndarray, k: int = 1) -> np.ndarray:
    """Positions of the ``k`` rows of ``points`` nearest to ``target`` (Euclidean), nearest first."""
    d = ((np.asarray(points, np.float64) - np.asarray(target, np.float64)[None]) ** 2).sum(1)
    k = min(k, len(d))
    part = np.argpartition(d, k - 1)[:k] if k < len(d) else np.arange(len(d))
    return part[np.argsort(d[part], kind="stable")]


def class_rows(task: Task) -> dict[int, np.ndarray]:
    """Training rows of every class that occurs in them."""
    lab = task.ds.labels[task.train_rows]
    return {c: task.train_rows[lab == c] for c in range(task.n_classes) if np.any(lab == c)}


def select_prototypes(name: str, task: Task, per_class: int = 1, seed: int = 0,
                      pwnet: PWNetConfig | None = None) -> Prototypes:
    """Run the prototype source ``name`` on ``task``.

    Parameters
    ----------
    name : str
        One of ``ppa``, ``heuristic``, ``kmeans``, ``learned``, ``random``.
    task : Task
        The run's dataset and its split.
    per_class : int
        Prototypes per class (ignored by ``ppa``, which takes what discovery found).
    seed : int
        Seed of the random, k-means and learned sources.
    pwnet : PWNetConfig, optional
        Training knobs (the learned source trains a PW-Net* with them).
    """
    from core.pwnet.sources import SOURCE_FUNCTIONS

    if name not in SOURCES:
        raise PPAError(f"unknown prototype source {name!r}; choose one of {', '.join(SOURCES)}")
    if per_class < 1:
        raise PPAError(f"--per-class must be at least 1, got {per_class}")
    protos = SOURCE_FUNCTIONS[name](task, per_class=per_class, seed=seed, pwnet=pwnet or PWNetConfig())
    if len(protos.indices) == 0:
        raise PPAError(f"prototype source {name!r} found no prototypes in {task.ds.path}")
    return protos
