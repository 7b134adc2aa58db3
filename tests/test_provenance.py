"""Every result file says what made it: code, packages, machine, kernels, threads."""

from __future__ import annotations

import subprocess
from pathlib import Path

from core.provenance import PACKAGES, provenance

ROOT = Path(__file__).resolve().parents[1]


def test_provenance_names_code_packages_machine_kernels_threads():
    p = provenance()
    assert set(p) == {"code", "packages", "machine", "kernels", "threads"}
    assert set(PACKAGES) <= set(p["packages"]) and p["packages"]["torch"]
    assert p["kernels"]["discovery_patches"] == "numba"  # the one patch kernel
    assert p["threads"]["torch"] >= 1


def test_code_version_is_this_checkout():
    try:
        head = subprocess.run(["git", "-C", str(ROOT), "rev-parse", "HEAD"], capture_output=True,
                              text=True, check=True).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        head = None
    assert provenance()["code"]["commit"] == head
