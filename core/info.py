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


def info_main(cfg: InfoConfig) -> str:
    """``ppa info``."""
    from core.data.config import batchnorm_choice

    return describe(cfg.path, cfg.env, cfg.head,
                    batchnorm_choice(cfg.batchnorm_train, cfg.no_batchnorm_train), cfg.output_index)
