"""The prototype-set artifact: the one record of which states a PW-Net compares against.

Every prototype source (``ppa``, ``heuristic``, ``kmeans``, ``learned``, ``random``) ends in
the same :class:`~core.pwnet.prototypes.Prototypes` after the missing-class rule, and this
module turns it into one JSON document, the same for every source:

``RUN/pwnet/<source>/prototypes.json``   written by ``ppa pwnet`` (and ``ppa explore``),
                                          read by the viewer (the set the PW-Net really uses,
                                          filled prototypes included);
``RUN/eval/<method>.json``               every training embeds its set as ``prototype_set``.

Document (``schema = "ppa-prototype-set"``, ``schema_version = 1``)::

    source          the source's name
    source_config   per_class, seed, fill_missing, projection, train_head (+ the source's meta)
    env_id
    dataset         {path, sha256 (core.data.dataset.dataset_sha256; null in memory), rows}
    split           {holdout, rule, train_rows, held_rows, held_episodes}
    classes         {names, filled, missing, unseen}   (names of classes)
    prototypes      [{class, class_name, index, episode, step, k, filled}, ...]
                    k: rank within its class; filled: given by the missing-class rule
    provenance      code commit, packages, machine, kernels and device, threads

:func:`read_prototype_rows` reads both this document and the older bare list of records
(``discovery/prototypes.json`` keeps that form: it is discovery's output, not a PW-Net's set).
"""

from __future__ import annotations

from functools import lru_cache
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from core.data.classes import PROTOTYPE_SET_SCHEMA, prototype_records, read_prototype_records
from core.data.dataset import HASHED, dataset_sha256
from core.io import atomic_write_json
from core.rundir import SPLIT_RULE

if TYPE_CHECKING:
    from core.pwnet.prototypes import Prototypes
    from core.pwnet.task import Task

SCHEMA = PROTOTYPE_SET_SCHEMA
SCHEMA_VERSION = 1


def rank_within_class(labels: np.ndarray) -> np.ndarray:
    """``k[p]``: how many earlier prototypes share prototype ``p``'s class (0 for the first)."""
    seen: dict[int, int] = {}
    k = np.empty(len(labels), np.int64)
    for p, c in enumerate(np.asarray(labels).tolist()):
        k[p] = seen.get(c, 0)
        seen[c] = k[p] + 1
    return k


def _sha_or_none(folder: Path) -> str | None:
    """:func:`dataset_sha256` of ``folder``, ``None`` for a dataset that lives in memory only.

    Hashed once per folder and file version (every training of an evaluation asks again).
    """
    try:
        stamp = tuple((folder / n).stat().st_mtime_ns for n in HASHED)
    except OSError:
        return None
    return _cached_sha(str(folder), stamp)


@lru_cache(maxsize=8)
def _cached_sha(folder: str, stamp: tuple[int, ...]) -> str | None:
    try:
        return dataset_sha256(folder)
    except OSError:
        return None


def dataset_record(task: Task) -> dict[str, Any]:
    """``{path, sha256, rows}`` of the task's dataset (sha256: :func:`dataset_sha256`, ``None``
    for a dataset in memory): what every result records to name the data it measured."""
    ds = task.ds
    return {"path": str(ds.path), "sha256": _sha_or_none(Path(ds.path)), "rows": len(ds)}


def split_record(task: Task) -> dict[str, Any]:
    """``{holdout, rule, train_rows, held_rows, held_episodes}`` of the task's split."""
    held_eps = (np.unique(task.ds.episode[task.held_rows]) if len(task.held_rows)
                else np.array([], int))
    return {"holdout": float(task.holdout), "rule": SPLIT_RULE,
            "train_rows": int(len(task.train_rows)), "held_rows": int(len(task.held_rows)),
            "held_episodes": [int(e) for e in held_eps]}


def prototype_set(task: Task, protos: Prototypes, per_class: int | None = None, seed: int = 0,
                  provenance: dict[str, Any] | None = None) -> dict[str, Any]:
    """The artifact of ``protos`` (a source's output after the missing-class rule) on ``task``.

    Parameters
    ----------
    task : Task
        The run's dataset and split the prototypes were chosen from.
    protos : Prototypes
        What :func:`~core.pwnet.prototypes.select_prototypes` returned.
    per_class, seed : int
        The source's settings (recorded in ``source_config``; ``per_class`` default: the
        run's K).
    provenance : dict, optional
        :func:`core.provenance.provenance` as resolved (computed here if not given).
    """
    from core.provenance import provenance as current_provenance

    ds = task.ds
    labels = np.asarray(protos.labels, np.int64)
    n_source = int(protos.meta.get("n_source_prototypes", len(labels)))
    records = prototype_records(ds, protos.indices, labels)
    for p, (rec, rank) in enumerate(zip(records, rank_within_class(labels), strict=True)):
        rec["k"] = int(rank)  # stored key "k": the prototype's rank within its class
        rec["filled"] = p >= n_source
    meta = {k: v for k, v in protos.meta.items()
            if k not in ("fill_missing", "filled_classes", "missing_classes", "unseen_classes")}
    return {
        "schema": SCHEMA, "schema_version": SCHEMA_VERSION, "source": protos.source,
        "source_config": {"per_class": int(task.prototypes_per_class if per_class is None
                                            else per_class), "seed": int(seed),
                          "fill_missing": protos.meta.get("fill_missing"),
                          "projection": protos.projection, "train_head": bool(protos.train_head),
                          "meta": meta},
        "env_id": ds.env_id,
        "dataset": dataset_record(task),
        "split": split_record(task),
        "classes": {"names": list(ds.class_names),
                    "filled": list(protos.meta.get("filled_classes", [])),
                    "missing": list(protos.meta.get("missing_classes", [])),
                    "unseen": list(protos.meta.get("unseen_classes", []))},
        "prototypes": records,
        "provenance": provenance if provenance is not None else current_provenance(),
    }


def write_prototype_set(path: str | Path, doc: dict[str, Any]) -> None:
    """Write the artifact atomically (temp file, then rename)."""
    atomic_write_json(path, doc)


def read_prototype_rows(path: str | Path) -> list[dict[str, Any]]:
    """The prototype records of ``path``: a prototype-set document or a bare list of records
    (:func:`core.data.classes.read_prototype_records`, the one parser of ``prototypes.json``).

    Raises
    ------
    PPAError
        The file is not JSON, or is neither form, or a record lacks ``index``/``class``.
    """
    return read_prototype_records(path)[0]
