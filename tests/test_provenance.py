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


def test_quality_sh_ignores_the_same_result_paths():
    """docs/quality.sh's clean-tree check and provenance's ``dirty`` ignore one list."""
    import re

    from core.provenance import RESULT_PATHS

    text = (ROOT / "docs" / "quality.sh").read_text()
    m = re.search(r"^results=\(([^)]*)\)", text, re.M)
    assert m, "docs/quality.sh has no results=(...) list"
    assert tuple(m.group(1).split()) == RESULT_PATHS


def test_a_changed_result_file_is_not_dirty_code(tmp_path, monkeypatch):
    import core.provenance as prov

    repo = tmp_path / "repo"
    (repo / "docs" / "runs").mkdir(parents=True)
    (repo / "docs" / "runs" / "r.json").write_text("{}\n")
    (repo / "code.py").write_text("x = 1\n")
    git = ["git", "-C", str(repo), "-c", "user.name=t", "-c", "user.email=t@t"]
    subprocess.run([*git, "init", "-q"], check=True)
    subprocess.run([*git, "add", "."], check=True)
    subprocess.run([*git, "commit", "-qm", "init"], check=True)
    monkeypatch.setattr(prov, "ROOT", repo)

    def dirty():
        prov.code_version.cache_clear()
        return prov.code_version()["dirty"]

    try:
        assert dirty() is False
        (repo / "docs" / "runs" / "r.json").write_text('{"new": 1}\n')
        assert dirty() is False  # a result copied in
        (repo / "code.py").write_text("x = 2\n")
        assert dirty() is True
    finally:
        prov.code_version.cache_clear()
