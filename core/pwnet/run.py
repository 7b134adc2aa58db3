"""``ppa pwnet``: train one PW-Net with one prototype source and save it to RUN/pwnet/SRC/."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np

from core.data.classes import prototype_records
from core.errors import PPAError
from core.provenance import provenance
from core.pwnet.config import SOURCES, PWNetConfig, PWNetRunConfig
from core.pwnet.model import PWNet
from core.pwnet.prototype_set import prototype_set, write_prototype_set
from core.pwnet.prototypes import Prototypes, select_prototypes
from core.pwnet.task import Task, load_task_with_policy
from core.rundir import check_fill
from core.threads import current as threads_in_force
from core.threads import set_threads


def train_pwnet(task: Task, source: str, per_class: int | None = None, seed: int = 0,
                config: PWNetConfig | None = None,
                fill: str | None = None) -> tuple[PWNet, Prototypes]:
    """Select prototypes with ``source`` and train a PW-Net on them (the PW-Net* comes trained).

    Parameters
    ----------
    task : Task
        Dataset, split and targets.
    source : str
        Prototype source (``ppa``, ``heuristic``, ``kmeans``, ``learned``, ``random``).
    per_class : int, optional
        Prototypes per class, for the sources that choose it (default: the run's K).
    seed : int
        Seed of the training (and of the seeded sources).
    config : PWNetConfig, optional
        Training knobs; the source may override ``projection`` and ``train_head``.
    fill : str, optional
        Missing-class rule (``none`` or ``heuristic``), the same for every source (default:
        the run's, ``task.fill_missing``).

    Returns
    -------
    (PWNet, Prototypes)
    """
    base = dataclasses.replace(config or PWNetConfig(), seed=seed)
    protos = select_prototypes(source, task, per_class, seed, base, fill)
    if protos.model is not None:
        return protos.model, protos
    return fit_on_prototypes(task, protos, seed, base), protos


def fit_on_prototypes(task: Task, protos: Prototypes, seed: int = 0,
                      config: PWNetConfig | None = None) -> PWNet:
    """Train a PW-Net on the training rows of ``task`` with the given prototypes.

    Parameters
    ----------
    task : Task
    protos : Prototypes
        Their ``projection`` and ``train_head`` override the config's.
    seed : int
    config : PWNetConfig, optional
    """
    cfg = dataclasses.replace(config or PWNetConfig(), seed=seed, projection=protos.projection,
                              train_head=protos.train_head)
    rows = task.train_rows
    return PWNet(cfg).fit(task.ds.latents[rows], task.targets(rows), task.ds.latents[protos.indices],
                          task.output_spec(protos.labels))


def fidelity(task: Task, actions: np.ndarray) -> float | None:
    """Agreement with the black box on the held-out rows, given a method's actions there.

    Discrete: the fraction of held-out states where the action equals the black box's;
    continuous: the mean squared error to the black box's env action. ``None`` without
    held-out rows.
    """
    rows = task.held_rows
    if len(rows) == 0:
        return None
    if task.kind == "discrete":
        want = task.targets(rows)
        return float(np.mean(np.asarray(actions).reshape(-1) == want))
    return float(np.mean((np.asarray(actions, np.float64) - task.ds.actions[rows]) ** 2))


def fidelity_name(kind: str) -> str:
    """``agreement`` (discrete) or ``mse`` (continuous)."""
    return "agreement" if kind == "discrete" else "mse"


def run_pwnet(cfg: PWNetRunConfig) -> str:
    """``ppa pwnet RUN --prototypes SRC``: train, measure fidelity, save RUN/pwnet/SRC/.

    Returns
    -------
    str
        A one-paragraph summary to print.
    """
    if cfg.prototypes not in SOURCES:
        raise PPAError(f"unknown prototype source {cfg.prototypes!r}; choose one of {', '.join(SOURCES)}")
    if cfg.epochs < 0:
        raise PPAError(f"--epochs must be >= 0, got {cfg.epochs}")
    check_fill(cfg.fill_missing)
    run = Path(cfg.run)
    set_threads(cfg.threads)
    task, adapter = load_task_with_policy(run, cfg.holdout, cfg.policy, cfg.prototypes_per_class,
                                          fill_missing=cfg.fill_missing)
    net, protos = train_pwnet(task, cfg.prototypes, None, cfg.seed,
                              PWNetConfig(epochs=cfg.epochs), task.fill_missing)
    fid = fidelity(task, net.predict(task.ds.latents[task.held_rows]))
    out = run / "pwnet" / cfg.prototypes
    records = prototype_records(task.ds, protos.indices, protos.labels)
    meta = {"env_id": task.ds.env_id, "source": cfg.prototypes, "seed": cfg.seed,
            "prototypes": records, "fidelity": {fidelity_name(task.kind): fid},
            "policy": str(adapter.source), "holdout": task.holdout,
            "prototypes_per_class": task.prototypes_per_class, "threads": threads_in_force(), "provenance": provenance(),
            **protos.to_dict()}
    net.save(out, meta)
    write_prototype_set(out / "prototypes.json",
                        prototype_set(task, protos, None, cfg.seed, meta["provenance"]))
    task.record("ppa pwnet", fill=True)
    fid_txt = "n/a" if fid is None else (f"{100 * fid:.1f} % action agreement" if task.kind == "discrete"
                                         else f"action MSE {fid:.4g}")
    loss = (f"final loss {net.loss_curve_[-1]:.4f}" if net.loss_curve_
            else "nothing to train (no trainable parameter)")
    filled = protos.meta.get("filled_classes") or []
    fill_txt = (f"; {len(filled)} classes filled with heuristic prototypes" if filled else "")
    return (f"PW-Net ({cfg.prototypes} prototypes, {len(protos.indices)} of them{fill_txt}) on "
            f"{task.ds.env_id}: trained in {net.fit_time_s_:.1f} s, {loss}; "
            f"held-out fidelity {fid_txt}; saved to {out}")
