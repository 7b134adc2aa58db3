"""The thread policy: ``--threads`` reaches torch, BLAS and numba, bad values are refused,
and every compute command records what was in force in the files it writes."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from core.errors import PPAError
from core.threads import DEFAULT_THREADS, current, set_threads, validate_threads

REPO = Path(__file__).resolve().parents[1]
CARTPOLE = REPO / "assets" / "policies" / "CartPole-v1"


@pytest.fixture(autouse=True)
def _restore_one_thread():
    yield
    set_threads(1)


@pytest.mark.parametrize("n", [1, 2])
def test_set_threads_reaches_torch_and_blas(n):
    got = set_threads(n)
    assert torch.get_num_threads() == n
    assert got["requested"] == n and got["torch"] == n
    if got["blas"] is not None:  # numpy's BLAS pool, through threadpoolctl
        assert got["blas"] == n
    assert current() == got


def test_set_threads_reaches_numba_when_loaded():
    numba = pytest.importorskip("numba")
    set_threads(1)
    assert numba.get_num_threads() == 1
    assert current()["numba"] == 1


def test_default_is_one_thread():
    assert DEFAULT_THREADS == 1


@pytest.mark.parametrize("bad", [0, -3, 1.5, True, "2"])
def test_invalid_thread_counts_are_refused(bad):
    with pytest.raises(PPAError, match=r"--threads must be a whole number >= 1, got"):
        validate_threads(bad)


def test_cli_refuses_zero_threads_and_writes_nothing(tmp_path):
    proc = subprocess.run([sys.executable, "-m", "ppa_viewer.cli", "collect", "--policy",
                           str(CARTPOLE), "--out", str(tmp_path / "run"), "--steps", "50",
                           "--threads", "0", "--no-progress"], capture_output=True, text=True,
                          cwd=REPO)
    assert proc.returncode == 2
    assert "--threads must be a whole number >= 1, got 0" in proc.stderr
    assert "Traceback" not in proc.stderr
    assert not (tmp_path / "run" / "dataset").exists()


@pytest.mark.slow
def test_every_stage_records_its_threads(tmp_path):
    from core.data.config import CollectConfig
    from core.data.dataset import collect_run
    from core.discovery.config import DiscoverConfig
    from core.discovery.run import discover_run
    from core.pwnet.config import PWNetRunConfig
    from core.pwnet.run import run_pwnet

    run = tmp_path / "run"
    collect_run(CollectConfig(policy=CARTPOLE, out=run, steps=600, n_envs=2, frames=False,
                              progress=False, threads=1))
    discover_run(DiscoverConfig(run=run, epochs=1, progress=False, threads=1))
    run_pwnet(PWNetRunConfig(run=run, prototypes="heuristic", epochs=1, threads=1))
    records = [json.loads((run / "dataset" / "manifest.json").read_text())["threads"],
               json.loads((run / "discovery" / "config.json").read_text())["threads"],
               json.loads((run / "pwnet" / "heuristic" / "pwnet.json").read_text())["meta"]["threads"]]
    for rec in records:
        assert rec["requested"] == 1 and rec["torch"] == 1
    info = json.loads((run / "pwnet" / "heuristic" / "pwnet.json").read_text())["meta"]
    assert info["provenance"]["kernels"]["device"] == "cpu"


def test_numba_compiles_after_thread_changes():
    """set_threads must not leave an env setting numba refuses at its next compile (it re-reads
    NUMBA_NUM_THREADS then): UMAP's kernels compiled after a change of --threads."""
    numba = pytest.importorskip("numba")
    set_threads(2)
    set_threads(1)

    @numba.njit(parallel=True)
    def total(x):
        s = 0.0
        for i in numba.prange(x.shape[0]):
            s += x[i]
        return s

    assert total(np.ones(100)) == 100.0
    set_threads(2)

    @numba.njit
    def twice(x):
        return 2 * x

    assert twice(3) == 6


@pytest.mark.slow  # a fresh interpreter imports torch, numba kernels and umap
def test_one_thread_survives_numba_and_provenance_in_a_fresh_process():
    """numba's pool, started late, reset torch's OpenMP threads to the core count: every
    evaluation (provenance() loads the numba kernels) then ran torch on 2 threads."""
    code = ("import torch\n"
            "from core.threads import set_threads\n"
            "set_threads(1)\n"
            "from core.provenance import provenance\n"
            "p = provenance()\n"
            "from core.discovery import _numba_kernels\n"
            "_numba_kernels.ready()\n"
            "import umap  # noqa: F401\n"
            "print(torch.get_num_threads(), p['threads']['torch'], p['threads']['numba'])\n")
    out = subprocess.run([sys.executable, "-c", code], cwd=REPO, capture_output=True, text=True,
                         timeout=240, env={**__import__("os").environ, "OMP_NUM_THREADS": "1"})
    assert out.returncode == 0, out.stderr
    assert out.stdout.split() == ["1", "1", "1"]


def test_set_threads_without_loading_imports_neither_torch_nor_numba():
    """``ppa view``'s call: the environment is set, torch and numba stay unimported."""
    code = ("import os, sys\nfrom core.threads import set_threads\n"
            "assert set_threads(1, load=False) is None\n"
            "print(os.environ['OMP_NUM_THREADS'], 'torch' in sys.modules, 'numba' in sys.modules)")
    env = {k: v for k, v in __import__("os").environ.items() if k != "OMP_NUM_THREADS"}
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=REPO,
                         env=env, timeout=120)
    assert out.returncode == 0, out.stderr
    assert out.stdout.split() == ["1", "False", "False"]
