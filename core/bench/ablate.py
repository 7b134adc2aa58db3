"""``ppa ablate``: sweep one discovery hyper-parameter; PW-Net reward per value.

For every value and every training ``t`` of it, prototype discovery
(:class:`core.discovery.PPA`) runs on the training episodes of the run's one split
(:class:`core.rundir.RunDir`) with that value and discovery seed ``seed + t`` (every other
hyper-parameter at its default, K the run's, or ``--epochs``), then PW-Net ``t`` (seed
``seed + t``) is trained on those prototypes (after the same missing-class rule,
``--fill-missing``) and evaluated exactly as ``ppa evaluate --method ppa`` does
(``trainings`` x ``episodes``, mean ± SE over per-training means, seeds recorded; each
finished training is kept in ``<param>=<value>.parts/`` until its point is stored). So a
point's ± holds discovery's seed variance, and each point records the ``stability`` of its
prototypes across its seeds (:func:`core.bench.quality.stability` of the first prototype per
class: overlap and z-distance) and how many distinct prototype sets they were
(``distinct_sets``). ``--paper-grid`` sweeps the paper's values of the parameter
(:data:`PAPER_GRID`).

Points run in parallel processes (``--backend local``, one torch thread each) or as Ray tasks
(``--backend ray``, :mod:`core.bench.backend`). The driver writes every finished point to
``RUN/ablate/<param>/<param>=<value>.json`` (temp file, then rename) as soon as its result
arrives, and a rerun, on either backend, skips the points whose file exists with the same
settings, so an interrupted sweep resumes where it stopped and no point is stored twice. At the end ``RUN/ablate/<param>/results.csv`` and ``plot.png`` (reward vs value,
error bars = SE; the black box's reward as a line when ``RUN/eval/blackbox.json`` exists) are
written from all points.
"""

from __future__ import annotations

import dataclasses
import json
import os
import shutil
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from core.bench.backend import Resources, check_backend, check_gpus, make_backend
from core.bench.config import AblateConfig
from core.csvsafe import csv_text
from core.errors import PPAError
from core.io import atomic_write_json, atomic_write_text
from core.provenance import provenance
from core.pwnet.config import PWNetConfig
from core.pwnet.prototypes import Prototypes, fill_missing
from core.rundir import check_fill
from core.threads import current as threads_in_force
from core.threads import set_threads

NAMED = ("m", "gamma", "n_alpha", "n_beta", "T", "delta", "alpha", "eps", "prototypes_per_class")
NOT_SWEPT = ("seed", "device", "epochs")
# how a point's discoveries are seeded: training t discovers with seed cfg.seed + t (a point
# stored without this setting, one discovery for all trainings, is recomputed)
PROTOCOL = "per-training"

# The values of the paper's ablation figures (docs/paper: Section "Ablation Study", panels
# a-i, the same grid on BipedalWalker and Pong). The paper's prototype axis counts prototypes
# in all (1-40 on BipedalWalker, 1-20 on Pong); ours is per class, so its grid is 1-5 per class.
PAPER_GRID: dict[str, tuple[str, ...]] = {
    "m": ("2", "3", "4", "5", "6", "7", "8"),
    "gamma": ("0.3", "0.5", "0.9", "0.99", "0.999"),
    "n_beta": ("0.5", "1", "1.5", "2", "2.5", "3"),
    "n_alpha": ("1", "2", "3", "4", "5", "6"),
    "T": ("0.7", "0.75", "0.8", "0.85", "0.9", "0.95"),
    "delta": ("0.8", "1.2", "1.6", "2", "2.4", "2.8", "3.2"),
    "alpha": ("5", "10", "15", "20", "25", "30", "32"),
    "eps": ("0.001", "0.005", "0.05", "0.1", "0.2"),
    "prototypes_per_class": ("1", "2", "3", "4", "5"),
}


