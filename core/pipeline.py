"""The whole pipeline on one policy, each stage cached in the run directory.

``collect`` → ``discover`` → ``pwnet`` (one per prototype source). A stage whose output
already exists in the run directory is reused, so a second start goes straight to the viewer.
Pass ``--fresh`` to recompute everything.
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated

import tyro

from core.agents.envs import env_slug
from core.errors import PPAError
from core.threads import DEFAULT_THREADS, set_threads


@dataclass
class PipelineConfig:
    """Collect, discover prototypes and train PW-Nets for a policy, caching every stage."""

    policy: Annotated[Path, tyro.conf.Positional, tyro.conf.arg(metavar="POLICY")] = Path(
        "assets/policies/LunarLander-v3")
    """Black-box policy (a `ppa train` folder, SB3 .zip, zoo folder or torch .pt)."""
    run: Path | None = None
    """Run directory (default: runs/<env of the policy>)."""
    steps: int = 10_000
    """Dataset size (steps recorded by `ppa collect`)."""
    seed: int = 0
    """Seed of every stage."""
    threads: int = DEFAULT_THREADS
    """CPU threads for torch, numba and BLAS, recorded in the output (1 is fastest on a shared machine)."""
    epochs: int = 200
    """Discovery epochs (the paper's 200)."""
    sources: tuple[str, ...] = ("ppa", "heuristic", "kmeans")
    """PW-Net prototype sources to train (the viewer compares them)."""
    fresh: bool = False
    """Recompute every stage even if its output exists."""
    progress: bool = True
    """Show progress bars."""


def _stage(name: str, done: bool, fresh: bool, run: Callable[[], object], log: Callable[[str], None]) -> None:
    if done and not fresh:
        log(f"[{name}] cached")
        return
    t0 = time.perf_counter()
    run()
    log(f"[{name}] done in {time.perf_counter() - t0:.1f} s")


def prepare_run(cfg: PipelineConfig, log: Callable[[str], None] = print) -> Path:
    """Run the missing stages for ``cfg.policy`` and return the run directory."""
    from core.agents.policy import load_policy
    from core.data.dataset import CollectConfig, collect_run
    from core.discovery.run import DiscoverConfig, discover_run
    from core.pwnet.config import SOURCES, PWNetRunConfig
    from core.pwnet.run import run_pwnet

    unknown = [s for s in cfg.sources if s not in SOURCES]
    if unknown:
        raise PPAError(f"--sources: unknown prototype source(s) {unknown}; choose from {', '.join(SOURCES)}")
    set_threads(cfg.threads)
    adapter = load_policy(cfg.policy)
    run = Path(cfg.run) if cfg.run is not None else Path("runs") / env_slug(adapter.env_id)
    manifest = run / "dataset" / "manifest.json"
    if manifest.exists() and not cfg.fresh:
        m = json.loads(manifest.read_text())
        if m.get("env_id") != adapter.env_id:
            raise PPAError(f"{run} holds a dataset of {m.get('env_id')}, not {adapter.env_id}: choose "
                           "another --run or pass --fresh")
    _stage("collect", manifest.exists(), cfg.fresh, lambda: collect_run(CollectConfig(
        policy=cfg.policy, out=run, steps=cfg.steps, seed=cfg.seed, overwrite=True,
        progress=cfg.progress, threads=cfg.threads)), log)
    discovered = cfg.fresh or not (run / "discovery" / "prototypes.json").exists()
    _stage("discover", not discovered, discovered, lambda: discover_run(DiscoverConfig(
        run=run, epochs=cfg.epochs, seed=cfg.seed, progress=cfg.progress,
        threads=cfg.threads)), log)
    for src in cfg.sources:
        redo = cfg.fresh or (src == "ppa" and discovered)  # ppa prototypes changed
        _stage(f"pwnet {src}", (run / "pwnet" / src / "pwnet.json").exists(), redo,
               lambda src=src: run_pwnet(PWNetRunConfig(run=run, prototypes=src, seed=cfg.seed,
                                                        threads=cfg.threads)), log)
    return run
