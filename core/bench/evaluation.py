"""``ppa evaluate``: reward and fidelity of a method, over independent trainings
(docs/method.md, "One protocol").

A method is trained ``trainings`` times (training ``t`` with seed ``seed + t``) and every
trained policy plays ``episodes`` seeded episodes (training ``t``'s episode ``i`` is reset
with seed ``episode_seed + t * episodes + i``; the black box has nothing to train and plays
the same episodes). The reported reward is the mean and standard error over the
per-training means: ``SE = std(means, ddof=1) / sqrt(trainings)`` (0 for one training).
Fidelity to the black box is measured on held-out states (whole episodes of the dataset kept
out of training): action agreement for discrete actions, MSE of the env action for continuous
ones. Rewards are the standard env return. Results go to ``RUN/eval/<method>.json`` with all
seeds recorded; nothing is re-run by ``ppa table``.

Methods: ``ppa``, ``heuristic``, ``kmeans``, ``learned`` (PW-Net*), ``random`` (all PW-Nets on
the black box's encoder, differing only in their prototypes), ``viper`` and ``blackbox``.
One missing-class rule (``--fill-missing``, :mod:`core.pwnet.prototypes`) is applied to every
prototype source alike; the config records it and every training records the classes it
filled (``filled_classes``) or left without a prototype (``missing_classes``), and embeds
its whole prototype-set artifact (``prototype_set``, :mod:`core.pwnet.prototype_set`: rows,
classes, filled/missing, source config, split, dataset sha256, provenance). The rule
changes nothing for ``viper`` and ``blackbox``, which have no prototypes.
"""

from __future__ import annotations

import dataclasses
import json
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict
from pathlib import Path
from typing import Any

import numpy as np
from tqdm.auto import tqdm

from core.bench.backend import check_backend
from core.bench.config import EvaluateConfig
from core.bench.eval_parts import clear_parts, run_trainings
from core.data.classes import prototype_records
from core.data.rollout import evaluate_episodes
from core.data.split import duplicated_held_out
from core.errors import PPAError
from core.io import atomic_write_json
from core.provenance import provenance
from core.pwnet.config import SOURCES, PWNetConfig
from core.pwnet.policy import PWNetPolicy
from core.pwnet.prototype_set import prototype_set
from core.pwnet.run import (
    fidelity,
    fidelity_name,
    fit_on_prototypes,
    train_pwnet,
)
from core.pwnet.task import Task, load_task_with_policy
from core.rundir import check_fill
from core.threads import current as threads_in_force
from core.threads import set_threads

METHODS = (*SOURCES, "viper", "blackbox")
SCHEMA = "ppa-eval"
SCHEMA_VERSION = 1

# make(seed) -> (policy_fn over env observations, actions on the held-out rows, info)
PolicyFactory = Callable[[int], tuple[Callable[[np.ndarray], np.ndarray], np.ndarray, dict[str, Any]]]


def se_of_means(means: list[float]) -> float:
    """Standard error over per-training means: ``std(ddof=1) / sqrt(n)``, 0 for ``n < 2``."""
    arr = np.asarray(means, np.float64)
    return float(arr.std(ddof=1) / np.sqrt(len(arr))) if len(arr) > 1 else 0.0


def epsilon_greedy(policy_fn: Callable[[np.ndarray], np.ndarray], space: Any, epsilon: float,
                   rng: np.random.Generator) -> Callable[[np.ndarray], np.ndarray]:
    """``policy_fn`` that plays, with probability ``epsilon`` per state, a uniformly random
    action of ``space`` instead (the way some authors evaluate their agents)."""
    import gymnasium as gym

    def act(obs: np.ndarray) -> np.ndarray:
        a = np.array(policy_fn(obs), copy=True)  # [B] (discrete) or [B, A] (box)
        flip = rng.random(len(a)) < epsilon  # [B]
        if flip.any():
            if isinstance(space, gym.spaces.Discrete):
                a[flip] = rng.integers(space.n, size=int(flip.sum())) + int(space.start)
            else:
                low, high = np.asarray(space.low, np.float64), np.asarray(space.high, np.float64)
                a[flip] = rng.uniform(low, high, size=(int(flip.sum()), *low.shape))
        return a

    return act


