"""Action-class bookkeeping shared by every stage: missing classes, per-prototype records.

Discovery, the PW-Net prototype sources, evaluation and the viewer all report which classes
have no sample and where each prototype sits in the dataset; they do it through these two
functions, so the files they write agree.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from pathlib import Path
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


#: ``schema`` of the prototype-set document (:mod:`core.pwnet.prototype_set`).
PROTOTYPE_SET_SCHEMA = "ppa-prototype-set"


def read_prototype_records(path: str | Path) -> tuple[list[dict[str, Any]], str | None]:
    """The records of a ``prototypes.json`` and the env id it names (``None``: none).

    The one reader of every ``prototypes.json`` the project writes or reads, in any of its
    forms: discovery's bare list of :func:`prototype_records`, a PW-Net's prototype-set
    document (``schema = "ppa-prototype-set"``, records under ``prototypes``), or an object
    holding ``prototypes`` and, optionally, ``env_id``. Each record has at least ``index``
    (the dataset row; -1: a class with no prototype) and ``class``.

    Raises
    ------
    PPAError
        The file is missing or not JSON, is none of these forms, or a record lacks
        ``index`` or ``class``.
    """
    from core.errors import PPAError

    path = Path(path)
    try:
        doc = json.loads(path.read_text())
    except FileNotFoundError as e:
        raise PPAError(f"{path} does not exist") from e
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as e:
        raise PPAError(f"{path}: cannot read a prototype set ({e})") from e
    env_id = None
    if isinstance(doc, dict):
        if doc.get("schema") not in (PROTOTYPE_SET_SCHEMA, None) or "prototypes" not in doc:
            raise PPAError(f"{path}: expected a {PROTOTYPE_SET_SCHEMA} document or a list of "
                           f"prototype records, found a JSON object with keys {sorted(doc)[:6]}")
        env_id = doc.get("env_id")
        doc = doc["prototypes"]
    if not isinstance(doc, list) or not all(isinstance(r, dict) and "index" in r and "class" in r
                                             for r in doc):
        raise PPAError(f"{path}: expected prototype records with 'index' and 'class', found "
                       f"{type(doc).__name__}")
    env_id = env_id or next((str(r["env_id"]) for r in doc if r.get("env_id")), None)
    return doc, env_id
