"""Every script in ``examples/`` runs as a user runs it: a fresh python, the repo on
``PYTHONPATH``, another working directory, its exit code 0 and a result worth having.

Examples are found by glob, so a new one is run here without a line added; one with no entry
in ``RUNS`` runs with its defaults, is marked slow and must exit 0 and print something.
"""

from __future__ import annotations

import ast
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
EXAMPLES = sorted((ROOT / "examples").glob("*.py"))


def number(pattern: str, out: str) -> float:
    """The number the example printed after ``pattern``."""
    m = re.search(pattern + r"\s*([0-9.]+)", out)
    assert m, f"{pattern!r} not in the output:\n{out}"
    return float(m.group(1))


def check_01(out: str, tmp: Path) -> None:
    # measured 0.974 (defaults, seed 0); seeds 1-3 gave 0.991, 0.953, 0.869
    assert number("nearest-prototype accuracy:", out) >= 0.9
    assert "loaded back: same embedding True" in out
    assert (tmp / "ppa" / "config.json").exists()


def check_02(out: str, tmp: Path) -> None:
    # measured 0.920 against 0.395 for the most frequent action (seeds 1, 2: 0.942, 0.913)
    agreement = number("held-out agreement with the black box:", out)
    assert agreement >= 0.85 and agreement > number("the most frequent action:", out) + 0.3
    assert "clone: True" in out and "same actions True" in out
    assert (tmp / "pwnet" / "pwnet.json").exists()


def check_03(out: str, tmp: Path) -> None:
    # measured 0.993 (PPO 2048 steps, 2000 collected), 0.989 (defaults), 0.972 (shipped policy)
    assert number("held-out agreement with the agent", out) >= 0.9
    assert (tmp / "run" / "discovery" / "prototypes.json").exists()


# name -> (arguments for a quick run, given the output folder; check of the output)
RUNS = {
    "01_discover_on_your_arrays.py": (lambda out: ["--out", str(out / "ppa")], check_01),
    "02_pwnet_on_your_arrays.py": (lambda out: ["--out", str(out / "pwnet")], check_02),
    "03_explain_your_sb3_agent.py": (lambda out: ["--timesteps", "2048", "--steps", "2000",
                                                  "--epochs", "3", "--pwnet-epochs", "5",
                                                  "--out", str(out)], check_03),
}
FAST = {"01_discover_on_your_arrays.py", "02_pwnet_on_your_arrays.py"}  # under ~10 s each


def test_examples_are_found():
    assert {p.name for p in EXAMPLES} >= set(RUNS)


@pytest.mark.parametrize("path", EXAMPLES, ids=lambda p: p.name)
def test_example_says_what_it_shows_and_how_to_run_it(path):
    doc = ast.get_docstring(ast.parse(path.read_text()))
    assert doc and "What it shows" in doc and f"python examples/{path.name}" in doc, path


@pytest.mark.parametrize("path", [p if p.name in FAST else pytest.param(p, marks=pytest.mark.slow)
                                  for p in EXAMPLES], ids=lambda p: p.name)
def test_example_runs(path, tmp_path):
    args, check = RUNS.get(path.name, (lambda out: [], None))
    out_dir = tmp_path / "out"
    out_dir.mkdir()
    env = {**os.environ, "PYTHONPATH": str(ROOT), "OMP_NUM_THREADS": "1", "MUJOCO_GL": "egl"}
    proc = subprocess.run([sys.executable, str(path), *args(out_dir)], cwd=tmp_path, env=env,
                          capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, f"{path.name} failed:\n{proc.stdout}\n{proc.stderr}"
    assert proc.stdout.strip(), f"{path.name} printed nothing"
    if check is not None:
        check(proc.stdout, out_dir)


def readme_api_snippets() -> str:
    """The Python blocks of the README's "Python API" section, in order, as one script."""
    text = (ROOT / "README.md").read_text()
    section = text.split("\n## Python API\n", 1)[1].split("\n## ", 1)[0]
    return "\n".join(re.findall(r"```python\n(.*?)```", section, flags=re.S))


@pytest.mark.slow
def test_readme_python_api_snippets_run(tmp_path):
    """The README's snippets run in order from a copy of the repository root (assets linked)."""
    script = readme_api_snippets()
    assert script.count("\n") > 40 and "PPA(" in script and "PWNet(" in script
    (tmp_path / "assets").symlink_to(ROOT / "assets")
    env = {**os.environ, "PYTHONPATH": str(ROOT), "OMP_NUM_THREADS": "1", "MUJOCO_GL": "egl"}
    proc = subprocess.run([sys.executable, "-c", script + "\nprint('agreement', "
                           "fidelity(task, net.predict(ds.latents[task.held_rows])))"],
                          cwd=tmp_path, env=env, capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, f"the README's snippets failed:\n{proc.stdout}\n{proc.stderr}"
    assert number("agreement", proc.stdout) >= 0.9
    assert (tmp_path / "runs" / "cp" / "discovery" / "prototypes.json").exists()
