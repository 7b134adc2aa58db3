"""Shipped discovery results for the default run, used only when verified.

The README's main job (``ppa explore`` on the shipped LunarLander black box, 10,000 steps,
seed 0, 200 epochs) spends most of its first start in discovery. Collection is deterministic,
so a fresh clone collects the very dataset the shipped result was made from: when the
sha256 of the collected arrays and the settings both equal those recorded in
``assets/runs/<env>/precomputed.json``, the shipped ``discovery/`` folder is copied into the
run instead of recomputed, and the log says so. Any difference (another machine's float
rounding, other settings, ``--fresh``) and discovery runs as usual. ``make_precomputed``
writes the folder from a finished run.
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path
from typing import Any

from core.data.dataset import dataset_sha256
from core.io import atomic_dir, atomic_write_json

ROOT = Path(__file__).resolve().parents[1] / "assets" / "runs"


def find(env_slug: str, settings: dict[str, Any], dataset: Path,
         root: Path | None = None) -> Path | None:
    """The shipped ``discovery/`` folder made from this very dataset with these settings."""
    folder = (root or ROOT) / env_slug
    meta_path = folder / "precomputed.json"
    if not meta_path.exists():
        return None
    try:
        meta = json.loads(meta_path.read_text())
        if meta.get("settings") != settings:
            return None
        if meta.get("dataset_sha256") != dataset_sha256(dataset):
            return None
    except (OSError, json.JSONDecodeError):
        return None
    disc = folder / "discovery"
    return disc if (disc / "prototypes.json").exists() else None


def install(shipped: Path, run: Path) -> None:
    """Copy a shipped ``discovery/`` folder into ``run`` atomically."""
    with atomic_dir(Path(run) / "discovery") as tmp:
        for f in Path(shipped).iterdir():
            shutil.copy2(f, tmp / f.name)


def make_precomputed(run: Path, env_slug: str, settings: dict[str, Any],
                     root: Path | None = None) -> Path:
    """Ship ``run``'s discovery for ``settings`` under ``root/env_slug`` (maintainers only)."""
    folder = (root or ROOT) / env_slug
    with atomic_dir(folder / "discovery") as tmp:
        for f in (Path(run) / "discovery").iterdir():
            shutil.copy2(f, tmp / f.name)
    atomic_write_json(folder / "precomputed.json", {
        "settings": settings, "dataset_sha256": dataset_sha256(Path(run) / "dataset"),
        "made_from": str(run), "what": "the discovery/ folder of `ppa explore` on these settings"})
    return folder
