"""Human-curated prototypes: the states a person picked as each class's prototype.

The paper compares PPA with PW-Net's hand-picked prototypes. A person curates a set (in the
viewer, or with :func:`save_curated` from Python) and it is stored as
``RUN/pwnet/human/prototypes.json``: the same prototype-set document as every source's
(:mod:`core.pwnet.prototype_set`), with a ``curation`` block saying who picked it and when.
``ppa pwnet RUN --prototypes human`` trains on it (the missing-class rule then fills the
classes the person left out, marked ``filled``) and rewrites the document with the curation
kept; ``ppa study build`` can show it as the human-curated comparison set.

Every pick is checked against the run: a row of its dataset, of the class it is given, in a
*training* episode of the run's split (held-out states are never prototypes), and at most K
(the run's ``prototypes_per_class``) per class.
"""

from __future__ import annotations

import json
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from core.data.classes import read_prototype_records
from core.errors import PPAError
from core.pwnet.config import PWNetConfig
from core.pwnet.prototypes import Prototypes
from core.pwnet.task import Task

FILE = Path("pwnet") / "human" / "prototypes.json"


def _check(task: Task, rows: Sequence[int], labels: Sequence[int], where: str) -> None:
    ds = task.ds
    train = set(int(r) for r in task.train_rows)
    counts: dict[int, int] = {}
    for i, c in zip(rows, labels, strict=True):
        i, c = int(i), int(c)
        if not 0 <= i < len(ds):
            raise PPAError(f"{where}: row {i} is outside the dataset {ds.path} ({len(ds)} rows)")
        if int(ds.labels[i]) != c:
            raise PPAError(f"{where}: row {i} is a {ds.class_names[int(ds.labels[i])]!r} state, "
                           f"not {ds.class_names[c] if 0 <= c < ds.n_classes else c!r}")
        if i not in train:
            raise PPAError(f"{where}: row {i} (episode {int(ds.episode[i])}) is a held-out state; "
                           f"prototypes are training states")
        counts[c] = counts.get(c, 0) + 1
    over = {ds.class_names[c]: n for c, n in counts.items() if n > task.prototypes_per_class}
    if over:
        raise PPAError(f"{where}: more prototypes than the run's K = {task.prototypes_per_class} "
                       f"for {over}")
    if len(set(int(r) for r in rows)) != len(rows):
        raise PPAError(f"{where}: a state is picked twice")


def save_curated(task: Task, rows: Sequence[int], curator: str, note: str = "") -> Path:
    """Store a person's picks (dataset rows; each one's class is its own) as the run's human set.

    Parameters
    ----------
    task : Task
        The run (its split and K) the picks were made in.
    rows : sequence of int
        Dataset rows picked as prototypes.
    curator : str
        Who picked them (recorded).
    note : str
        Anything worth keeping (recorded).

    Returns
    -------
    Path of ``RUN/pwnet/human/prototypes.json`` (written atomically).
    """
    from core.pwnet.prototype_set import prototype_set, write_prototype_set

    if not str(curator).strip():
        raise PPAError("a curated set needs the curator's name (who picked it is recorded)")
    rows = [int(r) for r in rows]
    labels = [int(task.ds.labels[r]) if 0 <= r < len(task.ds) else -1 for r in rows]
    _check(task, rows, labels, "curated set")
    if not rows:
        raise PPAError("a curated set needs at least one prototype")
    order = sorted(range(len(rows)), key=lambda j: (labels[j], j))
    curation = {"curator": str(curator), "created_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ",
                                                                       time.gmtime()),
                "note": str(note), "picked": len(rows)}
    protos = Prototypes(np.asarray([rows[j] for j in order], np.int64),
                        np.asarray([labels[j] for j in order], np.int64), "human",
                        meta={"curation": curation})
    doc = prototype_set(task, protos)
    doc["curation"] = curation
    path = task.run_dir / FILE
    write_prototype_set(path, doc)
    return path


def curation_of(path: Path) -> dict[str, Any] | None:
    """The ``curation`` block of a stored human set (``None`` when it has none)."""
    try:
        doc = json.loads(path.read_text())
    except (OSError, ValueError):
        return None
    if not isinstance(doc, dict):
        return None
    return doc.get("curation") or ((doc.get("source_config") or {}).get("meta") or {}).get(
        "curation")


def select(task: Task, per_class: int = 1, seed: int = 0,
           pwnet: PWNetConfig | None = None) -> Prototypes:
    """The run's human-curated prototypes (the picks; rows a missing-class rule filled in an
    earlier training are left to the rule again).

    Parameters
    ----------
    task : Task
    per_class, seed, pwnet :
        Unused: the person chose them (at most the run's K per class).
    """
    path = task.run_dir / FILE
    if not path.exists():
        raise PPAError(f"run {task.run_dir} has no human-curated set: {path} does not exist; pick "
                       f"prototypes in the viewer (Prototypes tab, Curate) or with "
                       f"core.pwnet.sources.human.save_curated, or choose another --prototypes")
    records, env_id = read_prototype_records(path)
    if env_id is not None and env_id != task.ds.env_id:
        raise PPAError(f"{path}: curated on {env_id}, but the run's dataset is {task.ds.env_id}")
    picks = [r for r in records if not r.get("filled") and int(r["index"]) >= 0]
    rows, labels = [int(r["index"]) for r in picks], [int(r["class"]) for r in picks]
    _check(task, rows, labels, str(path))
    if not rows:
        raise PPAError(f"{path} lists no curated prototype")
    return Prototypes(np.asarray(rows, np.int64), np.asarray(labels, np.int64), "human",
                      meta={"curation": curation_of(path) or {}})
