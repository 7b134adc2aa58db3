"""Control: random real states, ``per_class`` of each class, drawn with a seed."""

from __future__ import annotations

import numpy as np

from core.pwnet.config import PWNetConfig
from core.pwnet.prototypes import Prototypes, class_rows
from core.pwnet.task import Task


def select(task: Task, per_class: int = 1, seed: int = 0,
           pwnet: PWNetConfig | None = None) -> Prototypes:
    """Random training states of every class present (``numpy.random.default_rng(seed)``).

    Parameters
    ----------
    task : Task
    per_class : int
    seed : int
    pwnet :
        Unused.
    """
    rng = np.random.default_rng(seed)
    present = class_rows(task)
    idx: list[int] = []
    lab: list[int] = []
    for c, rows in present.items():
        pick = rng.choice(rows, size=min(per_class, len(rows)), replace=False)
        idx += [int(i) for i in pick]
        lab += [c] * len(pick)
    return Prototypes(np.asarray(idx, np.int64), np.asarray(lab, np.int64), "random",
                      meta={"seed": seed})
