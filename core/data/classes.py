"""Action-class bookkeeping shared by every stage: missing classes, per-prototype records.

Discovery, the PW-Net prototype sources, evaluation and the viewer all report which classes
have no sample and where each prototype sits in the dataset; they do it through these two
functions, so the files they write agree.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np


def missing_classes(labels: np.ndarray, n_classes: int,
                    names: Sequence[str] | None = None) -> list[Any]:
    """Classes in ``range(n_classes)`` with no sample in ``labels``.

    Parameters
    ----------
    labels : ndarray of int, shape [N]
        Action class of every sample.
    n_classes : int
        Number of classes.
    names : sequence of str, optional
        Class names; when given, names are returned instead of class indices.

    Returns
    -------
    list of int (or of str with ``names``), in class order.
    """
    counts = np.bincount(np.asarray(labels, dtype=np.int64).ravel(), minlength=n_classes)
    missing = [int(c) for c in np.flatnonzero(counts[:n_classes] == 0)]
    return [str(names[c]) for c in missing] if names is not None else missing


def _class_name(ds: Any, c: int) -> str:
    names = getattr(ds, "class_names", None)
    return str(names[c]) if names is not None and 0 <= c < len(names) else str(c)


def prototype_records(ds: Any, indices: Sequence[int] | np.ndarray, labels: Sequence[int] | np.ndarray,
                      per_class: int | None = None) -> list[dict[str, Any]]:
    """One record per prototype: ``{class, class_name, [k,] index, episode, step}``.

    Parameters
    ----------
    ds : Dataset-like
        Anything with ``class_names`` and, optionally, ``episode`` and ``step`` arrays.
    indices : int array, shape [P]
        Dataset row of each prototype; a negative row (no prototype) gives ``None`` fields.
    labels : int array, shape [P]
        Class of each prototype.
    per_class : int, optional
        Prototypes per class (K); when given, each record gets ``k = p % per_class``: the
        prototype's rank within its class (0 .. K-1), for sets laid out class-major as discovery
        writes them. The stored key stays ``k`` (a file format); it is unrelated to
        ``DiscoveryConfig.k`` (patch candidates).
    """
    episode = getattr(ds, "episode", None)
    step = getattr(ds, "step", None)
    out = []
    for p, (idx, c) in enumerate(zip(indices, labels, strict=True)):
        idx, c = int(idx), int(c)
        rec: dict[str, Any] = {"class": c, "class_name": _class_name(ds, c)}
        if per_class is not None:
            rec["k"] = p % per_class
        rec.update({"index": idx,
                    "episode": int(episode[idx]) if idx >= 0 and episode is not None else None,
                    "step": int(step[idx]) if idx >= 0 and step is not None else None})
        out.append(rec)
    return out