def sweep_values(cfg: AblateConfig) -> tuple[str, ...]:
    """The values to sweep: ``--values``, or the paper's grid of ``--param`` (``--paper-grid``)."""
    if cfg.paper_grid and cfg.values:
        raise PPAError("give --values or --paper-grid, not both")
    if cfg.paper_grid:
        if cfg.param not in PAPER_GRID:
            raise PPAError(f"--paper-grid: the paper sweeps {', '.join(PAPER_GRID)}, not {cfg.param!r}")
        return PAPER_GRID[cfg.param]
    return tuple(cfg.values)

# (the run's task, DiscoveryConfig) -> Prototypes as dataset rows of the task's training rows
DiscoverFn = Callable[[Any, Any], Prototypes]


def ppa_discover(task: Any, dcfg: Any) -> Prototypes:
    """The default discovery: :func:`core.pwnet.sources.ppa.discover` (PPA fitted on the
    split's training rows, grounded prototypes as dataset rows).

    A point whose configuration is the run's own discovery config (every parameter at the
    run's value: each sweep's default point, nine of the paper's grid) takes seed ``s`` from
    :func:`core.pwnet.sources.ppa.for_seed` instead: ``RUN/discovery`` for its seed and the
    cache ``ppa evaluate`` fills in ``RUN/discovery_seeds/`` for the others. Discovery is
    deterministic, so the prototypes are the same as a refit's; the nine default points then
    share five discoveries with each other and with the tables' PPA evaluation.
    """
    from core.pwnet.sources.ppa import discover, for_seed, is_run_config

    if is_run_config(task, dcfg):
        return for_seed(task, int(dcfg.seed))[0]
    return discover(task, dcfg)


def parse_values(param: str, values: tuple[str, ...] | list[str]) -> list[Any]:
    """Check ``param`` names a sweepable DiscoveryConfig field and parse ``values`` to its type."""
    from core.discovery import DiscoveryConfig

    default = DiscoveryConfig()
    names = [f.name for f in dataclasses.fields(DiscoveryConfig)
             if f.name not in NOT_SWEPT and isinstance(getattr(default, f.name), int | float)]
    if param not in names:
        raise PPAError(f"cannot ablate {param!r}: choose a discovery hyper-parameter among "
                       f"{', '.join(NAMED)} (or {', '.join(n for n in names if n not in NAMED)})")
    if not values:
        raise PPAError("--values needs at least one value (or --paper-grid)")
    kind = type(getattr(default, param))
    out: list[Any] = []
    for v in values:
        try:
            out.append(int(v) if kind is int else float(v))
        except ValueError:
            raise PPAError(f"--values: {v!r} is not a valid {kind.__name__} for {param}") from None
    if len(set(out)) != len(out):
        raise PPAError(f"--values has duplicates: {list(values)}")
    return out


def _discovery_config(cfg: AblateConfig, value: Any, device: str = "cpu",
                      prototypes_per_class: int = 1):
    """The point's DiscoveryConfig: the defaults with the run's K, ``param = value``."""
    from core.discovery import DiscoveryConfig
    from core.discovery.ppa import validate_config

    over: dict[str, Any] = {"prototypes_per_class": prototypes_per_class, cfg.param: value,
                            "seed": cfg.seed, "device": device}
    if cfg.epochs is not None:
        over["epochs"] = cfg.epochs
    dcfg = dataclasses.replace(DiscoveryConfig(), **over)
    try:
        validate_config(dcfg)
    except ValueError as e:
        raise PPAError(f"--values: {cfg.param}={value!r} is invalid ({e})") from e
    return dcfg


def point_path(cfg: AblateConfig, value: Any) -> Path:
    """Where the point of ``value`` is stored."""
    return Path(cfg.run) / "ablate" / cfg.param / f"{cfg.param}={value!r}.json"