def evaluate_factory(task: Task, adapter, make: PolicyFactory, trainings: int, episodes: int,
                     seed: int = 0, episode_seed: int = 100_000, progress: bool = False,
                     desc: str = "evaluate", parallel: int = 1,
                     only: Sequence[int] | None = None, epsilon: float = 0.0,
                     epsilon_seed: int = 0) -> dict[str, Any]:
    """Train ``trainings`` policies with ``make(seed + t)`` and play their seeded episodes.

    Parameters
    ----------
    task : Task
        The dataset and its held-out rows (for fidelity).
    adapter : PolicyAdapter
        The black box (its env is played).
    make : callable
        ``make(seed) -> (policy_fn, held_out_actions, info)``.
    trainings, episodes : int
    seed, episode_seed : int
        See :class:`EvaluateConfig`.
    parallel : int
        Episodes played side by side (``EvaluateConfig.parallel_episodes``).
    progress : bool
    desc : str
        Progress bar label.
    only : sequence of int, optional
        Run only these trainings (indices below ``trainings``); one backend piece each
        (:mod:`core.bench.eval_parts`).
    epsilon, epsilon_seed :
        Play a uniformly random action with probability ``epsilon`` per step
        (:func:`epsilon_greedy`, training t drawing from ``default_rng([epsilon_seed, t])``);
        0 plays the method's own action. Fidelity is always the greedy one.

    Returns
    -------
    dict
        ``reward`` (mean, se, per_training), ``fidelity`` (metric, mean, se, per_training) and
        ``trainings`` (per training: seed, episode seeds, returns, lengths, mean, fidelity, info).
    """
    if trainings < 1 or episodes < 1:
        raise PPAError(f"--trainings and --episodes must be at least 1, got {trainings} and {episodes}")
    runs: list[dict[str, Any]] = []
    for t in tqdm(range(trainings) if only is None else only, desc=desc, disable=not progress,
                  unit="training"):
        s = seed + t
        t0 = time.time()
        policy_fn, held_actions, info = make(s)
        fit_s = time.time() - t0
        ep0 = episode_seed + t * episodes
        play = (policy_fn if epsilon == 0 else epsilon_greedy(
            policy_fn, adapter.action_space, epsilon, np.random.default_rng([epsilon_seed, t])))
        stats = evaluate_episodes(play, lambda: adapter.make_vec_env(1), episodes, ep0,
                                  progress, f"{desc} #{t}", parallel=parallel)
        runs.append({"training": t, "seed": s, "episode_seeds": [ep0 + i for i in range(episodes)],
                     "returns": [float(r) for r in stats.returns], "lengths": [int(n) for n in stats.lengths],
                     "mean": float(stats.mean), "std": float(stats.std),
                     "fidelity": fidelity(task, held_actions), "fit_time_s": fit_s,
                     **({"epsilon": epsilon, "epsilon_seed": epsilon_seed} if epsilon else {}),
                     **info})
    return aggregate(task, runs)


def aggregate(task: Task, runs: list[dict[str, Any]]) -> dict[str, Any]:
    """``reward`` and ``fidelity`` (mean, SE over trainings) of training records, and ``trainings``."""
    means = [r["mean"] for r in runs]
    fids = [r["fidelity"] for r in runs if r["fidelity"] is not None]
    return {
        "reward": {"mean": float(np.mean(means)), "se": se_of_means(means), "per_training": means,
                   "se_definition": "std of the per-training means (ddof=1) / sqrt(trainings)"},
        "fidelity": {"metric": fidelity_name(task.kind), "held_out_states": int(len(task.held_rows)),
                     "mean": float(np.mean(fids)) if fids else None,
                     "se": se_of_means(fids) if fids else None, "per_training": fids},
        "trainings": runs,
    }


DISCOVERY_SEEDS = ("per-training", "fixed")


def check_discovery_seeds(value: str) -> str:
    """``value`` if it is a known ``--discovery-seeds`` rule, else a one-line :class:`PPAError`."""
    if value not in DISCOVERY_SEEDS:
        raise PPAError(f"unknown --discovery-seeds {value!r}; choose per-training (training t uses "
                       f"discovery seed t) or fixed (every training uses RUN/discovery)")
    return value


