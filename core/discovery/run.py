"""``ppa discover``: fit :class:`~core.discovery.ppa.PPA` on a run's dataset and save it.

Writes ``RUN/discovery/`` atomically (a temporary sibling, then a rename):

=================  ===========================================================================
config.json        hyper-parameters, sizes, prototypes (also readable by ``PPA.load``)
h_theta.pt         state_dict of h_theta
proxies.npz        theta_q, theta_m [C*K, 50] float32, proxy_labels [C*K] int64
prototypes.json    list of {class, class_name, k, index, episode, step} (index -1: no samples)
history.csv        epoch, loss_pa, loss_manifold, loss_total, seconds
patches.npz        anchor_idx, members (-1 padded), centers, bases, in embedding space
embedding.npy      unit embeddings of all states, float32 [n, 50]
=================  ===========================================================================
"""

from __future__ import annotations

import json
import time
import warnings
from pathlib import Path
from typing import Any

import numpy as np

from core.data.classes import prototype_records, read_prototype_records
from core.discovery.config import DiscoverConfig, DiscoveryConfig
from core.discovery.patches import save_patches
from core.discovery.ppa import PPA, validate_config
from core.errors import PPAError
from core.io import atomic_dir, atomic_write_json, read_json
from core.rundir import RunDir
from core.threads import current as threads_in_force
from core.threads import set_threads


def _load(run: Path) -> Any:
    from core.data.dataset import load_dataset, require_classes  # heavy: imported late

    if not run.is_dir():
        raise PPAError(f"run directory {run} does not exist")
    if not (run / "dataset").exists():
        raise PPAError(f"{run / 'dataset'} not found: collect a dataset first (ppa collect)")
    ds = load_dataset(run / "dataset")
    require_classes(ds, "discovery (prototypes that tell action classes apart)")
    return ds


def discover_run(cfg: DiscoverConfig) -> str:
    """Fit PPA on the training rows of ``cfg.run/dataset`` and write ``cfg.run/discovery``
    atomically; the run's split and K are recorded (:class:`core.rundir.RunDir`).

    Returns
    -------
    str: a printable summary (prototypes, losses, wall time).

    Raises
    ------
    PPAError
        Missing run or dataset, invalid hyper-parameters, a ``--holdout`` or
        ``--prototypes-per-class`` that disagrees with what the run recorded, or unusable data.
    """
    run = Path(cfg.run)
    rd = RunDir(run)
    settings = rd.resolve(cfg.holdout, cfg.prototypes_per_class)
    dcfg = cfg.discovery_config(settings.prototypes_per_class)
    try:
        validate_config(dcfg)
    except ValueError as exc:
        raise PPAError(f"invalid argument: {exc}") from exc
    if cfg.viewer_patches < 1:
        raise PPAError(f"viewer_patches must be >= 1, got {cfg.viewer_patches}")
    set_threads(cfg.threads)
    ds = _load(run)
    train, held = rd.split(ds, settings)
    t0 = time.perf_counter()
    ppa = PPA(dcfg)
    try:
        with warnings.catch_warnings():  # missing classes are reported in the summary
            warnings.filterwarnings("ignore", message="classes .* have no samples")
            ppa.fit(ds.latents, ds.labels, ds.n_classes, progress=cfg.progress, rows=train)
    except ValueError as exc:
        raise PPAError(f"dataset {run / 'dataset'}: {exc}") from exc
    wall = time.perf_counter() - t0
    records = prototype_records(ds, ppa.prototypes_, ppa.prototype_labels_,
                                per_class=ppa.config.prototypes_per_class)
    emb = ppa.transform(ds)
    patches = ppa.patch_summary(ds, n_anchors=cfg.viewer_patches, seed=dcfg.seed)
    with atomic_dir(run / "discovery") as tmp:
        ppa.write_files(tmp)
        conf = json.loads((tmp / "config.json").read_text())
        atomic_write_json(tmp / "config.json", {
            **conf, "threads": threads_in_force(), "wall_time_s": round(wall, 2),
            "holdout": settings.holdout, "split": {"train_rows": int(len(train)),
                                              "held_out_rows": int(len(held)),
                                              "held_out_episodes": int(len(np.unique(
                                                  ds.episode[held])))}})
        atomic_write_json(tmp / "prototypes.json", records)
        save_patches(tmp / "patches.npz", patches)
        np.save(tmp / "embedding.npy", emb.astype(np.float32))
    rd.record(settings, "ppa discover", np.unique(ds.episode[held]))
    missing = [ds.class_names[c] for c in ppa.missing_classes_]
    last = ppa.history_[-1]
    lines = [f"discovery  {run / 'discovery'}  ({len(emb)} states, {ppa.config.epochs} epochs, "
             f"{wall:.1f} s)",
             f"losses     pa {last['loss_pa']:.4f}  manifold {last['loss_manifold']:.4f}"]
    lines += _prototype_lines(records)
    if missing:
        lines.append(f"missing    classes with no samples, no prototype: {', '.join(missing)}")
    return "\n".join(lines)


def _prototype_lines(records: list[dict[str, Any]]) -> list[str]:
    lines = ["prototypes class            k   index  episode   step"]
    for r in records:
        if r["index"] < 0:
            lines.append(f"           {r['class_name']:<16} {r['k']:>2}  (no samples of this class)")
        else:
            lines.append(f"           {r['class_name']:<16} {r['k']:>2} {r['index']:>7} "
                         f"{r['episode']!s:>8} {r['step']!s:>6}")
    return lines


def read_discovery_config(run_dir: str | Path) -> DiscoveryConfig:
    """The hyper-parameters ``ppa discover`` recorded in ``RUN/discovery/config.json``
    (the paper's defaults for a run without discovery)."""
    path = Path(run_dir) / "discovery" / "config.json"
    if not path.exists():
        return DiscoveryConfig()
    doc = read_json(path, "discovery config")
    try:
        return DiscoveryConfig.from_dict(doc.get("config") or {})
    except (ValueError, AttributeError, TypeError) as e:
        raise PPAError(f"{path}: unreadable discovery config ({e})") from e


def describe_discovery(run_dir: str | Path) -> str:
    """The prototypes of ``run_dir/discovery`` (class, dataset index, episode, step), for ``ppa info``.

    Returns "discovery  not run" when there is none; raises PPAError on a corrupt one.
    """
    d = Path(run_dir) / "discovery"
    if not (d / "prototypes.json").exists():
        return "discovery  not run (ppa discover RUN)"
    records, _ = read_prototype_records(d / "prototypes.json")
    meta = read_json(d / "config.json", "discovery config")
    c = meta.get("config", {})
    if not isinstance(c, dict):
        raise PPAError(f"{d / 'config.json'}: its config is not a JSON object")
    head = (f"discovery  {d}  (epochs {c.get('epochs')}, m {c.get('m')}, T {c.get('T')}, "
            f"K {c.get('prototypes_per_class')}, seed {c.get('seed')})")
    return "\n".join([head, *_prototype_lines(records)])