def _settings(cfg: AblateConfig, value: Any) -> dict[str, Any]:
    return {"param": cfg.param, "value": value, "trainings": cfg.trainings, "episodes": cfg.episodes,
            "seed": cfg.seed, "episode_seed": cfg.episode_seed, "epochs": cfg.epochs,
            "pwnet_epochs": cfg.pwnet_epochs, "holdout": cfg.holdout,
            "parallel_episodes": cfg.parallel_episodes, "fill_missing": cfg.fill_missing,
            "discovery_seeds": PROTOCOL}


def _finished(cfg: AblateConfig, value: Any) -> dict[str, Any] | None:
    path = point_path(cfg, value)
    if cfg.overwrite or not path.exists():
        return None
    try:
        res = json.loads(path.read_text())
    except json.JSONDecodeError:
        return None
    return res if res.get("settings") == _settings(cfg, value) else None


def discovery_seed(cfg: AblateConfig, t: int) -> int:
    """The discovery seed of training ``t`` of a point: ``cfg.seed + t``, the PW-Net's seed too."""
    return cfg.seed + t


def distinct_sets(protos: list[Prototypes]) -> int:
    """How many distinct prototype sets (sorted ``(class, row)`` tuples) ``protos`` are."""
    return len({tuple(sorted(zip(p.labels.tolist(), p.indices.tolist(), strict=True)))
                for p in protos})


def point_stability(task: Any, protos: list[Prototypes]) -> dict[str, Any]:
    """Stability of a point's prototypes across its discovery seeds, and its distinct sets.

    :func:`core.bench.quality.stability` over every training's first-per-class prototype rows
    (as discovered, before the missing-class rule), in the dataset's latents.
    """
    from core.bench.quality import _first_of_class, stability

    sets = [_first_of_class(p) for p in protos]
    st = stability(sets, task.ds.latents)  # nan without a pair (one training): stored as null
    st = {k: None if isinstance(v, float) and np.isnan(v) else v for k, v in st.items()}
    return {**st, "seeds": len(protos), "distinct_sets": distinct_sets(protos)}


def parts_dir(cfg: AblateConfig, value: Any) -> Path:
    """Where the finished trainings of an unfinished point are kept."""
    path = point_path(cfg, value)
    return path.with_name(path.stem + ".parts")


def _part_settings(cfg: AblateConfig, value: Any, t: int, device: str) -> dict[str, Any]:
    """What must match for a stored training ``t`` of the point to be taken as finished (not
    ``--trainings``: training ``t``'s seeds do not depend on it)."""
    from core.bench.eval_parts import inputs_fingerprint

    out = {k: v for k, v in _settings(cfg, value).items() if k != "trainings"}
    return {**out, "training": t, "device": device, "policy": None if cfg.policy is None else
            str(cfg.policy), "inputs_sha256": inputs_fingerprint(Path(cfg.run), "ablate")}


def shared_part(cfg: AblateConfig, dcfg: Any, settings: dict[str, Any]) -> Path:
    """Where training ``settings["training"]`` of a point is kept for every sweep that reaches
    the same discovery config: ``RUN/ablate/shared/<sha256>/training=<t>.json``.

    Each sweep's default value is one setting (the grid's nine default points), so a training
    one sweep finished is taken by the others: the key is the point's discovery config (seed
    aside: training t always discovers with seed t) and its part settings without the swept
    parameter's name and value.
    """
    import hashlib

    key = {"discovery": {**dcfg.to_dict(), "seed": None, "device": None},
           **{k: v for k, v in settings.items() if k not in ("param", "value")}}
    sha = hashlib.sha256(json.dumps(key, sort_keys=True).encode()).hexdigest()
    return Path(cfg.run) / "ablate" / "shared" / sha / f"training={settings['training']}.json"


