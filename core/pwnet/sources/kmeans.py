"""k-means prototypes (PW-Net's baseline, METHOD.md "Details that decide the numbers").

Discrete actions: one centre per action class, the class mean (with ``per_class = K``, the
K k-means centres of the class's latents), snapped to the nearest real latent of the
training set (any class), with the identity W' row of the centre's class.

Continuous actions: all training latents are clustered into ``P = n_classes * per_class``
centres, each snapped to its nearest real latent; the PW-Net then measures similarity in z
space directly (``projection="identity"``) and trains its output layer (``train_head``),
initialised at the canonical action of the snapped state's class.
"""

from __future__ import annotations

import numpy as np
from sklearn.cluster import KMeans

from core.data.classes import missing_classes
from core.pwnet.config import PWNetConfig
from core.pwnet.prototypes import Prototypes, class_rows, nearest
from core.pwnet.task import Task


def _snap(latents: np.ndarray, rows: np.ndarray, centres: np.ndarray) -> list[int]:
    return [int(rows[nearest(latents[rows], c, 1)[0]]) for c in centres]


def select(task: Task, per_class: int = 1, seed: int = 0,
           pwnet: PWNetConfig | None = None) -> Prototypes:
    """k-means prototypes of ``task``.

    Parameters
    ----------
    task : Task
    per_class : int
        Centres per class (discrete), or ``P / n_classes`` (continuous).
    seed : int
        k-means seed.
    pwnet :
        Unused.
    """
    ds = task.ds
    Z = ds.latents
    rows = task.train_rows
    present = class_rows(task)
    if task.kind == "discrete":
        idx: list[int] = []
        lab: list[int] = []
        for c, crow in present.items():
            if per_class == 1:
                centres = Z[crow].astype(np.float64).mean(0, keepdims=True)
            else:
                k = min(per_class, len(crow))
                centres = KMeans(k, n_init=10, random_state=seed).fit(Z[crow]).cluster_centers_
            snapped = _snap(Z, rows, centres)
            idx += snapped
            lab += [c] * len(snapped)
        return Prototypes(np.asarray(idx, np.int64), np.asarray(lab, np.int64), "kmeans",
                          meta={"seed": seed, "missing_classes": missing_classes(task.ds.labels[task.train_rows], task.n_classes, task.ds.class_names)})
    P = min(task.n_classes * per_class, len(rows))
    centres = KMeans(P, n_init=10, random_state=seed).fit(Z[rows]).cluster_centers_
    idx = _snap(Z, rows, centres)
    return Prototypes(np.asarray(idx, np.int64), ds.labels[idx].astype(np.int64), "kmeans",
                      projection="identity", train_head=True,
                      meta={"seed": seed, "n_centres": P,
                            "missing_classes": missing_classes(task.ds.labels[task.train_rows], task.n_classes, task.ds.class_names)})
