"""Command-line configuration of the bench stage (``ppa evaluate``, ``table``, ``ablate``, ``ablate-figure``).

Each dataclass is one command's arguments, parsed by tyro; the engine functions take it.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Annotated

import tyro

from core.threads import DEFAULT_THREADS


@dataclass
class EvaluateConfig:
    """Evaluate one method on a run: T trainings x N seeded episodes, mean ± SE, fidelity."""

    run: Annotated[Path, tyro.conf.Positional, tyro.conf.arg(metavar="RUN")]
    """Run directory (holds dataset/; discovery/ for --method ppa). Results go to RUN/eval/METHOD.json."""
    method: str = "ppa"
    """ppa, ppa-stable (3 discovery seeds vote among fixed candidate states), heuristic, kmeans, learned
    (PW-Net*), random, viper or blackbox."""
    trainings: int = 5
    """Independent trainings (seeds seed, seed+1, ...)."""
    episodes: int = 30
    """Evaluation episodes per training."""
    seed: int = 0
    """Seed of training t is seed + t."""
    episode_seed: int = 100_000
    """Episode i of training t is reset with seed episode_seed + t * episodes + i."""
    parallel_episodes: int = 8
    """Episodes played side by side, one batched policy call per step (1: one after another).
    Each episode has its own fresh env either way. Discrete actions give the same returns at
    any value; continuous ones carry batching's float rounding (~1e-7) into the physics, so
    their episodes differ from a run with another value (each value repeats exactly)."""
    threads: int = DEFAULT_THREADS
    """CPU threads for torch, numba and BLAS, recorded in the output (1 is fastest on a shared machine)."""
    prototypes_per_class: Annotated[int | None, tyro.conf.arg(help_behavior_hint="")] = None
    """Prototypes per class K (heuristic, kmeans, learned, random; ppa takes what discovery
    found). Default: the run's recorded K (RUN/settings.json), else 1; a value that disagrees
    with the recorded one is refused."""
    fill_missing: Annotated[str | None, tyro.conf.arg(help_behavior_hint="")] = None
    """Missing-class rule, the same for every prototype source: none (a class the source gives
    no prototype keeps none) or heuristic (it gets the heuristic source's prototype); recorded.
    Default: the run's recorded rule (RUN/settings.json), else heuristic; a value that disagrees
    with the recorded one is refused."""
    epochs: int = 10
    """PW-Net training epochs."""
    epsilon: float = 0.0
    """Chance per step of playing a uniformly random action instead of the method's (some authors
    evaluate their agents so: PW-Net's Pong DQN at 0.0495); recorded. 0: the method's own action.
    The explanation and fidelity are always the greedy head's."""
    epsilon_seed: int = 0
    """Seed of the random actions (training t draws from default_rng([epsilon_seed, t]);
    reproducible for the same --parallel-episodes)."""
    discovery_seeds: str = "per-training"
    """--method ppa: per-training (training t uses discovery seed t, refitted with the run's
    discovery config on the same training rows and cached in RUN/discovery_seeds/, so the ±
    includes discovery, as random and PW-Net* redraw theirs) or fixed (every training uses
    RUN/discovery: the ± is the PW-Net's alone)."""
    holdout: Annotated[float | None, tyro.conf.arg(help_behavior_hint="")] = None
    """Fraction of the dataset's episodes held out, of training, for fidelity. Default: the run's recorded split
    (RUN/settings.json), else 0.2; a value that disagrees with the recorded one is refused."""
    viper_depth: int = 12
    """VIPER: maximum tree depth."""
    viper_iterations: int = 8
    """VIPER: DAgger iterations."""
    policy: Annotated[Path | None, tyro.conf.arg(help_behavior_hint="")] = None
    """Black box to use (default: the one the dataset was collected with)."""
    backend: str = "local"
    """Where the trainings run: local (this machine, one training after another) or ray (one Ray task per training,
    declaring --threads CPUs; needs pip install -e '.[ray]'). Results land in the same store
    either way, so a stopped run resumes on the other backend."""
    address: Annotated[str | None, tyro.conf.arg(help_behavior_hint="")] = None
    """Ray cluster to join: HOST:PORT of its head (ray start --head prints it) or auto (the one
    started on this machine); default: a Ray instance of this run's own. Only with --backend ray."""
    max_retries: int = 3
    """Ray: times a task is rerun when its worker dies (a node lost, a process killed)."""
    json: bool = False
    """Print the full result as JSON instead of a summary line."""
    progress: bool = True
    """Show progress bars."""


@dataclass
class TrustConfig:
    """How far to trust each prototype: seed support, typicality, coverage (core/bench/prototype_trust.py)."""

    run: Annotated[Path, tyro.conf.Positional, tyro.conf.arg(metavar="RUN")]
    """Run directory: RUN/discovery/prototypes.json and every RUN/pwnet/<source>/prototypes.json
    gain a trust record per prototype; all of it also goes to RUN/eval/trust.json."""
    seeds: int = 5
    """Seeds each seeded source is redrawn with (ppa: discovery seeds 0..S-1, the very
    discoveries ppa evaluate trains on, cached in RUN/discovery_seeds/)."""
    radius: float = 0.2
    """A seed agrees with a prototype when it grounds the class within this fraction of the
    cloud's RMS radius (in z) of it."""
    sources: tuple[str, ...] = ()
    """Only these sets (ppa, heuristic, kmeans, learned, random; default: every set the run has)."""
    fill_missing: Annotated[str | None, tyro.conf.arg(help_behavior_hint="")] = None
    """Missing-class rule of the redrawn PW-Net sets (as the sets being measured were made;
    discovery's own set is measured unfilled). Default: the run's recorded rule (RUN/settings.json), else heuristic; a value that disagrees
    with the recorded one is refused."""
    pwnet_epochs: int = 10
    """PW-Net* training epochs of the learned source's redraws."""
    threads: int = DEFAULT_THREADS
    """CPU threads for torch, numba and BLAS (1 is fastest on a shared machine)."""


@dataclass
class TableConfig:
    """Tables 1-2 of the paper (methods x envs, reward mean ± SE) from stored ppa evaluate results."""

    runs: Annotated[tuple[Path, ...], tyro.conf.Positional, tyro.conf.arg(metavar="RUN")]
    """Run directories whose eval/*.json results to tabulate."""
    out: Path | None = None
    """Also write OUT.md and OUT.csv (e.g. docs/results); default: print the Markdown only."""
    decimals: int = 2
    """Decimals of the reward."""
    rows: Annotated[tuple[str, ...], tyro.conf.arg(help_behavior_hint="")] = ()
    """Methods to show, in order (default: all that have a result, in the paper's order)."""


@dataclass
class AblateConfig:
    """Sweep one discovery hyper-parameter; discover, train and evaluate a PW-Net per value."""

    run: Annotated[Path, tyro.conf.Positional, tyro.conf.arg(metavar="RUN")]
    """Run directory (holds dataset/); results go to RUN/ablate/PARAM/."""
    param: str
    """Discovery hyper-parameter: m, gamma, n_alpha, n_beta, T, delta, alpha, eps, prototypes_per_class (or any other numeric DiscoveryConfig field)."""
    values: tuple[str, ...] = ()
    """Values to try (parsed as the parameter's type)."""
    paper_grid: bool = False
    """Sweep the paper's values of --param (core.bench.ablate.PAPER_GRID) instead of --values."""
    trainings: int = 5
    """PW-Net trainings per value."""
    episodes: int = 30
    """Evaluation episodes per training."""
    seed: int = 0
    """Training t of every point discovers with seed seed + t and trains its PW-Net with seed seed + t."""
    episode_seed: int = 100_000
    """Episode i of training t is reset with seed episode_seed + t * episodes + i."""
    parallel_episodes: int = 8
    """Episodes played side by side (see ``ppa evaluate --help``)."""
    epochs: Annotated[int | None, tyro.conf.arg(help_behavior_hint="")] = None
    """Discovery epochs (default: DiscoveryConfig's)."""
    pwnet_epochs: int = 10
    """PW-Net training epochs."""
    fill_missing: Annotated[str | None, tyro.conf.arg(help_behavior_hint="")] = None
    """Missing-class rule, the same for every prototype source: none (a class the source gives
    no prototype keeps none) or heuristic (it gets the heuristic source's prototype); recorded.
    Default: the run's recorded rule (RUN/settings.json), else heuristic; a value that disagrees
    with the recorded one is refused."""
    holdout: Annotated[float | None, tyro.conf.arg(help_behavior_hint="")] = None
    """Fraction of the dataset's episodes held out, of discovery and PW-Net training, for fidelity. Default: the run's recorded split
    (RUN/settings.json), else 0.2; a value that disagrees with the recorded one is refused."""
    workers: int = 0
    """Parallel processes of --backend local (0: one per available core, at most one per value)."""
    threads: int = DEFAULT_THREADS
    """CPU threads for torch, numba and BLAS, recorded in the output (1 is fastest on a shared machine)."""
    backend: str = "local"
    """Where the points run: local (this machine: --workers processes) or ray (one Ray task per point,
    declaring --threads CPUs; needs pip install -e '.[ray]'). Results land in the same store
    either way, so a stopped run resumes on the other backend."""
    address: Annotated[str | None, tyro.conf.arg(help_behavior_hint="")] = None
    """Ray cluster to join: HOST:PORT of its head (ray start --head prints it) or auto (the one
    started on this machine); default: a Ray instance of this run's own. Only with --backend ray."""
    max_retries: int = 3
    """Ray: times a task is rerun when its worker dies (a node lost, a process killed)."""
    gpus_per_task: Annotated[float | None, tyro.conf.arg(help_behavior_hint="")] = None
    """Ray: GPUs each point declares; discovery runs on CUDA when > 0 (default: 1 where the
    cluster has a GPU, else 0). PW-Nets train on the CPU."""
    overwrite: bool = False
    """Recompute points that are already finished."""
    policy: Annotated[Path | None, tyro.conf.arg(help_behavior_hint="")] = None
    """Black box to use (default: the one the dataset was collected with)."""
    progress: bool = True
    """Show a progress bar over the points."""


@dataclass
class AblateFigureConfig:
    """One PNG with every finished ablation sweep of a run (the paper's ablation figures)."""

    run: Annotated[Path, tyro.conf.Positional, tyro.conf.arg(metavar="RUN")]
    """Run directory whose ablate/<param>/results.csv files are drawn."""
    out: Annotated[Path | None, tyro.conf.arg(help_behavior_hint="")] = None
    """PNG to write (default: RUN/ablate/ablation.png)."""
    title: Annotated[str | None, tyro.conf.arg(help_behavior_hint="")] = None
    """Figure title (default: the env id and the sweep settings)."""


@dataclass
class QualityConfig:
    """Explanation quality of prototype sets on a run's held-out states (see core/bench/quality.py)."""

    run: Annotated[Path, tyro.conf.Positional, tyro.conf.arg(metavar="RUN")]
    """Run directory (holds dataset/; discovery/ for the ppa source). Writes RUN/eval/quality.json."""
    sources: tuple[str, ...] = ("ppa", "ppa-stable", "heuristic", "kmeans", "learned", "random")
    """Prototype sources to measure (ppa-stable's stability fits discovery seeds
    0..S*stability-seeds-1, cached in RUN/discovery_seeds/)."""
    seed: int = 0
    """Seed of the PW-Net trainings and of the seeded sources; stability uses seed .. seed+S-1."""
    prototypes_per_class: Annotated[int | None, tyro.conf.arg(help_behavior_hint="")] = None
    """Prototypes per class K (heuristic, kmeans, learned, random; ppa takes what discovery
    found). Default: the run's recorded K (RUN/settings.json), else 1; a value that disagrees
    with the recorded one is refused."""
    fill_missing: Annotated[str | None, tyro.conf.arg(help_behavior_hint="")] = None
    """Missing-class rule, the same for every prototype source: none (a class the source gives
    no prototype keeps none) or heuristic (it gets the heuristic source's prototype); recorded.
    Default: the run's recorded rule (RUN/settings.json), else heuristic; a value that disagrees
    with the recorded one is refused."""
    epochs: int = 10
    """PW-Net training epochs (deletion faithfulness reads the trained PW-Net)."""
    holdout: Annotated[float | None, tyro.conf.arg(help_behavior_hint="")] = None
    """Fraction of the dataset's episodes held out, of every learning stage: every measure is taken on them. Default: the run's recorded split
    (RUN/settings.json), else 0.2; a value that disagrees with the recorded one is refused."""
    stability_seeds: int = 5
    """Seeds per source for stability (c), seed .. seed+S-1; 0 or 1 skips it. ppa's are the
    run's discovery seeds (RUN/discovery for its own seed, the others refitted and cached in
    RUN/discovery_seeds/, shared with ppa evaluate's per-training discovery seeds)."""
    stability_epochs: Annotated[int | None, tyro.conf.arg(help_behavior_hint="")] = None
    """Discovery epochs of ppa's stability runs (default: the run's discovery config). Other
    epochs refit every seed and cache none (the cache holds the run's config only)."""
    random_draws: int = 100
    """Random prototype sets drawn (seeds 0..N-1, the same missing-class rule as every source):
    each measure's band among them and every source's percentile in it."""
    deletion_draws: int = 20
    """How many of the random draws (the first ones) also get the deletion measure, which
    needs a trained PW-Net each (0..--random-draws)."""
    policy: Annotated[Path | None, tyro.conf.arg(help_behavior_hint="")] = None
    """Black box to use (default: the one the dataset was collected with)."""
    threads: int = DEFAULT_THREADS
    """CPU threads for torch, numba and BLAS, recorded in the output (1 is fastest on a shared machine)."""
