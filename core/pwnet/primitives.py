"""PW-Net's fixed parts, in one place for the model, its sources and the viewer.

* similarity of a squared distance ``d``: ``sim = log((d + 1) / (d + 1e-5))``;
* the fixed output layer ``W'`` (one row per prototype): the one-hot row of the prototype's
  class for discrete actions, its class's canonical action for continuous ones;
* the action class of an output: its argmax (discrete) or the discretiser's class of it (box).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from core.data.discretize import Discretizer

if TYPE_CHECKING:  # no torch import here: the viewer reads W' and classes without it
    from torch import Tensor


def pwnet_similarity(d: Tensor) -> Tensor:
    """PW-Net's similarity ``log((d + 1) / (d + 1e-5))`` of squared distances ``d`` (any shape)."""
    return ((d + 1.0) / (d + 1e-5)).log()


def pwnet_similarity_np(d: np.ndarray) -> np.ndarray:
    """:func:`pwnet_similarity` on a numpy array (float64 in, float64 out)."""
    d = np.asarray(d, np.float64)
    return np.log((d + 1.0) / (d + 1e-5))


def fixed_weights(disc: Discretizer, n_classes: int, action_dim: int,
                  labels: np.ndarray) -> np.ndarray:
    """PW-Net's fixed ``W'`` for prototypes of classes ``labels``: float32 ``[P, O]``.

    Discrete actions: ``W'_j = onehot(labels[j])`` (``O = n_classes``); continuous actions:
    ``W'_j = canonical_action(labels[j])`` (``O = action_dim``).
    """
    labels = np.asarray(labels, np.int64)
    if disc.kind != "box":
        return np.eye(n_classes, dtype=np.float32)[np.clip(labels, 0, n_classes - 1)]
    rows = disc.canonical_actions(action_dim)  # [C, A]
    return rows[np.clip(labels, 0, len(rows) - 1)].astype(np.float32)


def output_class(disc: Discretizer, output: np.ndarray) -> int:
    """The action class of one PW-Net output ``[O]``: argmax, or the discretiser's class."""
    if disc.kind != "box":
        return int(np.argmax(output))
    return int(disc.labels(np.asarray(output, np.float32)[None])[0])
