"""The whole pipeline on one policy, each stage cached in the run directory.

``collect`` → ``discover`` → ``pwnet`` (one per prototype source). A stage whose output
exists and was made with the same settings is reused, so a second start goes straight to the
viewer; changed settings recompute that stage and those after it, and say which setting
changed. Pass ``--fresh`` to recompute everything.
"""

from __future__ import annotations

import json
import re
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated

import tyro

from core import precomputed
from core.agents.envs import env_slug
from core.errors import PPAError
from core.rundir import RunDir
from core.threads import DEFAULT_THREADS, set_threads


@dataclass
class PipelineConfig:
    """Collect, discover prototypes and train PW-Nets for a policy, caching every stage."""

    policy: Annotated[Path, tyro.conf.Positional, tyro.conf.arg(metavar="[POLICY]")] = Path(
        "assets/policies/LunarLander-v3")
    """Black-box policy (a `ppa train` folder, SB3 .zip, zoo folder or torch .pt)."""
    run: Annotated[Path | None, tyro.conf.arg(help_behavior_hint="", metavar="PATH")] = None
    """Run directory (default: runs/<env of the policy>, or runs/<env>-<policy> when that one is
    another policy's run: a run is never replaced by another policy's)."""
    env: Annotated[str | None, tyro.conf.arg(help_behavior_hint="")] = None
    """Env id to play, as `ppa collect --env` (default: the env the policy was trained on)."""
    head: Annotated[str | None, tyro.conf.arg(help_behavior_hint="")] = None
    """The head Linear(s) PPA explains, as `ppa collect --head` (default: found as collect finds it)."""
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


def _read_json(path: Path) -> dict | None:
    try:
        return json.loads(path.read_text())
    except (OSError, json.JSONDecodeError):
        return None


def changed_settings(recorded: dict | None, wanted: dict) -> list[str]:
    """``["steps 10000 -> 500", ...]`` for every setting whose recorded value differs.

    ``recorded`` is what the stage's output says made it (``None``: no readable output). A
    setting the output does not record counts as changed, so an old or foreign output is
    recomputed rather than trusted.
    """
    if recorded is None:
        return []
    out = []
    for key, value in wanted.items():
        have = recorded.get(key, "<not recorded>")
        if have != value:
            out.append(f"{key} {have} -> {value}")
    return out


def collect_settings(manifest: dict) -> dict:
    """The pipeline's collect settings as a dataset manifest records them."""
    policy = manifest.get("policy") or {}
    return {"policy": policy.get("source"), "steps": manifest.get("n_steps"),
            "seed": manifest.get("seed"), "env": policy.get("env"), "head": policy.get("head")}


def discover_settings(config: dict) -> dict:
    """The pipeline's discover settings as ``discovery/config.json`` records them."""
    c = config.get("config") or {}
    return {"epochs": c.get("epochs"), "seed": c.get("seed"), "holdout": config.get("holdout")}


def pwnet_settings(info: dict) -> dict:
    """The pipeline's PW-Net settings as ``pwnet/<source>/pwnet.json`` records them."""
    meta = info.get("meta") or {}
    return {"seed": meta.get("seed"), "fill_missing": meta.get("fill_missing")}


def _stage(name: str, output: Path, recorded: dict | None, wanted: dict, force: bool,
           run: Callable[[], object], log: Callable[[str], None]) -> bool:
    """Run a stage unless its output exists and was made with ``wanted``; True if it ran."""
    changes = changed_settings(recorded, wanted)
    if output.exists() and recorded is not None and not changes and not force:
        log(f"[{name}] cached ({', '.join(f'{k} {v}' for k, v in wanted.items())})")
        return False
    why = ("recomputing: " + ", ".join(changes) if changes
           else "recomputing: an earlier stage changed" if output.exists() and force
           else "recomputing: its output is unreadable" if output.exists() and recorded is None
           else "running")
    log(f"[{name}] {why}")
    t0 = time.perf_counter()
    run()
    log(f"[{name}] done in {time.perf_counter() - t0:.1f} s")
    return True


def _owner(run: Path) -> str | None:
    """The policy a run's dataset was collected with (``None``: no readable dataset)."""
    manifest = _read_json(run / "dataset" / "manifest.json")
    return None if manifest is None else str((manifest.get("policy") or {}).get("source"))


def policy_slug(policy: str | Path) -> str:
    """A folder-name part for a policy: its last two path parts (``ppo-CartPole-v1_1``)."""
    parts = [p for p in re.split(r"[\\/:]+", str(policy)) if p and p != "."][-2:]
    parts = [p[:-4] if p.endswith((".zip", ".pth")) else p for p in parts]
    return re.sub(r"[^A-Za-z0-9._-]+", "_", "-".join(parts)).strip("._-") or "policy"


