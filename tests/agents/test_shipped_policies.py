"""The black boxes under ``assets/policies``: each card is consistent, each policy loads and
acts in its env, and each meets the return we set as its goal before it is explained."""

from __future__ import annotations

import json
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest

from core.agents.envs import env_slug
from core.agents.policy import load_policy
from core.agents.registry import REGISTRY

POLICIES = Path(__file__).resolve().parents[2] / "assets" / "policies"

# the mean over the card's 30 deterministic episodes a black box must reach before it is
# explained: gymnasium's "solved" threshold for the classic envs, the tracker's goals for the rest
GOALS = {
    "CartPole-v1": gym.spec("CartPole-v1").reward_threshold,  # 475
    "Acrobot-v1": gym.spec("Acrobot-v1").reward_threshold,  # -100
    "LunarLander-v3": gym.spec("LunarLander-v3").reward_threshold,  # 200
    "HumanoidStandup-v5": 70_000.0,
    "BipedalWalker-v3": 250.0,
    "CarRacing-v3": 700.0,
    "ALE/Pong-v5": 10.0,
}
SHIPPED = sorted(p.name for p in POLICIES.iterdir() if (p / "model_card.json").exists())


def card(name: str) -> dict:
    return json.loads((POLICIES / name / "model_card.json").read_text())


def test_every_goal_env_is_shipped():
    assert sorted(env_slug(e) for e in GOALS) == SHIPPED


@pytest.mark.parametrize("name", SHIPPED)
def test_card_is_consistent_and_meets_its_goal(name):
    c = card(name)
    assert env_slug(c["env_id"]) == name
    assert c["env_id"] in REGISTRY
    ev = c["evaluation"]
    assert ev["deterministic"] is True
    assert ev["episodes"] == len(ev["returns"]) == 30
    assert ev["mean_return"] == pytest.approx(np.mean(ev["returns"]), abs=1e-3)
    assert ev["std_return"] == pytest.approx(np.std(ev["returns"]), abs=1e-3)
    assert ev["mean_return"] >= GOALS[c["env_id"]]
    for f in (POLICIES / name).rglob("*"):
        assert f.stat().st_size < 20 * 2**20, f"{f} is over the 20 MB a committed file may have"


@pytest.mark.parametrize("name", SHIPPED)
def test_policy_loads_and_acts_in_its_env(name):
    c = card(name)
    adapter = load_policy(POLICIES / name)
    assert adapter.env_id == c["env_id"]
    assert adapter.latent_dim == c["latent_dim"]
    venv = adapter.make_vec_env(n_envs=1, seed=0, lean=True)
    try:
        obs = venv.reset()
        z, out = adapter.forward(obs)
        assert z.shape == (1, c["latent_dim"]) and np.isfinite(z).all()
        assert out.shape == (1, adapter.n_outputs) and np.isfinite(out).all()
        venv.step(adapter.act(obs))
    finally:
        venv.close()


@pytest.mark.parametrize("name", SHIPPED)
def test_checkpoint_is_resumable_and_no_policy_is_stored_twice(name):
    from core.agents.train import checkpoint_files, has_checkpoint, same_zip_contents

    folder = POLICIES / name
    assert has_checkpoint(folder), f"{folder}: `ppa train --resume` would find no checkpoint"
    ckpt, _ = checkpoint_files(folder)
    if ckpt != folder / "model.zip":  # a separate last checkpoint must be another policy
        assert not same_zip_contents(ckpt, folder / "model.zip")