def compute_point(cfg: AblateConfig, value: Any, discover: DiscoverFn = ppa_discover,
                  device: str = "cpu") -> dict[str, Any]:
    """Per training ``t``: discover with ``param = value`` and seed ``cfg.seed + t``, then
    train (seed ``cfg.seed + t``) and evaluate a PW-Net on those prototypes; the point's record.

    Every training has its own discovery seed, so the point's ± holds discovery's variance
    (not one seed's draw) and its ``stability`` says how much the seeds agree. Each finished
    training is kept in :func:`parts_dir` (temp file, then rename; a rerun takes the ones
    stored under the same settings), so a point stopped mid-way resumes at its next training.
    The point itself is written by the driver only (:func:`ablate`), so a rerun of this
    function, as Ray does after a worker died, cannot store a point twice (it rewrites at most
    an equivalent part).
    """
    from core.bench.eval_parts import read_part
    from core.bench.evaluation import aggregate, evaluate_factory, pwnet_factory
    from core.pwnet.task import load_task_with_policy

    t0 = time.time()
    task, adapter = load_task_with_policy(cfg.run, cfg.holdout, cfg.policy,
                                          fill_missing=cfg.fill_missing)
    dcfg = _discovery_config(cfg, value, device, task.prototypes_per_class)
    pcfg = PWNetConfig(epochs=cfg.pwnet_epochs)

    def make(seed: int):
        t1 = time.time()
        # the one split: discovery sees the training episodes only
        protos = discover(task, dataclasses.replace(dcfg, seed=seed))
        # the rule every source gets, with the point's K
        filled = fill_missing(protos, task, task.fill_missing, dcfg.prototypes_per_class)
        t_disc = time.time() - t1
        policy, held, info = pwnet_factory(task, adapter, "ppa", config=pcfg,
                                           prototypes=filled)(seed)
        return policy, held, {**info, "discovery_seed": seed, "discovery_time_s": t_disc,
                              "discovered": {"indices": protos.indices.tolist(),
                                             "labels": protos.labels.tolist()}}

    parts = parts_dir(cfg, value)
    runs: list[dict[str, Any]] = []
    for t in range(cfg.trainings):
        settings = _part_settings(cfg, value, t, device)
        path = parts / f"training={t}.json"
        shared = shared_part(cfg, dcfg, settings)
        shared_settings = {k: v for k, v in settings.items() if k not in ("param", "value")}
        rec = read_part(path, settings)
        if rec is None:
            rec = read_part(shared, shared_settings)  # another sweep's point of this setting
            if rec is None:
                rec = evaluate_factory(task, adapter, make, t + 1, cfg.episodes, cfg.seed,
                                       cfg.episode_seed, False, parallel=cfg.parallel_episodes,
                                       only=[t])["trainings"][0]
                atomic_write_json(shared, {"settings": shared_settings, "record": rec})
            atomic_write_json(path, {"settings": settings, "record": rec})
        runs.append(rec)
    protos = [Prototypes(np.asarray(r["discovered"]["indices"], np.int64),
                         np.asarray(r["discovered"]["labels"], np.int64), "ppa") for r in runs]
    seeds = [discovery_seed(cfg, t) for t in range(cfg.trainings)]
    out = {"schema": "ppa-ablate-point", "env_id": task.ds.env_id, "settings": _settings(cfg, value),
           "discovery": {**dcfg.to_dict(), "seed": None}, "discovery_seeds": seeds,
           "discovery_time_s": float(sum(r["discovery_time_s"] for r in runs)),
           "stability": point_stability(task, protos),
           "wall_time_s": time.time() - t0, "threads": threads_in_force(),
           "provenance": provenance(), **aggregate(task, runs)}
    return out


def run_point(cfg: AblateConfig, value: Any, discover: DiscoverFn = ppa_discover) -> dict[str, Any]:
    """:func:`compute_point` here, on ``--threads``, then write the point's JSON."""
    set_threads(cfg.threads)
    out = compute_point(cfg, value, discover)
    atomic_write_json(point_path(cfg, value), out)
    shutil.rmtree(parts_dir(cfg, value), ignore_errors=True)
    return out


def _point_task(args: tuple[AblateConfig, Any, DiscoverFn, str]) -> dict[str, Any]:
    """One sweep point as a backend piece (module level: it is pickled to workers)."""
    cfg, value, discover, device = args
    return compute_point(cfg, value, discover, device)


