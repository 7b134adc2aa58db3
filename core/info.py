"""``ppa info``: describe a policy, a dataset or a run directory."""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated

import tyro

from core.errors import PPAError


@dataclass
class InfoConfig:
    """Describe a policy (.zip, .pt or policy folder), a dataset, or a run directory."""

    path: Annotated[Path, tyro.conf.Positional]
    """What to describe (a factory spec file.py:make / pkg.module:make too)."""
    env: str | None = None
    """Env id a plain torch module plays (as `ppa collect --env`)."""
    head: str | None = None
    """Plain torch modules: the head nn.Linear's name (as `ppa collect --head`)."""
    batchnorm_train: Annotated[bool, tyro.conf.FlagCreatePairsOff] = False
    """Plain torch modules: BatchNorm in train mode (as `ppa collect --batchnorm-train`)."""
    no_batchnorm_train: Annotated[bool, tyro.conf.FlagCreatePairsOff] = False
    """Plain torch modules: BatchNorm on running statistics (as `ppa collect --no-batchnorm-train`)."""
    output_index: int | None = None
    """Plain torch modules: the element of a tuple output (as `ppa collect --output-index`)."""


def describe(path: Path, env: str | None = None, head: str | None = None,
             batchnorm_train: bool | None = None, output_index: int | None = None) -> str:
    """A human-readable description of whatever lies at ``path``.

    A policy is loaded as ``ppa collect`` would load it (``env``, ``head``,
    ``batchnorm_train`` are its flags); a run or dataset is summarised from its manifest.
    """
    from core.agents.factory import is_factory_spec

    factory = is_factory_spec(path)
    path = Path(path)
    if not factory and not path.exists():
        raise PPAError(f"{path} does not exist")
    parts: list[str] = []
    is_dataset = not factory and ((path / "manifest.json").exists()
                                  or (path / "dataset" / "manifest.json").exists())
    if is_dataset:
        from core.data.dataset import load_dataset, summarize

        parts.append(summarize(load_dataset(path)))
    if not factory and (path / "discovery").is_dir():
        from core.discovery.run import describe_discovery

        parts.append(describe_discovery(path))
    if is_dataset and (path / "dataset").is_dir():
        parts.append(describe_stages(path))
    if not parts:
        from core.agents.policy import load_policy

        adapter = load_policy(path, env, head, batchnorm_train, output_index=output_index)
        info = adapter.describe()
        from core.agents.transforms import PostHead
        card = getattr(adapter, "card", {}) or {}
        lines = [f"policy   {info['source']}",
                 f"algo     {info['algo']}   env {info['env_id']}",
                 f"obs      {info['observation_shape']}   normalized {info['normalized_obs']}",
                 f"actions  {info['action_space']}",
                 f"latent   {info['latent_dim']}-d   head outputs {info['head_outputs']}",
                 f"action   {PostHead.from_dict(info['transform']).describe()} of the head"
                 + (f" {info['head']}" if info.get("head") else "")
                 + ("   BatchNorm on batch statistics" if info["batchnorm_train"] else ""),
                 f"wrappers {json.dumps(info['wrappers'])}"]
        if card.get("evaluation"):
            ev = card["evaluation"]
            lines.append(f"card     {card.get('timesteps', 0):,} steps, seed {card.get('seed')}, "
                         f"{card.get('wall_time_s', 0):.0f} s; return {ev['mean_return']:.2f} ± "
                         f"{ev['std_return']:.2f} over {ev['episodes']} episodes")
        parts.append("\n".join(lines))
    return "\n\n".join(parts)


def describe_stages(run: Path) -> str:
    """The run's recorded settings, PW-Nets and evaluations, one line each (for ``ppa info``)."""
    from core.rundir import DEFAULT_FILL, DEFAULT_HOLDOUT, DEFAULT_PROTOTYPES_PER_CLASS, RunDir

    rd = RunDir(run)
    rec = rd.recorded()
    if rec is None:
        lines = [f"settings none recorded yet (the first stage decides: holdout {DEFAULT_HOLDOUT}, "
                 f"K {DEFAULT_PROTOTYPES_PER_CLASS}, fill-missing {DEFAULT_FILL})"]
    else:
        fill = (f"fill-missing {rec.fill_missing} (recorded by "
                f"{rec.recorded_by.get('fill_missing', '?')})" if rec.fill_missing is not None
                else f"fill-missing not recorded yet (the first stage that fills decides: "
                     f"{DEFAULT_FILL})")
        lines = [f"settings holdout {rec.holdout}, K {rec.prototypes_per_class} (recorded by "
                 f"{rec.recorded_by.get('holdout', '?')}, {rec.source}); {fill}"]
    pw = run / "pwnet"
    nets = sorted(p for p in pw.iterdir() if (p / "pwnet.json").exists()) if pw.is_dir() else []
    for p in nets:
        try:
            meta = json.loads((p / "pwnet.json").read_text()).get("meta") or {}
        except (OSError, ValueError, AttributeError):
            lines.append(f"pwnet    {p.name:<12} unreadable pwnet.json")
            continue
        fid = meta.get("fidelity") or {}
        fid_txt = ", ".join(f"{k} {v:.4g}" for k, v in fid.items() if isinstance(v, int | float))
        lines.append(f"pwnet    {p.name:<12} {len(meta.get('prototypes') or [])} prototypes, "
                     f"seed {meta.get('seed')}, held-out {fid_txt or 'n/a'}")
    if not nets:
        lines.append("pwnet    none (ppa pwnet RUN --prototypes SRC)")
    ev = sorted(rd.eval.glob("*.json")) if rd.eval.is_dir() else []
    shown = 0
    for f in ev:
        try:
            res = json.loads(f.read_text())
        except (OSError, ValueError):
            lines.append(f"eval     {f.stem:<12} unreadable")
            continue
        if not isinstance(res, dict) or res.get("schema") != "ppa-eval":
            continue
        r = res.get("reward") or {}
        n_t = len(res.get("trainings") or [])
        n_e = len((res.get("trainings") or [{}])[0].get("returns") or [])
        lines.append(f"eval     {f.stem:<12} reward {r.get('mean', float('nan')):.2f} ± "
                     f"{r.get('se', float('nan')):.2f} ({n_t} x {n_e} episodes)")
        shown += 1
    if not shown:
        lines.append("eval     none (ppa evaluate RUN --method M)")
    return "\n".join(lines)


def info_main(cfg: InfoConfig) -> str:
    """``ppa info``."""
    from core.data.config import batchnorm_choice

    return describe(cfg.path, cfg.env, cfg.head,
                    batchnorm_choice(cfg.batchnorm_train, cfg.no_batchnorm_train), cfg.output_index)
