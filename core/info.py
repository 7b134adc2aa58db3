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
    """What to describe."""


def describe(path: Path) -> str:
    """A human-readable description of whatever lies at ``path``."""
    path = Path(path)
    if not path.exists():
        raise PPAError(f"{path} does not exist")
    parts: list[str] = []
    is_dataset = (path / "manifest.json").exists() or (path / "dataset" / "manifest.json").exists()
    if is_dataset:
        from core.data.dataset import load_dataset, summarize

        parts.append(summarize(load_dataset(path)))
    if (path / "discovery").is_dir():
        from core.discovery.run import describe_discovery

        parts.append(describe_discovery(path))
    if not parts:
        from core.agents.policy import load_policy

        adapter = load_policy(path)
        info = adapter.describe()
        card = getattr(adapter, "card", {}) or {}
        lines = [f"policy   {info['source']}",
                 f"algo     {info['algo']}   env {info['env_id']}",
                 f"obs      {info['observation_shape']}   normalized {info['normalized_obs']}",
                 f"actions  {info['action_space']}",
                 f"latent   {info['latent_dim']}-d   head outputs {info['head_outputs']}",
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
    return describe(cfg.path)
