"""Principal Prototype Analysis prototypes, as discovery wrote them to RUN/discovery/prototypes.json.

The file is a list of ``{class, class_name, k, index, episode, step}`` (or an object with
``prototypes`` holding that list and, optionally, ``env_id``); ``index`` is the dataset row.
Every entry is checked against the run's dataset (row in range, same episode, step, class
and class name, same env), so prototypes discovered on another dataset or env are refused
instead of silently pointing at unrelated states. Entries with ``index < 0`` (a class with no
sample) are skipped.

A class with no discovered prototype gets none here; the missing-class rule
(``--fill-missing``, :func:`core.pwnet.prototypes.fill_missing`) then treats it exactly as it
treats every other source's missing classes. The classes listed with ``index < 0`` are kept
in ``meta["ungrounded_classes"]``.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np

from core.data.classes import read_prototype_records
from core.errors import PPAError
from core.io import read_json
from core.pwnet.config import PWNetConfig
from core.pwnet.prototypes import Prototypes
from core.pwnet.task import Task

FILE = Path("discovery") / "prototypes.json"


def read_entries(run_dir: Path) -> tuple[list[dict[str, Any]], str | None]:
    """The entries of ``RUN/discovery/prototypes.json`` and the env id it records (if any)."""
    path = Path(run_dir) / FILE
    if not path.exists():
        raise PPAError(f"run {run_dir} has no discovery artifacts: {path} does not exist; run "
                       f"`ppa discover {run_dir}` first, or choose another --prototypes source")
    return read_prototype_records(path)


def discover(task: Task, config: Any = None) -> Prototypes:
    """Fit :class:`core.discovery.PPA` on the task's training rows: its grounded prototypes.

    The one "discover on the split's training rows, as dataset rows" used by ``ppa ablate``
    and ``ppa quality`` (``ppa discover`` fits the same way and writes the estimator).

    Parameters
    ----------
    task : Task
        The run's dataset and split: held-out episodes are never seen nor grounded to.
    config : DiscoveryConfig, optional
        Hyper-parameters (default: the paper's).

    Returns
    -------
    Prototypes
        Dataset rows, class-major, ungrounded classes (no training sample) left out and named
        in ``meta["ungrounded_classes"]`` (and ``missing_classes`` by index).
    """
    from core.discovery import PPA

    est = PPA(config).fit(task.ds.latents, task.ds.labels, task.n_classes, progress=False,
                          rows=task.train_rows)
    idx = np.asarray(est.prototypes_, np.int64)
    lab = np.asarray(est.prototype_labels_, np.int64)
    keep = idx >= 0
    return Prototypes(idx[keep], lab[keep], "ppa", meta={
        "missing_classes": [int(c) for c in est.missing_classes_],
        "ungrounded_classes": [str(task.ds.class_names[c]) for c in est.missing_classes_]})


def select(task: Task, per_class: int = 1, seed: int = 0,
           pwnet: PWNetConfig | None = None) -> Prototypes:
    """Read and check the discovered prototypes of ``task.run_dir``.

    Parameters
    ----------
    task : Task
    per_class, seed, pwnet :
        Unused: discovery decided how many prototypes each class has.
    """
    ds = task.ds
    path = task.run_dir / FILE
    entries, env_id = read_entries(task.run_dir)
    if env_id is not None and env_id != ds.env_id:
        raise PPAError(f"{path}: the prototypes were discovered on {env_id}, but the run's dataset "
                       f"{ds.path} is {ds.env_id}")
    cfg_path = task.run_dir / "discovery" / "config.json"
    if cfg_path.exists():
        meta = read_json(cfg_path, "discovery config")
        d_z, n_cls = meta.get("n_features_in"), meta.get("n_classes")
        if (d_z is not None and d_z != ds.latents.shape[1]) or (
                n_cls is not None and n_cls != ds.n_classes):
            raise PPAError(f"{cfg_path}: discovery ran on {d_z}-d latents with {n_cls} classes, but "
                           f"the dataset {ds.path} ({ds.env_id}) has {ds.latents.shape[1]}-d latents "
                           f"and {ds.n_classes} classes; the prototypes come from another env")
    idx: list[int] = []
    lab: list[int] = []
    missing: list[str] = []
    n = len(ds)
    for j, e in enumerate(entries):
        i = int(e["index"])
        c = int(e.get("class", -1))
        if i < 0:
            missing.append(str(e.get("class_name", c)))
            continue
        where = f"{path}: prototype {j} (dataset row {i})"
        if i >= n:
            raise PPAError(f"{where} is out of range: the dataset {ds.path} ({ds.env_id}) has {n} "
                           f"rows; were the prototypes discovered on another env or dataset?")
        for key, arr in (("episode", ds.episode), ("step", ds.step)):
            if key in e and int(e[key]) != int(arr[i]):
                raise PPAError(f"{where} is {key} {e[key]} in the file but {int(arr[i])} in the "
                               f"dataset {ds.path} ({ds.env_id}); the prototypes were discovered on "
                               f"another env or dataset")
        if not 0 <= c < ds.n_classes:
            raise PPAError(f"{where} has class {c}, but {ds.env_id} has classes 0..{ds.n_classes - 1}")
        name = e.get("class_name")
        if name is not None and name != ds.class_names[c]:
            raise PPAError(f"{where} is class {name!r}, but class {c} of {ds.env_id} is "
                           f"{ds.class_names[c]!r}; the prototypes come from another env")
        if int(ds.labels[i]) != c:
            raise PPAError(f"{where} is labelled class {c} in the file but {int(ds.labels[i])} in "
                           f"the dataset {ds.path}")
        idx.append(i)
        lab.append(c)
    if not idx:
        raise PPAError(f"{path} lists no prototype with a dataset row")
    return Prototypes(np.asarray(idx, np.int64), np.asarray(lab, np.int64), "ppa",
                      meta={"file": str(path), "ungrounded_classes": missing})


SEEDS_DIR = "discovery_seeds"


def _seed_key(task: Task, config: Any) -> dict[str, Any]:
    """What a cached seed's discovery must share with the run: config (but the seed), data, split."""
    import hashlib

    manifest = task.run_dir / "dataset" / "manifest.json"
    cfg = {k: v for k, v in config.to_dict().items() if k not in ("seed", "device")}
    return {"config": cfg, "holdout": float(task.holdout), "train_rows": int(len(task.train_rows)),
            "manifest_sha256": (hashlib.sha256(manifest.read_bytes()).hexdigest()
                                if manifest.exists() else None)}


def is_run_config(task: Task, config: Any) -> bool:
    """Whether discovery config ``config`` is the run's own (``RUN/discovery/config.json``,
    with the run's K) but for the seed and device: what :func:`for_seed` refits and caches."""
    import dataclasses

    from core.discovery.run import read_discovery_config

    if not (task.run_dir / "discovery" / "config.json").exists():
        return False
    base = dataclasses.replace(read_discovery_config(task.run_dir),
                               prototypes_per_class=task.prototypes_per_class)
    same = {"seed": 0, "device": "cpu"}
    return dataclasses.replace(config, **same) == dataclasses.replace(base, **same)


def for_seed(task: Task, seed: int) -> tuple[Prototypes, dict[str, Any]]:
    """The run's discovery with discovery seed ``seed``: its prototypes and where they came from.

    Discovery is a random stage (initialisation, batches, anchors), so every PPA training of
    ``ppa evaluate`` draws its own (training t: seed t), as the random and PW-Net* sources
    redraw theirs, and its ± includes the variance of discovery. Seed ``s`` is
    ``RUN/discovery`` itself when that was fitted with ``s``; otherwise PPA is refitted with
    the run's discovery config but ``seed = s`` on the same training rows
    (:func:`discover`) and kept in ``RUN/discovery_seeds/seed=<s>.json`` for the next reader
    (reused only while config, dataset and split are the same).

    Returns
    -------
    (Prototypes, dict)
        The grounded prototypes (dataset rows) and ``{"discovery_seed", "discovery_from"}``
        (``discovery_from``:
        ``"RUN/discovery"``, ``"cache"`` or ``"fitted"``).
    """
    import dataclasses

    from core.data.classes import prototype_records
    from core.discovery.run import read_discovery_config
    from core.io import atomic_write_json

    base = read_discovery_config(task.run_dir)
    if int(base.seed) == int(seed) and (task.run_dir / FILE).exists():
        return select(task), {"discovery_seed": int(seed), "discovery_from": "RUN/discovery"}
    dcfg = dataclasses.replace(base, seed=int(seed), prototypes_per_class=task.prototypes_per_class)
    key = _seed_key(task, dcfg)
    path = task.run_dir / SEEDS_DIR / f"seed={int(seed)}.json"
    if path.exists():
        try:
            doc = json.loads(path.read_text())
        except (OSError, UnicodeDecodeError, json.JSONDecodeError):
            doc = {}
        if isinstance(doc, dict) and doc.get("key") == key:
            recs = [r for r in doc.get("prototypes", []) if int(r["index"]) >= 0]
            protos = Prototypes(np.asarray([r["index"] for r in recs], np.int64),
                                np.asarray([r["class"] for r in recs], np.int64), "ppa",
                                meta={"ungrounded_classes": list(doc.get("ungrounded", []))})
            return protos, {"discovery_seed": int(seed), "discovery_from": "cache"}
    protos = discover(task, dcfg)
    atomic_write_json(path, {"schema": "ppa-seed-discovery", "schema_version": 1,
                             "seed": int(seed), "key": key,
                             "prototypes": prototype_records(task.ds, protos.indices,
                                                             protos.labels),
                             "ungrounded": protos.meta.get("ungrounded_classes", [])})
    return protos, {"discovery_seed": int(seed), "discovery_from": "fitted"}
