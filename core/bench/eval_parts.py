"""``ppa evaluate``'s trainings as backend pieces, each stored as it arrives (resumable).

Training ``t`` of a method (its PW-Net fit, or VIPER's, and its ``episodes`` seeded episodes)
is one piece of :mod:`core.bench.backend`: in this process with ``--backend local``, a Ray
task with ``--backend ray``. The driver writes each finished training to
``RUN/eval/<method>.parts/training=<t>.json`` (temp file, then rename) with the settings that
made it; a rerun, on either backend, takes the trainings stored under the same settings and
computes only the others, so an interrupted evaluation resumes and no training is stored
twice. Once ``RUN/eval/<method>.json`` is written the parts are removed: a finished
evaluation is rerun in full, as before.

A stored training is reused only when the evaluation settings that shape it (not
``--trainings``: training ``t``'s seeds do not depend on it) and the run's inputs
(the dataset manifest; for ``ppa`` the discovery's config and prototypes, by sha256; for
``ppa-stable`` also its vote design) are the same.
"""

from __future__ import annotations

import hashlib
import json
import shutil
from pathlib import Path
from typing import Any

from core.bench.backend import Resources, make_backend
from core.bench.config import EvaluateConfig
from core.errors import PPAError
from core.io import atomic_write_json

# settings of EvaluateConfig that shape a training's record
_SHAPING = ("method", "episodes", "seed", "episode_seed", "parallel_episodes",
            "prototypes_per_class", "fill_missing", "epochs", "holdout", "viper_depth",
            "viper_iterations", "policy", "discovery_seeds", "epsilon", "epsilon_seed")
_CACHE: dict[tuple, tuple[Any, Any, Any]] = {}  # one entry: (task, adapter, make) of a config


def parts_dir(run: Path, method: str) -> Path:
    """Where the finished trainings of an unfinished evaluation are kept."""
    return Path(run) / "eval" / f"{method}.parts"


def part_path(run: Path, method: str, t: int) -> Path:
    """Where training ``t`` is stored."""
    return parts_dir(run, method) / f"training={t}.json"


def inputs_fingerprint(run: Path, method: str) -> str:
    """sha256 of the files a training is made from (dataset manifest; discovery for ppa)."""
    h = hashlib.sha256()
    names = ["dataset/manifest.json"]
    if method in ("ppa", "ppa-stable"):
        names += ["discovery/config.json", "discovery/prototypes.json"]
    for name in names:
        p = Path(run) / name
        h.update(name.encode())
        h.update(p.read_bytes() if p.exists() else b"<absent>")
    if method == "ppa-stable":  # a training of another vote design is another training
        from core.pwnet.sources.ppa_stable import design

        h.update(f"design={design()}".encode())
    return h.hexdigest()


def part_settings(cfg: EvaluateConfig, t: int, fingerprint: str) -> dict[str, Any]:
    """What must match for a stored training ``t`` to be taken as finished."""
    out = {k: getattr(cfg, k) for k in _SHAPING}
    out["policy"] = None if cfg.policy is None else str(cfg.policy)
    return {**out, "training": t, "inputs_sha256": fingerprint}


def read_part(path: Path, settings: dict[str, Any]) -> dict[str, Any] | None:
    """The record of the part stored at ``path`` under ``settings`` (``None``: none, another
    setting's, or unreadable)."""
    if not path.exists():
        return None
    try:
        part = json.loads(path.read_text())
    except json.JSONDecodeError:
        return None
    return part.get("record") if part.get("settings") == settings else None


def _stored(cfg: EvaluateConfig, t: int, settings: dict[str, Any]) -> dict[str, Any] | None:
    return read_part(part_path(cfg.run, cfg.method, t), settings)


def _key(cfg: EvaluateConfig) -> tuple:
    return (str(cfg.run), cfg.holdout, str(cfg.policy), cfg.method, cfg.prototypes_per_class,
            cfg.epochs, cfg.fill_missing, cfg.viper_depth, cfg.viper_iterations,
            cfg.discovery_seeds)


