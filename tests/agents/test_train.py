"""``ppa train``: checkpoints, resume, model card."""

from __future__ import annotations

import json

import pytest

from core.agents.policy import load_policy
from core.agents.train import TrainConfig, train
from core.errors import PPAError


@pytest.mark.slow
def test_train_checkpoint_resume_and_card(tmp_path):
    out = tmp_path / "cp"
    cfg = TrainConfig(env="CartPole-v1", out=out, timesteps=2048, checkpoint_every=1024,
                      eval_episodes=3, progress=False)
    card = train(cfg)
    assert card["timesteps"] >= 2048 and card["evaluation"]["episodes"] == 3
    state = json.loads((out / "checkpoints" / "state.json").read_text())
    assert state["num_timesteps"] == card["timesteps"]
    # the last checkpoint is the final policy: kept once, as model.zip, and resumable from it
    assert state["checkpoint"] == "model.zip"
    assert not (out / "checkpoints" / "latest.zip").exists()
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


@pytest.mark.slow
def test_mid_run_checkpoint_has_the_flushed_log_and_curve(tmp_path, monkeypatch):
    """A long run can be watched: at each checkpoint the log and the curve PNG are on disk."""
    import core.agents.train as train_mod

    seen = []
    real_plot = train_mod.plot_training_curve

    def spy_plot(log_path, png, title):
        real_plot(log_path, png, title)
        rows = log_path.read_text().splitlines()
        seen.append((len(rows), png.stat().st_size, title))

    monkeypatch.setattr(train_mod, "plot_training_curve", spy_plot)
    out = tmp_path / "cp"
    train(TrainConfig(env="CartPole-v1", out=out, timesteps=2048, checkpoint_every=1024,
                      eval_episodes=1, progress=False))
    mid = [s for s in seen if "(training," in s[2]]
    assert mid and mid[0][2] == "CartPole-v1 — PPO (training, 1,024 steps)"
    assert mid[0][0] > 10 and mid[0][1] > 1000  # episodes of the first 1,024 steps, a real PNG


def test_trim_log_drops_episodes_after_the_checkpoint(tmp_path):
    from core.agents.train import trim_log

    log = tmp_path / "train_log.csv"
    log.write_text("timesteps,return,length,wall_s\n96,1.0,12,0.5\n128,2.0,9,0.7\n"
                   "136,3.0,8,0.8\n200,4.0,20,1.0\n")
    assert trim_log(log, 128) == 2
    assert log.read_text() == "timesteps,return,length,wall_s\n96,1.0,12,0.5\n128,2.0,9,0.7\n"
    assert trim_log(log, 128) == 0 and trim_log(tmp_path / "none.csv", 5) == 0
    assert not list(tmp_path.glob(".*tmp"))


def test_parallel_episodes_must_be_positive(tmp_path):
    with pytest.raises(PPAError, match="--parallel-episodes must be at least 1, got 0"):
        train(TrainConfig(env="CartPole-v1", out=tmp_path / "x", parallel_episodes=0,
                          progress=False))
    assert not (tmp_path / "x").exists()  # refused before anything is written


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


def _cnn_ppo(seed: int):
    import gymnasium as gym
    import numpy as np
    from stable_baselines3 import PPO
    from stable_baselines3.common.env_util import make_vec_env

    class Pixels(gym.Env):
        """A 4x36x36 uint8 image env (the smallest NatureCNN accepts), random content."""

        observation_space = gym.spaces.Box(0, 255, (4, 36, 36), np.uint8)
        action_space = gym.spaces.Discrete(3)

        def _obs(self):
            return self.np_random.integers(0, 256, (4, 36, 36), dtype=np.uint8)

        def reset(self, *, seed=None, options=None):
            super().reset(seed=seed)
            return self._obs(), {}

        def step(self, action):
            return self._obs(), float(action == 1), False, False, {}

    venv = make_vec_env(Pixels, n_envs=2, seed=seed)
    return PPO("CnnPolicy", venv, n_steps=16, batch_size=8, n_epochs=2, seed=seed,
               device="cpu", policy_kwargs=dict(features_extractor_kwargs=dict(features_dim=32)))


@pytest.mark.parametrize("degenerate", [False, True])
def test_channels_last_training_matches_contiguous_training(degenerate):
    """Same seed, one PPO update each: NHWC conv weights give the contiguous model's numbers."""
    import torch
    from stable_baselines3.common.utils import set_random_seed

    from core.agents.train import to_channels_last

    a, b = _cnn_ppo(0), _cnn_ppo(0)
    if degenerate:  # all-zero conv weights: the degenerate case for the layout change
        for m in (a, b):
            with torch.no_grad():
                for p in m.policy.features_extractor.parameters():
                    p.zero_()
    params_before = [id(p) for p in b.policy.parameters()]
    to_channels_last(b)
    assert [id(p) for p in b.policy.parameters()] == params_before  # optimizer still valid
    conv = b.policy.features_extractor.cnn[0].weight
    assert conv.is_contiguous(memory_format=torch.channels_last) and not conv.is_contiguous()
    for m in (a, b):  # same global RNG state for action sampling and minibatch order
        set_random_seed(0)
        m.learn(32)
    for (name, pa), pb in zip(a.policy.state_dict().items(), b.policy.state_dict().values()):
        torch.testing.assert_close(pa, pb, rtol=1e-4, atol=1e-5, msg=name)


def test_channels_last_leaves_an_mlp_policy_alone():
    from stable_baselines3 import PPO

    from core.agents.train import to_channels_last

    model = PPO("MlpPolicy", "CartPole-v1", n_steps=16, batch_size=16, device="cpu")
    before = {k: v.clone() for k, v in model.policy.state_dict().items()}
    to_channels_last(model)
    after = model.policy.state_dict()
    assert all(torch_equal(before[k], after[k]) for k in before)


def torch_equal(x, y) -> bool:
    return bool((x == y).all()) and x.stride() == y.stride()
