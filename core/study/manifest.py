"""The build manifest of a study (``STUDY/build_manifest.json``, issue #28.9).

The same config and seed build the same study byte for byte: every file of STUDY but the
two named in :data:`NOT_COMPARED`. The manifest holds the sha256 of each of those files, of
the inputs the build read (the policy, the run's prototypes and dataset, the comparison
set) and the versions of the packages that draw the frames, and the build's only time
stamp. A rebuild over a study compares its manifest with the previous one and says what
differed, naming the inputs that changed (a run whose discovery was redone shows other
prototypes: that is its ``discovery/prototypes.json``, not the build).
"""

from __future__ import annotations

import hashlib
import json
import os
import time
from importlib import metadata
from pathlib import Path
from typing import Any

MANIFEST = "build_manifest.json"
NOT_COMPARED = {
    "admin_token": "the admin's secret: drawn by a build into a new folder, kept by a rebuild",
    MANIFEST: "this manifest: it holds the build time",
}
"""The files of a study that two builds of one config may hold differently, and why."""
PACKAGES = ("numpy", "pillow", "opencv-python", "opencv-python-headless", "gymnasium",
            "box2d-py", "box2d", "torch", "stable-baselines3")
"""Packages whose version can change a built frame or an episode (those installed)."""


def sha256(path: Path) -> str:
    """The hex sha256 of the file ``path``."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def file_hashes(root: Path) -> dict[str, str]:
    """``relative path -> sha256`` of every file under ``root`` but :data:`NOT_COMPARED`."""
    root = Path(root)
    return {p.relative_to(root).as_posix(): sha256(p) for p in sorted(root.rglob("*"))
            if p.is_file() and p.relative_to(root).as_posix() not in NOT_COMPARED}


def input_hashes(policy: Path, run: Path, curated: Path | None,
                 base: Path | None = None) -> dict[str, str]:
    """sha256 of the files a build reads: the policy's, the run's prototypes, settings and
    dataset manifest, the comparison set's list (those that exist), keyed by their path
    relative to ``base`` (the study config's folder: the same keys from any checkout)."""
    paths = [policy / "model.zip", policy / "model_card.json",
             run / "discovery" / "prototypes.json", run / "settings.json",
             run / "dataset" / "manifest.json", run / "pwnet" / "human" / "prototypes.json"]
    if curated is not None:
        paths.append(curated)

    def key(p: Path) -> str:
        return os.path.relpath(p, base) if base is not None and p.is_absolute() else str(p)

    return {key(p): sha256(p) for p in paths if p.is_file()}


def versions() -> dict[str, str]:
    """The installed versions of :data:`PACKAGES`."""
    out = {}
    for name in PACKAGES:
        try:
            out[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            continue
    return out


def write_manifest(root: Path, inputs: dict[str, str]) -> dict[str, Any]:
    """Write ``root/build_manifest.json`` for the files now in ``root``; returns it."""
    doc = {"built_at": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
           "not_compared": NOT_COMPARED, "files": file_hashes(root), "inputs": inputs,
           "versions": versions()}
    (Path(root) / MANIFEST).write_text(json.dumps(doc, indent=1) + "\n")
    return doc


def read_manifest(root: Path) -> dict[str, Any] | None:
    """The manifest of the study at ``root`` (``None``: none, or unreadable)."""
    try:
        doc = json.loads((Path(root) / MANIFEST).read_text())
    except (OSError, ValueError):
        return None
    return doc if isinstance(doc, dict) else None


def differences(old: dict[str, Any], new: dict[str, Any]) -> list[str]:
    """What differs between two builds' manifests, one line each ('' list: the same bytes)."""
    lines = []
    for key, what in (("files", "file"), ("inputs", "input"), ("versions", "package")):
        a, b = old.get(key, {}), new.get(key, {})
        for name in sorted(set(a) | set(b)):
            if name not in b:
                lines.append(f"{what} {name}: only in the previous build")
            elif name not in a:
                lines.append(f"{what} {name}: new in this build")
            elif a[name] != b[name]:
                lines.append(f"{what} {name}: {a[name][:12]} -> {b[name][:12]}")
    return lines