def _factory(cfg: EvaluateConfig):
    """(task, adapter, make) of ``cfg``, loaded once per process (Ray reuses its workers)."""
    from core.bench.evaluation import method_factory
    from core.pwnet.task import load_task_with_policy

    key = _key(cfg)
    task, adapter, make = _CACHE.get(key, (None, None, None))
    if task is None:
        task, adapter = load_task_with_policy(Path(cfg.run), cfg.holdout, cfg.policy,
                                              cfg.prototypes_per_class,
                                              need_classes=cfg.method not in ("blackbox", "viper"),
                                              fill_missing=cfg.fill_missing)
    if make is None:
        make = method_factory(cfg, task, adapter)
    _CACHE.clear()
    _CACHE[key] = (task, adapter, make)
    return task, adapter, make


def training_task(args: tuple[EvaluateConfig, int, bool]) -> dict[str, Any]:
    """Training ``t`` and its episodes: one piece (module level: it is pickled to workers)."""
    from core.bench.evaluation import evaluate_factory

    cfg, t, progress = args
    task, adapter, make = _factory(cfg)
    res = evaluate_factory(task, adapter, make, cfg.trainings, cfg.episodes, cfg.seed,
                           cfg.episode_seed, progress, cfg.method, cfg.parallel_episodes,
                           only=[t], epsilon=cfg.epsilon, epsilon_seed=cfg.epsilon_seed)
    return res["trainings"][0]


def run_trainings(cfg: EvaluateConfig, task, adapter) -> tuple[list[dict[str, Any]], dict[str, Any]]:
    """Every training of ``cfg`` (stored ones reused, the others run on ``cfg.backend``).

    Returns the training records in order and the ``backend`` record of the result
    (its ``describe()`` plus ``resumed_trainings``, those taken from the store).
    """
    from tqdm.auto import tqdm

    fp = inputs_fingerprint(cfg.run, cfg.method)
    done: dict[int, dict[str, Any]] = {}
    for t in range(cfg.trainings):
        rec = _stored(cfg, t, part_settings(cfg, t, fp))
        if rec is not None:
            done[t] = rec
    resumed = sorted(done)
    todo = [t for t in range(cfg.trainings) if t not in done]
    resources = Resources(cpus=cfg.threads)
    backend = make_backend(cfg.backend, cfg.address, 1, cfg.max_retries)
    errors: dict[int, str] = {}
    try:
        desc = backend.describe(resources)
        _CACHE.clear()
        _CACHE[_key(cfg)] = (task, adapter, None)  # in-process pieces reuse the driver's load
        inner = cfg.progress and cfg.backend == "local"
        bar = tqdm(total=len(todo), desc=cfg.method, disable=not cfg.progress or inner,
                   unit="training")
        jobs = [(cfg, t, inner) for t in todo]
        for out in backend.map_unordered(training_task, jobs, resources):
            t = todo[out.index]
            if out.error is not None:
                errors[t] = out.error
            elif t not in done:  # exactly once: a training is stored the first time only
                atomic_write_json(part_path(cfg.run, cfg.method, t),
                                  {"settings": part_settings(cfg, t, fp), "record": out.value})
                done[t] = out.value
            bar.update()
        bar.close()
    finally:
        backend.close()
    if errors:
        msg = "; ".join(f"training {t}: {e}" for t, e in sorted(errors.items()))
        raise PPAError(f"{len(errors)} of {cfg.trainings} trainings failed ({msg}); the "
                       f"{len(done)} finished ones are saved in {parts_dir(cfg.run, cfg.method)}, "
                       "rerun the same command to resume")
    return [done[t] for t in range(cfg.trainings)], {**desc, "resumed_trainings": resumed}


def clear_parts(run: Path, method: str) -> None:
    """Remove the stored trainings once the evaluation's result is written."""
    shutil.rmtree(parts_dir(run, method), ignore_errors=True)
