"""Prototype sources: which real states a PW-Net compares against, and the missing-class rule.

Every source returns :class:`Prototypes` (dataset rows and their classes); all of them feed
the same PW-Net. Sources, one module each in :mod:`core.pwnet.sources`:

``ppa``        RUN/discovery/prototypes.json (Principal Prototype Analysis, stage 2).
``heuristic``  PW-Net's: canonical action -> nearest sample in action space; discrete
               actions: class mean of z -> nearest sample of that class.
``kmeans``     PW-Net's k-means baseline: centres snapped to real latents, similarity in raw z
               (no learned projection; see :mod:`.sources.kmeans`).
``learned``    PW-Net*: prototypes learned with the policy loss, snapped to real states.
``random``     control: random real states of each class, seeded.

One missing-class rule (``--fill-missing``), applied by :func:`select_prototypes` after every
source alike, so no source is compared on a different footing; it is a run setting, recorded
in ``RUN/settings.json`` by the first stage that applies it and read by every later one
(:class:`core.rundir.RunDir`):

``none``       a class the source gave no prototype keeps none: it has no row in ``W'``.
``heuristic``  (default) each such class gets the heuristic source's prototype(s) for it
               (``per_class`` of them), appended after the source's own.

With ``C`` the classes, ``S`` those the source gave a prototype and ``H`` those the heuristic
can give (every class on continuous actions; the classes with a training sample on discrete
ones)::

    filled  = (C - S) & H          (``heuristic``; empty for ``none``)
    missing = C - (S | filled)

both recorded by name in ``meta["filled_classes"]`` / ``meta["missing_classes"]``, with the
rule in ``meta["fill_missing"]`` (and ``meta["unseen_classes"]``: classes with no training
sample).

Why ``heuristic`` by default: on continuous actions a class without a prototype has no row
``±e_k`` in the fixed ``W'``, so the PW-Net can never push that control that way, whatever
its prototypes are worth (HumanoidStandup: discovery grounds only 14 of its 34 classes, and
PPA's PW-Net without a fill reached 42k instead of 164k). Filling keeps every control drivable and turns "which
states" back into the only difference between sources. On discrete actions the rule is a
no-op in practice: every source grounds every class that has a training sample, and an
unseen class (an action the black box never takes) cannot be filled by the heuristic either,
so it stays missing under both choices.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np

from core.data.classes import missing_classes
from core.errors import PPAError
from core.pwnet.config import SOURCES, PWNetConfig
from core.rundir import check_fill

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
        PW-Net projection the source asks for (``identity`` for k-means: similarity in z).
    train_head : bool
        Whether W' is trained (continuous k-means only).
    model : PWNet or None
        A PW-Net the source already trained (PW-Net*); ``None`` means "train the standard one".
    meta : dict
        Anything worth recording: seeds, and after :func:`select_prototypes` the rule
        ``fill_missing`` with ``filled_classes``, ``missing_classes`` and ``unseen_classes``.
    """

    indices: np.ndarray
    labels: np.ndarray
    source: str
    projection: str = "per_prototype"
    train_head: bool = False
    model: PWNet | None = None
    meta: dict[str, Any] = field(default_factory=dict)

    def to_dict(self) -> dict[str, Any]:
        """JSON-able summary (the missing-class rule and its outcome also at the top level)."""
        return {"source": self.source, "indices": [int(i) for i in self.indices],
                "labels": [int(c) for c in self.labels], "projection": self.projection,
                "train_head": self.train_head,
                "fill_missing": self.meta.get("fill_missing"),
                "filled_classes": list(self.meta.get("filled_classes", [])),
                "missing_classes": list(self.meta.get("missing_classes", [])),
                "meta": self.meta}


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


def fill_missing(protos: Prototypes, task: Task, fill: str | None = None,
                 per_class: int | None = None) -> Prototypes:
    """Apply the missing-class rule ``fill`` to a source's prototypes (see the module docstring).

    Parameters
    ----------
    protos : Prototypes
        What the source gave.
    task : Task
        The run's dataset and split (the heuristic prototypes come from its training rows).
    fill : str, optional
        ``none`` or ``heuristic`` (default: the run's rule, ``task.fill_missing``).
    per_class : int, optional
        Heuristic prototypes per filled class (default: the run's K).

    Returns
    -------
    Prototypes
        A copy with the filled prototypes appended (a PW-Net* that came trained gets them as
        further fixed prototypes of its shared projection) and ``meta`` recording the rule.
    """
    fill = check_fill(fill) or task.fill_missing
    names = task.ds.class_names
    have = {int(c) for c in protos.labels}
    lacking = [c for c in range(task.n_classes) if c not in have]
    indices, labels, model = protos.indices, protos.labels, protos.model
    filled: list[int] = []
    if fill == "heuristic" and lacking:
        from core.pwnet.sources import heuristic

        heur = heuristic.select(task, per_class=task.prototypes_per_class if per_class is None
                                else per_class)
        take = np.isin(heur.labels, lacking)
        if take.any():
            indices = np.concatenate([indices, heur.indices[take]]).astype(np.int64)
            labels = np.concatenate([labels, heur.labels[take]]).astype(np.int64)
            filled = sorted({int(c) for c in heur.labels[take]})
            if model is not None:
                from core.pwnet.sources.learned import with_prototypes

                model = with_prototypes(model, task, indices, labels)
    meta = {**protos.meta, "fill_missing": fill,
            "n_source_prototypes": int(protos.meta.get("n_source_prototypes", len(protos.indices))),
            "filled_classes": [names[c] for c in filled],
            "missing_classes": [names[c] for c in lacking if c not in filled],
            "unseen_classes": missing_classes(task.ds.labels[task.train_rows], task.n_classes,
                                              names)}
    return dataclasses.replace(protos, indices=np.asarray(indices, np.int64),
                               labels=np.asarray(labels, np.int64), model=model, meta=meta)


def select_prototypes(name: str, task: Task, per_class: int | None = None, seed: int = 0,
                      pwnet: PWNetConfig | None = None, fill: str | None = None) -> Prototypes:
    """Run the prototype source ``name`` on ``task``, then the missing-class rule ``fill``.

    Parameters
    ----------
    name : str
        One of ``ppa``, ``heuristic``, ``kmeans``, ``learned``, ``random``.
    task : Task
        The run's dataset and its split.
    per_class : int, optional
        Prototypes per class (default: the run's K; ignored by ``ppa``, which takes what
        discovery found; the heuristic fill gives every filled class this many).
    seed : int
        Seed of the random, k-means and learned sources.
    pwnet : PWNetConfig, optional
        Training knobs (the learned source trains a PW-Net* with them).
    fill : str, optional
        Missing-class rule, ``none`` or ``heuristic`` (see the module docstring), the same for
        every source (default: the run's, ``task.fill_missing``).
    """
    from core.pwnet.sources import SOURCE_FUNCTIONS

    if name not in SOURCES:
        raise PPAError(f"unknown prototype source {name!r}; choose one of {', '.join(SOURCES)}")
    if per_class is None:
        per_class = task.prototypes_per_class
    if per_class < 1:
        raise PPAError(f"--prototypes-per-class must be at least 1, got {per_class}")
    fill = check_fill(fill) or task.fill_missing
    protos = SOURCE_FUNCTIONS[name](task, per_class=per_class, seed=seed, pwnet=pwnet or PWNetConfig())
    if len(protos.indices) == 0:
        raise PPAError(f"prototype source {name!r} found no prototypes in {task.ds.path}")
    return fill_missing(protos, task, fill, per_class)