def ablate(cfg: AblateConfig, discover: DiscoverFn = ppa_discover) -> dict[str, Any]:
    """Run (or resume) the sweep; returns ``{"points", "computed", "csv", "plot"}``.

    Points run on ``cfg.backend`` (:mod:`core.bench.backend`); local worker processes are
    spawned (not forked), so none inherits a parent's torch thread pool. Each result is
    stored here, in the driver, when it arrives; the record says which backend computed it.

    Parameters
    ----------
    cfg : AblateConfig
    discover : callable
        ``discover(task, DiscoveryConfig) -> Prototypes`` (dataset rows of the task's training
        rows); the default fits PPA (:func:`ppa_discover`). Must be a
        module-level function when ``workers > 1`` or on Ray (it is sent to worker processes).
    """
    from core.pwnet.task import load_run_policy, load_task

    cfg = dataclasses.replace(cfg, values=sweep_values(cfg), paper_grid=False)
    values = parse_values(cfg.param, cfg.values)
    check_fill(cfg.fill_missing)
    if cfg.trainings < 1 or cfg.episodes < 1:
        raise PPAError(f"--trainings and --episodes must be at least 1, got {cfg.trainings} and "
                       f"{cfg.episodes}")
    if cfg.parallel_episodes < 1:
        raise PPAError(f"--parallel-episodes must be at least 1, got {cfg.parallel_episodes}")
    set_threads(cfg.threads)  # refuses a bad --threads before any work
    check_backend(cfg.backend, cfg.address, cfg.max_retries)
    check_gpus(cfg.gpus_per_task)
    for v in values:
        _discovery_config(cfg, v)
    # refuse a run without a dataset, or a flag the run's settings disagree with, up front
    task = load_task(cfg.run, cfg.holdout, None, fill_missing=cfg.fill_missing)
    # the run's split and missing-class rule, for every point
    cfg = dataclasses.replace(cfg, holdout=task.holdout, fill_missing=task.fill_missing)
    load_run_policy(task.ds, cfg.policy)
    done = {v: r for v in values if (r := _finished(cfg, v)) is not None}
    todo = [v for v in values if v not in done]
    workers = cfg.workers or len(os.sched_getaffinity(0))
    workers = max(1, min(workers, len(todo)))
    errors: dict[Any, str] = {}
    if todo:
        _run_todo(cfg, todo, discover, workers, done, errors)
    points = [done[v] for v in values if v in done]
    if points:
        task.record("ppa ablate", fill=True)
    csv_path, png_path = write_outputs(cfg, points)
    if errors:
        msg = "; ".join(f"{cfg.param}={v!r}: {e}" for v, e in errors.items())
        raise PPAError(f"{len(errors)} of {len(values)} points failed ({msg}); the {len(points)} "
                       f"finished ones are saved, rerun the same command to resume")
    return {"points": points, "computed": todo, "csv": str(csv_path), "plot": str(png_path)}


def _run_todo(cfg: AblateConfig, todo: list[Any], discover: DiscoverFn, workers: int,
              done: dict[Any, dict[str, Any]], errors: dict[Any, str]) -> None:
    """Compute the ``todo`` points on the backend; store each, once, as it arrives."""
    from tqdm.auto import tqdm

    backend = make_backend(cfg.backend, cfg.address, workers, cfg.max_retries)
    try:
        gpus = cfg.gpus_per_task
        if gpus is None:
            gpus = 1.0 if cfg.backend == "ray" and backend.cluster_gpus() > 0 else 0.0
        resources = Resources(cpus=cfg.threads, gpus=float(gpus))
        device = "cuda" if resources.gpus > 0 else "cpu"
        desc = backend.describe(resources)
        bar = tqdm(total=len(todo), desc=f"ablate {cfg.param}", disable=not cfg.progress,
                   unit="point")
        jobs = [(cfg, v, discover, device) for v in todo]
        for out in backend.map_unordered(_point_task, jobs, resources):
            value = todo[out.index]
            if out.error is not None:
                errors[value] = out.error
            elif value not in done:  # exactly once: a result is stored the first time only
                record = {**out.value, "backend": desc}
                atomic_write_json(point_path(cfg, value), record)
                shutil.rmtree(parts_dir(cfg, value), ignore_errors=True)
                done[value] = record
            bar.update()
        bar.close()
    finally:
        backend.close()