def pwnet_factory(task: Task, adapter, source: str, per_class: int | None = None,
                  config: PWNetConfig | None = None, prototypes=None,
                  fill: str | None = None, discovery_seeds: str = "fixed") -> PolicyFactory:
    """A factory of PW-Net policies for one prototype source (or fixed ``prototypes``).

    ``fill`` is the missing-class rule applied after the source (``none`` or ``heuristic``;
    default: the run's, ``task.fill_missing``); fixed ``prototypes`` are taken as given (the caller has applied the rule). Every
    training records the rule and the classes it filled or left without a prototype.
    ``discovery_seeds`` (source ``ppa``): ``per-training`` gives the training of seed ``s``
    the prototypes of discovery seed ``s`` (:func:`core.pwnet.sources.ppa.for_seed`), so
    discovery's variance is in the ±; ``fixed`` uses ``RUN/discovery`` for every training.
    """
    held = task.held_rows
    fill = check_fill(fill) or task.fill_missing
    check_discovery_seeds(discovery_seeds)
    prov = provenance()

    def make(seed: int):
        seeded: dict[str, Any] = {}
        if prototypes is None and source == "ppa" and discovery_seeds == "per-training":
            from core.pwnet.prototypes import fill_missing
            from core.pwnet.sources.ppa import for_seed

            found, seeded = for_seed(task, seed)
            protos = fill_missing(found, task, fill)
            net = fit_on_prototypes(task, protos, seed, config)
        elif prototypes is None:
            net, protos = train_pwnet(task, source, per_class, seed, config, fill)
        else:
            protos = prototypes
            net = fit_on_prototypes(task, protos, seed, config)
        info = {"prototypes": prototype_records(task.ds, protos.indices, protos.labels), "source": protos.source,
                "projection": protos.projection, "train_head": protos.train_head,
                "fill_missing": protos.meta.get("fill_missing"),
                "filled_classes": list(protos.meta.get("filled_classes", [])),
                "missing_classes": list(protos.meta.get("missing_classes", [])),
                "final_loss": net.loss_curve_[-1] if net.loss_curve_ else None,
                "prototype_set": prototype_set(task, protos, per_class, seed, prov), **seeded}
        return PWNetPolicy(adapter, net), net.predict(task.ds.latents[held]), info

    return make


def viper_factory(task: Task, adapter, depth: int = 12, iterations: int = 8,
                  progress: bool = False) -> PolicyFactory:
    """A factory of VIPER trees distilled from ``adapter`` (training rows' observations only)."""
    from core.bench.viper import VIPER, VIPERConfig

    obs = task.ds.obs
    if obs is None:
        raise PPAError(f"VIPER is N/A on {task.ds.env_id}: it needs symbolic observations, and the "
                       f"dataset {task.ds.path} stores none (pixel observations are not kept)")

    def make(seed: int):
        v = VIPER(VIPERConfig(max_depth=depth, iterations=iterations, seed=seed))
        v.fit(adapter, obs[task.train_rows], progress=False)
        info = {"viper": {"max_depth": depth, "depth": int(v.tree_.get_depth()),
                          "leaves": int(v.tree_.get_n_leaves()), "best_iteration": v.best_iteration_,
                          "history": v.history_}}
        return v.predict, v.predict(obs[task.held_rows]), info

    return make


def blackbox_factory(task: Task, adapter) -> PolicyFactory:
    """The black box itself (its held-out actions are the dataset's, so fidelity is perfect)."""
    rows = task.held_rows

    def make(seed: int):
        held = task.targets(rows)
        return adapter.act, held, {}

    return make


def method_factory(cfg: EvaluateConfig, task: Task, adapter) -> PolicyFactory:
    """The :data:`PolicyFactory` of ``cfg.method`` on a loaded run."""
    if cfg.method in SOURCES:
        return pwnet_factory(task, adapter, cfg.method, task.prototypes_per_class,
                             PWNetConfig(epochs=cfg.epochs), fill=task.fill_missing,
                             discovery_seeds=cfg.discovery_seeds)
    if cfg.method == "viper":
        return viper_factory(task, adapter, cfg.viper_depth, cfg.viper_iterations)
    return blackbox_factory(task, adapter)


