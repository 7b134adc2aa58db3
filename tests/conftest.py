"""Fixtures for every test: torch on one thread (the project's --threads default), and a
trust store of policies (core.agents.trust) of the test session's own, not the user's.

And the runs that tests of several stages share (PW-Net, evaluation, ablation): a small real
CartPole run (the shipped PPO policy) and a synthetic Box task.
"""

from __future__ import annotations

import os
import shutil
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
import torch

from core.data.dataset import CollectConfig, Dataset, collect_run
from core.data.discretize import Discretizer
from core.pwnet.task import Task

CARTPOLE = Path(__file__).resolve().parents[1] / "assets" / "policies" / "CartPole-v1"
ACROBOT = CARTPOLE.parent / "Acrobot-v1"


@pytest.fixture(autouse=True, scope="session")
def _session_trust_store(tmp_path_factory):
    """Policies trusted by this session's ``ppa collect`` calls (subprocesses inherit it)."""
    old = os.environ.get("PPA_TRUST_FILE")
    os.environ["PPA_TRUST_FILE"] = str(tmp_path_factory.mktemp("trust") / "trusted.json")
    yield
    if old is None:
        os.environ.pop("PPA_TRUST_FILE", None)
    else:
        os.environ["PPA_TRUST_FILE"] = old


@pytest.fixture(autouse=True)
def _one_thread():
    """Run each test with one torch thread, restoring the setting after it."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


@pytest.fixture(scope="session")
def cp_master(tmp_path_factory) -> Path:
    """A 2,000-step CartPole dataset (no frames), collected once per session."""
    run = tmp_path_factory.mktemp("cp") / "run"
    collect_run(CollectConfig(policy=CARTPOLE, out=run, steps=2000, n_envs=4, frames=False,
                              progress=False))
    return run


@pytest.fixture(scope="session")
def acro_master(tmp_path_factory) -> Path:
    """~20 Acrobot episodes (1,600 steps, no frames: holdout 0.1 and 0.2 hold out different
    episodes), collected once per session."""
    run = tmp_path_factory.mktemp("acro") / "run"
    collect_run(CollectConfig(policy=ACROBOT, out=run, steps=1600, n_envs=1, frames=False,
                              progress=False))
    return run


@pytest.fixture(scope="session")
def acro_discovered(acro_master, tmp_path_factory) -> Path:
    """The Acrobot run with a 2-epoch discovery (seed 0, the run's split recorded by it)."""
    from ppa_viewer.cli import main

    run = Path(shutil.copytree(acro_master, tmp_path_factory.mktemp("acro_disc") / "run"))
    assert main(["discover", str(run), "--epochs", "2", "--no-progress"]) == 0
    return run


def private_copy(run: Path, tmp_path: Path) -> Path:
    """A copy of a session run that a test may write into."""
    return Path(shutil.copytree(run, tmp_path / "run"))


@pytest.fixture
def cp_run(cp_master, tmp_path) -> Path:
    """A private copy of the CartPole run (tests write eval/, pwnet/, discovery/ into it)."""
    run = tmp_path / "run"
    shutil.copytree(cp_master, run)
    return run


def make_box_dataset(n: int = 600, d: int = 8, seed: int = 0) -> Dataset:
    """A synthetic continuous-action dataset: action 0 signed in [-1, 1], action 1 in [0, 1]."""
    rng = np.random.default_rng(seed)
    space = gym.spaces.Box(np.array([-1.0, 0.0], np.float32), np.array([1.0, 1.0], np.float32))
    disc = Discretizer.for_space(space, "Fake-v0")
    Z = rng.normal(size=(n, d)).astype(np.float32)
    A = np.stack([np.tanh(Z[:, 0] * 2), 1 / (1 + np.exp(-3 * Z[:, 1]))], 1).astype(np.float32)
    labels = disc.labels(A)
    episode = (np.arange(n) // 100).astype(np.int32)
    manifest = {"env_id": "Fake-v0", "policy": {"source": "none"},
                "discretizer": {"kind": disc.kind, "n_classes": disc.n_classes,
                                "class_names": list(disc.class_names), "control": list(disc.control),
                                "sign": list(disc.sign)}}
    return Dataset(path=Path("/nonexistent"), manifest=manifest, latents=Z, outputs=A.copy(),
                   actions=A, labels=labels, rewards=np.zeros(n, np.float32),
                   dones=np.zeros(n, bool), episode=episode, step=(np.arange(n) % 100).astype(np.int32))


@pytest.fixture
def box_task() -> Task:
    """A :class:`Task` on the synthetic Box dataset (episode 5 held out)."""
    ds = make_box_dataset()
    held = ds.episode == 5
    rows = np.arange(len(ds))
    return Task(ds, Path("/nonexistent"), rows[~held], rows[held],
                np.array([-1.0, 0.0], np.float32), np.array([1.0, 1.0], np.float32))
