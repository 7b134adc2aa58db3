"""k-means prototypes: PW-Net's own k-means baseline (its ``Atari Pong/run_kmeans.py``).

PW-Net's k-means baseline has **no learned projection**: similarity is measured in the
black box's latent space itself, ``projection="identity"``::

    d_j = ||z - p_j||^2          sim_j = log((d_j + 1) / (d_j + 1e-5))          a' = W' sim

Prototypes (``p_j`` are real training latents, so every prototype has a state and a frame):

* discrete actions: ``per_class`` k-means centres of each class's training latents (for
  ``per_class = 1`` the class mean, which is what ``KMeans(n_clusters=1)`` returns), each
  snapped to the nearest training latent of *any* class, voting for the centre's class;
* continuous actions: ``P = n_classes * per_class`` centres over all training latents, each
  snapped to its nearest training latent, voting for the snapped state's class.

Output layer:

* discrete actions: the fixed one-hot ``W'`` (each prototype votes for its class), never
  trained: the PW-Net has no trainable parameter at all and is the nearest-centre rule
  ``argmax_c sum_{j: c_j = c} sim_j``. PW-Net's script does not train its linear layer
  here either ("no training here in discrete domains"), but leaves it at PyTorch's *random*
  initialisation, so its reported k-means reward measures a random read-out of the
  similarities; we do not copy that bug and use the one-hot rows every other source has, so
  the row differs from PW-Net's k-means only by that fix.
* continuous actions: ``W'`` is trained (``train_head``; Adam with the PW-Net's settings,
  MSE to the black box's action), as PW-Net's continuous scripts do ("train linear layer to
  help baseline"): centres over all latents are not tied to a class, so no fixed row is
  meaningful. PW-Net starts it at PyTorch's random initialisation; we start it at the
  canonical action of each snapped state's class (deterministic, and a sensible start).

Because the similarity is taken in raw z and not through learned ``h_j``, the k-means PW-Net
is a different measurement from the heuristic's even where their states coincide (discrete
actions, one prototype per class: the class mean's nearest sample).
"""

from __future__ import annotations

import numpy as np
from sklearn.cluster import KMeans

from core.pwnet.config import PWNetConfig
from core.pwnet.prototypes import Prototypes, class_rows, nearest
from core.pwnet.task import Task


def _snap(latents: np.ndarray, rows: np.ndarray, centres: np.ndarray) -> list[int]:
    """For each centre, the row in ``rows`` whose latent is nearest to it."""
    return [int(rows[nearest(latents[rows], c, 1)[0]]) for c in centres]


def select(task: Task, per_class: int = 1, seed: int = 0,
           pwnet: PWNetConfig | None = None) -> Prototypes:
    """k-means prototypes of ``task`` (similarity in raw z: ``projection="identity"``).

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
    if task.kind == "discrete":
        idx: list[int] = []
        lab: list[int] = []
        for c, crow in class_rows(task).items():
            if per_class == 1:  # KMeans(n_clusters=1)'s centre, exactly
                centres = Z[crow].astype(np.float64).mean(0, keepdims=True)
            else:
                k = min(per_class, len(crow))
                centres = KMeans(k, n_init=10, random_state=seed).fit(Z[crow]).cluster_centers_
            snapped = _snap(Z, rows, centres)
            idx += snapped
            lab += [c] * len(snapped)
        return Prototypes(np.asarray(idx, np.int64), np.asarray(lab, np.int64), "kmeans",
                          projection="identity", train_head=False,
                          meta={"seed": seed, "output_layer": "fixed one-hot W' (untrained)"})
    P = min(task.n_classes * per_class, len(rows))
    centres = KMeans(P, n_init=10, random_state=seed).fit(Z[rows]).cluster_centers_
    idx = _snap(Z, rows, centres)
    return Prototypes(np.asarray(idx, np.int64), ds.labels[idx].astype(np.int64), "kmeans",
                      projection="identity", train_head=True,
                      meta={"seed": seed, "n_centres": P,
                            "output_layer": "trained W' (initialised at canonical actions)"})
