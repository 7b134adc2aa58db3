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


@pytest.mark.slow
def test_select_best_keeps_the_best_evaluated_policy(tmp_path):
    import csv

    out = tmp_path / "sel"
    card = train(TrainConfig(env="CartPole-v1", out=out, timesteps=3072, select_every=1024,
                             select_episodes=2, eval_episodes=2, progress=False))
    rows = list(csv.DictReader(open(out / "checkpoints" / "selection.csv")))
    assert len(rows) == 3
    best = max(rows, key=lambda r: float(r["mean_return"]))
    assert card["selected"]["mean_return"] == pytest.approx(float(best["mean_return"]), abs=1e-3)
    # model.zip is the selected policy: its step count is the best row's, not the last one's
    assert card["timesteps"] == int(best["timesteps"]) == card["selected"]["timesteps"]
    assert (out / "checkpoints" / "best.zip").exists()
    assert json.loads((out / "checkpoints" / "state.json").read_text())["num_timesteps"] >= 3072


@pytest.mark.slow
def test_reset_log_std_on_resume_is_applied_and_recorded(tmp_path):
    out = tmp_path / "hs"
    train(TrainConfig(env="HumanoidStandup-v5", out=out, timesteps=2048, eval_episodes=1,
                      progress=False))
    card = train(TrainConfig(env="HumanoidStandup-v5", out=out, timesteps=2048, resume=True,
                             reset_log_std=-2.5, eval_episodes=1, progress=False))
    # no training step ran (the total was already reached): the reset value is what was saved
    assert card["log_std_resets"] == [{"at_timesteps": 2048, "log_std": -2.5}]
    from stable_baselines3 import PPO

    model = PPO.load(out / "model.zip", device="cpu")
    assert float(model.policy.log_std.max()) == pytest.approx(-2.5)


def test_reset_log_std_needs_a_gaussian_policy(tmp_path):
    out = tmp_path / "cp"
    train(TrainConfig(env="CartPole-v1", out=out, timesteps=256, eval_episodes=1,
                      progress=False))
    with pytest.raises(PPAError, match="--reset-log-std: the PPO policy has no log_std"):
        train(TrainConfig(env="CartPole-v1", out=out, resume=True, reset_log_std=-1.0,
                          progress=False))


def test_reset_log_std_needs_resume(tmp_path):
    with pytest.raises(PPAError, match="--reset-log-std only applies with --resume"):
        train(TrainConfig(env="CartPole-v1", out=tmp_path / "x", reset_log_std=-1.0,
                          progress=False))