def evaluate(cfg: EvaluateConfig) -> dict[str, Any]:
    """Run the evaluation of ``cfg.method``, write ``RUN/eval/<method>.json`` and return it."""
    if cfg.method not in METHODS:
        raise PPAError(f"unknown method {cfg.method!r}; choose one of {', '.join(METHODS)}")
    if cfg.trainings < 1 or cfg.episodes < 1:
        raise PPAError(f"--trainings and --episodes must be at least 1, got {cfg.trainings} and "
                       f"{cfg.episodes}")
    if cfg.parallel_episodes < 1:
        raise PPAError(f"--parallel-episodes must be at least 1, got {cfg.parallel_episodes}")
    if cfg.epochs < 0:
        raise PPAError(f"--epochs must be >= 0, got {cfg.epochs}")
    if not 0 <= cfg.epsilon <= 1:
        raise PPAError(f"--epsilon must lie in [0, 1] (the chance of a random action per step), "
                       f"got {cfg.epsilon}")
    check_fill(cfg.fill_missing)
    check_discovery_seeds(cfg.discovery_seeds)
    check_backend(cfg.backend, cfg.address, cfg.max_retries)
    run = Path(cfg.run)
    set_threads(cfg.threads)
    task, adapter = load_task_with_policy(run, cfg.holdout, cfg.policy, cfg.prototypes_per_class,
                                          need_classes=cfg.method in SOURCES,
                                          fill_missing=cfg.fill_missing)
    # the run's settings, resolved once here: every training (on any backend) reads these
    cfg = dataclasses.replace(cfg, holdout=task.holdout,
                              prototypes_per_class=task.prototypes_per_class,
                              fill_missing=task.fill_missing)
    if cfg.method in ("ppa", "ppa-stable"):
        from core.pwnet.sources.ppa import read_entries

        read_entries(run)  # refuse a run without discovery before any work
    t0 = time.time()
    runs, backend = run_trainings(cfg, task, adapter)  # one backend piece per training, stored
    res = aggregate(task, runs)
    res["fidelity"]["held_out_duplicates"] = duplicated_held_out(task.ds.latents, task.train_rows,
                                                                 task.held_rows)
    config = {k: (str(v) if isinstance(v, Path) else v) for k, v in asdict(cfg).items()}
    result = {"schema": SCHEMA, "schema_version": SCHEMA_VERSION, "method": cfg.method,
              "env_id": task.ds.env_id, "run": str(run), "policy": str(adapter.source),
              "algo": adapter.algo, "reward_units": "standard env return", "config": config,
              "backend": backend,
              "wall_time_s": time.time() - t0, "threads": threads_in_force(), "provenance": provenance(), "created_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ",
                                                                            time.gmtime()), **res}
    if cfg.method in ("ppa", "ppa-stable") and (run / "discovery" / "config.json").exists():
        try:  # which discovery produced the prototypes
            result["discovery"] = json.loads((run / "discovery" / "config.json").read_text()).get("config")
        except json.JSONDecodeError:
            result["discovery"] = None
    task.record("ppa evaluate", fill=cfg.method in SOURCES)  # blackbox and viper fill nothing
    atomic_write_json(run / "eval" / f"{cfg.method}.json", result)
    clear_parts(run, cfg.method)
    return result


def summary(result: dict[str, Any]) -> str:
    """One line: env, method, reward mean ± SE, fidelity."""
    r, f = result["reward"], result["fidelity"]
    n_t, n_e = len(result["trainings"]), len(result["trainings"][0]["returns"])
    if f["mean"] is None:
        fid = "fidelity n/a"
    elif f["metric"] == "agreement":
        fid = f"action agreement {100 * f['mean']:.1f} ± {100 * f['se']:.1f} %"
    else:
        fid = f"action MSE {f['mean']:.4g} ± {f['se']:.2g}"
    dup = f.get("held_out_duplicates") or 0
    if dup:
        fid += (f" ({dup} of {f['held_out_states']} held-out states are copies of training states: "
                f"not held-out fidelity; the env replays its episodes)")
    eps = (result.get("config") or {}).get("epsilon") or 0
    seeds = [t.get("discovery_seed") for t in result["trainings"]]
    disc = (f", discovery seeds {seeds[0]}..{seeds[-1]}" if None not in seeds and len(seeds) > 1
            else "") + (f", ε-greedy play with ε = {eps:g}" if eps else "")
    runs = (f"{n_t} groups x {n_e} episodes, nothing trained" if result["method"] == "blackbox"
            else f"{n_t} trainings x {n_e} episodes")
    return (f"{result['env_id']} {result['method']}: reward {r['mean']:.2f} ± {r['se']:.2f} "
            f"({runs}{disc}); {fid} on held-out states; "
            f"saved to {Path(result['run']) / 'eval' / (result['method'] + '.json')}")


def run_evaluate(cfg: EvaluateConfig) -> str:
    """``ppa evaluate``: evaluate, store, and return what to print (JSON with ``--json``)."""
    result = evaluate(cfg)
    return json.dumps(result, indent=2, sort_keys=True) if cfg.json else summary(result)
