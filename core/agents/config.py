"""Command-line configuration of the agents stage (``ppa train``).

Each dataclass is one command's arguments, parsed by tyro; the engine functions take it.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Annotated

import tyro

from core.threads import DEFAULT_THREADS


@dataclass
class TrainConfig:
    """Train a black-box policy with the registry's recipe for an env."""

    env: Annotated[str, tyro.conf.Positional, tyro.conf.arg(metavar="ENV")]
    """Gymnasium env id, e.g. CartPole-v1 (see core/agents/registry.py for the recipes)."""
    out: Annotated[Path | None, tyro.conf.arg(help_behavior_hint="")] = None
    """Output directory (default: runs/policies/<env>)."""
    timesteps: Annotated[int | None, tyro.conf.arg(help_behavior_hint="")] = None
    """Total training steps (default: the registry's). With --resume, the total to reach."""
    rounds: Annotated[int | None, tyro.conf.arg(help_behavior_hint="")] = None
    """DAgger recipes (CarRacing) only: total imitation rounds to reach (default: the
    registry's); with --resume, training continues from the next unfinished round."""
    seed: int = 0
    """Seed for the algorithm and the training envs."""
    resume: bool = False
    """Continue from the last checkpoint in --out."""
    reset_log_std: float | None = None
    """With --resume: set a Gaussian policy's log std to this value before continuing. A PPO
    walker can learn a gait whose *mean* action only works with its exploration noise
    (BipedalWalker: stochastic 255, deterministic -67); training on with a small std makes the
    deterministic policy, the one PPA explains, walk. Recorded in the model card."""
    select_every: int = 0
    """Every this many steps, evaluate the deterministic policy on --select-episodes seeded
    episodes (seeds from --select-seed, apart from the card's) and keep the best one in
    checkpoints/best.zip; model.zip is then the best policy, not the last (0: off)."""
    select_episodes: int = 10
    """Episodes per selection evaluation."""
    select_seed: int = 5000
    """First seed of the selection episodes."""
    checkpoint_every: int = 50_000
    """Save a resumable checkpoint every this many steps."""
    eval_episodes: int = 30
    """Seeded evaluation episodes for the model card."""
    eval_seed: int = 1000
    """Episode i of the evaluation is reset with seed eval_seed + i."""
    parallel_episodes: int = 8
    """Card and selection episodes played side by side (see ``ppa evaluate --help``)."""
    threads: int = DEFAULT_THREADS
    """CPU threads for torch, numba and BLAS, recorded in the output (1 is fastest on a shared machine)."""
    progress: bool = True
    """Show a progress bar."""
