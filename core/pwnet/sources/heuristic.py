"""PW-Net's heuristic prototypes (the paper's "PW-Net" row for envs without curated ones).

Continuous actions: each class's canonical action (one control at +1 or -1) is mapped to the
nearest training sample in action space. Discrete actions, where "nearest to the canonical
action" is ill-defined (every sample of a class takes exactly that action): the class mean
of z is mapped to the nearest training sample of that class. With ``per_class = K`` the K
nearest samples are taken.
"""

from __future__ import annotations

import numpy as np

from core.pwnet.config import PWNetConfig
from core.pwnet.prototypes import Prototypes, class_rows, nearest
from core.pwnet.task import Task


def select(task: Task, per_class: int = 1, seed: int = 0,
           pwnet: PWNetConfig | None = None) -> Prototypes:
    """Heuristic prototypes of ``task`` (deterministic: ``seed`` is unused).

    Parameters
    ----------
    task : Task
    per_class : int
        Samples per class.
    seed, pwnet :
        Unused (same signature as every source).
    """
    ds = task.ds
    present = class_rows(task)
    idx: list[int] = []
    lab: list[int] = []
    if task.kind == "box":
        canon = ds.discretizer.canonical_actions(ds.actions.shape[1])
        rows = task.train_rows
        for c in range(task.n_classes):
            for pos in nearest(ds.actions[rows], canon[c], per_class):
                idx.append(int(rows[pos]))
                lab.append(c)
    else:
        for c, rows in present.items():
            mean = ds.latents[rows].astype(np.float64).mean(0)
            for pos in nearest(ds.latents[rows], mean, per_class):
                idx.append(int(rows[pos]))
                lab.append(c)
    return Prototypes(np.asarray(idx, np.int64), np.asarray(lab, np.int64), "heuristic")
