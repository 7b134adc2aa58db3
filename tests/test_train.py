"""``ppa train``: checkpoints, resume, model card."""

from __future__ import annotations

import json

import pytest

from core.errors import PPAError
from core.policy import load_policy
from core.train import TrainConfig, train


@pytest.mark.slow
def test_train_checkpoint_resume_and_card(tmp_path):
    out = tmp_path / "cp"
    cfg = TrainConfig(env="CartPole-v1", out=out, timesteps=2048, checkpoint_every=1024,
                      eval_episodes=3, progress=False)
    card = train(cfg)
    assert card["timesteps"] >= 2048 and card["evaluation"]["episodes"] == 3
    state = json.loads((out / "checkpoints" / "state.json").read_text())
    assert state["num_timesteps"] == card["timesteps"]
    with pytest.raises(PPAError, match="already holds a training checkpoint: pass --resume"):
        train(cfg)
    cfg.resume, cfg.timesteps = True, 4096
    card2 = train(cfg)
    assert card2["timesteps"] >= 4096
    assert card2["wall_time_s"] >= card["wall_time_s"]
    saved = json.loads((out / "model_card.json").read_text())
    for key in ("env_id", "algo", "timesteps", "seed", "wall_time_s", "versions", "evaluation"):
        assert key in saved
    assert saved["versions"]["stable_baselines3"]
    assert (out / "training_curve.png").stat().st_size > 1000
    rows = (out / "train_log.csv").read_text().splitlines()
    assert rows[0] == "timesteps,return,length,wall_s" and len(rows) > 10
    assert load_policy(out).latent_dim == 64


def test_resume_without_checkpoint(tmp_path):
    with pytest.raises(PPAError, match="--resume: no checkpoint at"):
        train(TrainConfig(env="CartPole-v1", out=tmp_path, resume=True, progress=False))