def run_for(cfg: PipelineConfig, env_id: str) -> tuple[Path, str | None]:
    """The run folder of ``cfg.policy`` and a line to say when it is not the default one.

    A run folder belongs to the policy its dataset was collected with: the default,
    ``runs/<env>``, is this policy's when free or already its own; another policy's run is
    never replaced, this policy gets ``runs/<env>-<policy>`` instead (and a short hash of
    the policy's path when that too belongs to another). A ``--run`` that belongs to another
    policy is refused unless ``--fresh`` asks to replace it.
    """
    import hashlib

    want = str(cfg.policy)
    if cfg.run is not None:
        run = Path(cfg.run)
        owner = _owner(run)
        if owner is not None and owner != want and not cfg.fresh:
            raise PPAError(f"{run} is the run of {owner}, not of {want}: choose another --run (or "
                           f"leave it out: this policy gets its own), or pass --fresh to replace it")
        return run, None
    base = Path("runs") / env_slug(env_id)
    owner = _owner(base)
    if owner is None or owner == want:
        return base, None
    run = base.with_name(f"{base.name}-{policy_slug(cfg.policy)}")
    if _owner(run) not in (None, want):
        run = run.with_name(f"{run.name}-{hashlib.sha256(want.encode()).hexdigest()[:8]}")
    return run, (f"[run] {base} is the run of {owner}; this policy's run is {run} "
                 f"(--run PATH chooses another)")


def prepare_run(cfg: PipelineConfig, log: Callable[[str], None] = print) -> Path:
    """Run the stages of ``cfg.policy`` whose outputs are missing or were made otherwise.

    Each stage's cache is keyed by the settings that made it, read back from its own output
    (dataset manifest: policy, steps, seed; discovery: epochs, seed; PW-Net: seed): a change
    recomputes that stage and every stage after it, and says so.
    """
    from core.agents.policy import load_policy
    from core.data.config import CollectConfig
    from core.data.dataset import collect_run
    from core.discovery.config import DiscoverConfig
    from core.discovery.run import discover_run
    from core.pwnet.config import SOURCES, PWNetRunConfig
    from core.pwnet.run import run_pwnet

    unknown = [s for s in cfg.sources if s not in SOURCES]
    if unknown:
        raise PPAError(f"--sources: unknown prototype source(s) {unknown}; choose from {', '.join(SOURCES)}")
    set_threads(cfg.threads)
    adapter = load_policy(cfg.policy, cfg.env, cfg.head)
    run, note = run_for(cfg, adapter.env_id)
    if note:
        log(note)
    manifest_path = run / "dataset" / "manifest.json"
    manifest = _read_json(manifest_path)
    if manifest is not None and not cfg.fresh and manifest.get("env_id") != adapter.env_id:
        raise PPAError(f"{run} holds a dataset of {manifest.get('env_id')}, not {adapter.env_id}: "
                       "choose another --run or pass --fresh")
    collected = _stage(
        "collect", manifest_path, manifest and collect_settings(manifest),
        {"policy": str(cfg.policy), "steps": cfg.steps, "seed": cfg.seed,
         **{k: v for k, v in (("env", cfg.env), ("head", cfg.head)) if v is not None}},
        cfg.fresh,
        lambda: collect_run(CollectConfig(policy=cfg.policy, out=run, env=cfg.env, head=cfg.head,
                                          steps=cfg.steps,
                                          seed=cfg.seed, overwrite=True, progress=cfg.progress,
                                          threads=cfg.threads)), log)
    disc_path = run / "discovery" / "config.json"
    disc = _read_json(disc_path)
    settings = RunDir(run).resolve()  # the run's recorded split and rule (0.2, heuristic: none yet)
    holdout = settings.holdout

    def discover() -> None:
        settings = {"policy": str(cfg.policy), "steps": cfg.steps, "seed": cfg.seed,
                    "epochs": cfg.epochs, "holdout": holdout}
        shipped = None if cfg.fresh else precomputed.find(env_slug(adapter.env_id), settings,
                                                           run / "dataset")
        if shipped is not None:
            precomputed.install(shipped, run)
            log(f"[discover] the shipped result for these settings, made from this very "
                f"dataset (sha256 verified): {shipped} (--fresh recomputes it)")
            return
        discover_run(DiscoverConfig(run=run, epochs=cfg.epochs, seed=cfg.seed,
                                    progress=cfg.progress, threads=cfg.threads))

    discovered = _stage(
        "discover", run / "discovery" / "prototypes.json", disc and discover_settings(disc),
        {"epochs": cfg.epochs, "seed": cfg.seed, "holdout": holdout}, cfg.fresh or collected,
        discover, log)
    for src in cfg.sources:
        info_path = run / "pwnet" / src / "pwnet.json"
        info = _read_json(info_path)
        _stage(f"pwnet {src}", info_path, info and pwnet_settings(info),
               {"seed": cfg.seed, "fill_missing": settings.fill_missing},
               cfg.fresh or collected or (src == "ppa" and discovered),
               lambda src=src: run_pwnet(PWNetRunConfig(run=run, prototypes=src, seed=cfg.seed,
                                                        threads=cfg.threads)), log)
    return run
