"""What made a result: code version, packages, machine, kernels and threads, as resolved.

Every result file (``eval/<method>.json``, ``eval/quality.json``, ``pwnet/<src>/pwnet.json``,
ablation points) embeds :func:`provenance`, so a number can be traced to the code and the
machine that produced it, and two numbers are comparable only when these agree.
"""

from __future__ import annotations

import platform
import subprocess
from functools import lru_cache
from importlib import metadata
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("torch", "numpy", "gymnasium", "stable-baselines3", "scikit-learn", "umap-learn",
            "numba", "viser")


#: Tracked paths that hold results and the docs generated from them, not code: a change there
#: does not make the code that measures a number differ from its commit, so ``dirty`` ignores
#: it (the background backlog copies finished results into docs/ while later ones are measured;
#: the browser tests rewrite their committed screenshots).
#: ``docs/quality.sh`` checks the tree with the same list (a test compares them).
RESULT_PATHS = ("README.md", "docs/runs", "docs/quality", "docs/ablation", "docs/img",
                "docs/results.md", "docs/results.csv", "docs/quality.md", "docs/ablations.md",
                "tests/viewer/screenshots")


@lru_cache(maxsize=1)
def code_version() -> dict[str, Any]:
    """``{"commit", "dirty", "dirty_ignores"}`` of this checkout (``None`` outside a git
    checkout): ``dirty`` when a tracked file outside :data:`RESULT_PATHS` differs from the commit."""
    try:
        commit = subprocess.run(["git", "-C", str(ROOT), "rev-parse", "HEAD"], capture_output=True,
                                text=True, timeout=5, check=True).stdout.strip()
        status = subprocess.run(["git", "-C", str(ROOT), "status", "--porcelain", "--untracked-files=no",
                                 "--", ".", *(f":(exclude){p}" for p in RESULT_PATHS)],
                                capture_output=True, text=True, timeout=5, check=True).stdout
        return {"commit": commit, "dirty": bool(status.strip()), "dirty_ignores": list(RESULT_PATHS)}
    except (OSError, subprocess.SubprocessError):
        return {"commit": None, "dirty": None}


@lru_cache(maxsize=1)
def package_versions() -> dict[str, str | None]:
    """Installed versions of the packages that decide the numbers."""
    out: dict[str, str | None] = {"python": platform.python_version()}
    for name in PACKAGES:
        try:
            out[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            out[name] = None
    return out


def kernels() -> dict[str, str]:
    """Which implementation each hot path uses here (as resolved now)."""
    from core.discovery import _numba_kernels

    return {"discovery_patches": "numba" if _numba_kernels.ready() else "unavailable",
            "device": "cpu"}


def provenance() -> dict[str, Any]:
    """Code, packages, machine, kernels and threads in force: embed in every result file."""
    from core.threads import current

    return {"code": code_version(), "packages": package_versions(),
            "machine": {"platform": platform.platform(), "processor": platform.machine()},
            "kernels": kernels(), "threads": current()}