def _nan(x: float | None) -> float:
    """``None`` (not defined, e.g. stability of one seed) as nan, which CSV readers parse."""
    return float("nan") if x is None else x


def write_outputs(cfg: AblateConfig, points: list[dict[str, Any]]) -> tuple[Path, Path]:
    """Write ``results.csv`` and ``plot.png`` for the finished points."""
    base = Path(cfg.run) / "ablate" / cfg.param
    rows: list[list[Any]] = [[cfg.param, "reward_mean", "reward_se", "fidelity_metric",
                              "fidelity_mean", "fidelity_se", "trainings", "episodes",
                              "discovery_time_s", "stability_overlap", "stability_z_distance",
                              "distinct_sets"]]
    for p in points:
        f = p["fidelity"]
        st = p["stability"]
        rows.append([str(x) for x in (
            p["settings"]["value"], p["reward"]["mean"], p["reward"]["se"], f["metric"], f["mean"],
            f["se"], p["settings"]["trainings"], p["settings"]["episodes"],
            round(p["discovery_time_s"], 3), _nan(st["overlap"]), _nan(st["z_distance"]),
            st["distinct_sets"])])
    csv_path = base / "results.csv"
    atomic_write_text(csv_path, csv_text(rows))
    png_path = base / "plot.png"
    _plot(cfg, points, png_path)
    return csv_path, png_path


def _plot(cfg: AblateConfig, points: list[dict[str, Any]], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(5, 3.5), dpi=120)
    if points:
        x = [p["settings"]["value"] for p in points]
        order = np.argsort(x)
        xs = np.asarray(x, np.float64)[order]
        ys = np.asarray([p["reward"]["mean"] for p in points])[order]
        es = np.asarray([p["reward"]["se"] for p in points])[order]
        ax.errorbar(xs, ys, yerr=es, marker="o", capsize=3, label="PW-Net (PPA prototypes)")
    bb = Path(cfg.run) / "eval" / "blackbox.json"
    if bb.exists():
        r = json.loads(bb.read_text())["reward"]
        ax.axhline(r["mean"], color="grey", ls="--", label=f"black box {r['mean']:.1f}")
    env = points[0]["env_id"] if points else ""
    ax.set_xlabel(cfg.param)
    ax.set_ylabel("reward (mean ± SE)")
    ax.set_title(f"{env}: ablation of {cfg.param}")
    if ax.get_legend_handles_labels()[0]:
        ax.legend(fontsize=8)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp.png")
    fig.savefig(tmp)
    plt.close(fig)
    os.replace(tmp, path)


def run_ablate(cfg: AblateConfig) -> str:
    """``ppa ablate``: run or resume the sweep; return a summary table to print."""
    res = ablate(cfg)
    lines = [f"ablation of {cfg.param} on {cfg.run} ({len(res['computed'])} computed, "
             f"{len(res['points']) - len(res['computed'])} resumed)"]
    for p in res["points"]:
        st = p["stability"]
        over = "n/a" if st["overlap"] is None else f"{st['overlap']:.2f}"
        lines.append(f"  {cfg.param}={p['settings']['value']!r:<10} reward {p['reward']['mean']:.2f} ± "
                     f"{p['reward']['se']:.2f}   overlap {over}, {st['distinct_sets']} distinct "
                     f"set(s) of {st['seeds']} seeds")
    lines.append(f"csv {res['csv']}   plot {res['plot']}")
    return "\n".join(lines)
