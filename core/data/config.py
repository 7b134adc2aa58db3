"""Command-line configuration of the data stage (``ppa collect``).

Each dataclass is one command's arguments, parsed by tyro; the engine functions take it.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Annotated

import tyro

from core.errors import PPAError
from core.threads import DEFAULT_THREADS


@dataclass
class CollectConfig:
    """Roll a policy out and record the dataset of docs/method.md, "Dataset"."""

    policy: Path
    """Policy: a `ppa train` directory, an SB3 .zip, a zoo agent folder, a torch .pt (pickled module, {"module", "env_id", "wrappers"} dict or TorchScript) or a factory file.py:make / pkg.module:make returning a core.types.AgentSpec (README: Bring your own agent)."""
    out: Path
    """Run directory; the dataset goes to OUT/dataset."""
    env: Annotated[str | None, tyro.conf.arg(help_behavior_hint="")] = None
    """Env id to play (default: the env the policy was trained on)."""
    head: Annotated[str | None, tyro.conf.arg(help_behavior_hint="")] = None
    """Plain torch modules: name of the head nn.Linear (in named_modules()) that PPA explains (default: the last Linear in registration order)."""
    batchnorm_train: Annotated[bool, tyro.conf.FlagCreatePairsOff] = False
    """Plain torch modules: run BatchNorm layers in train mode (batch statistics), every state a batch of its own; without it or --no-batchnorm-train, as the agent says."""
    no_batchnorm_train: Annotated[bool, tyro.conf.FlagCreatePairsOff] = False
    """Plain torch modules: run BatchNorm layers on their running statistics, even where the agent says train mode."""
    output_index: Annotated[int | None, tyro.conf.arg(help_behavior_hint="")] = None
    """Plain torch modules whose forward returns a tuple: the element that is the module's output (logits, Q-values or the action; default: the first)."""
    steps: int = 10_000
    """Number of steps to record."""
    seed: int = 0
    """Seed; env copy i is reset with seed + i, and further episodes follow deterministically."""
    n_envs: int = 8
    """Envs stepped side by side (batched policy forward)."""
    threads: int = DEFAULT_THREADS
    """CPU threads for torch, numba and BLAS, recorded in the output (1 is fastest on a shared machine)."""
    frames: bool = True
    """Record a rendered JPEG frame per step."""
    frame_size: int = 160
    """Longest side of stored frames, in pixels."""
    jpeg_quality: int = 80
    """JPEG quality of stored frames (1-100)."""
    overwrite: bool = False
    """Replace an existing dataset in OUT/dataset."""
    progress: bool = True
    """Show a progress bar."""

    def batchnorm(self) -> bool | None:
        """``--batchnorm-train`` / ``--no-batchnorm-train`` as one choice (``None``: neither)."""
        return batchnorm_choice(self.batchnorm_train, self.no_batchnorm_train)


def batchnorm_choice(on: bool, off: bool) -> bool | None:
    """The command line's BatchNorm mode: ``True``, ``False``, or ``None`` (the agent's own)."""
    if on and off:
        raise PPAError("--batchnorm-train and --no-batchnorm-train contradict each other")
    return True if on else (False if off else None)
