"""DAgger imitation (core/agents/dagger.py) and the privileged CarRacing teacher."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from core.agents.dagger import fit_student, mean_action
from core.agents.envs import make_env
from core.agents.teachers import CarRacingPursuit
from core.types import WrapperSpec


def _drive(teacher, seed: int, repeat: int) -> float:
    env = make_env("CarRacing-v3", WrapperSpec(action_repeat=repeat), fast_render=True)
    env.reset(seed=seed)
    teacher.reset()
    total, done = 0.0, False
    while not done:
        _, r, term, trunc, _ = env.step(teacher(env))
        total += r
        done = term or trunc
    env.close()
    return total


@pytest.mark.slow
def test_teacher_drives_the_standard_track():
    """The privileged teacher must be a good driver, or the student has nothing to learn."""
    returns = [_drive(CarRacingPursuit(), seed, repeat=4) for seed in (11, 12)]
    assert min(returns) > 800, returns


def test_teacher_action_in_bounds():
    env = make_env("CarRacing-v3", WrapperSpec(action_repeat=4), fast_render=True)
    env.reset(seed=3)
    t = CarRacingPursuit()
    for _ in range(30):
        a = t(env)
        assert env.action_space.contains(a), a
        env.step(a)


def _tiny_cnn_model():
    from stable_baselines3 import PPO
    from stable_baselines3.common.vec_env import DummyVecEnv, VecFrameStack

    from core.agents.envs import env_fns

    venv = VecFrameStack(DummyVecEnv(env_fns("CarRacing-v3", 1, WrapperSpec(
        action_repeat=4, grey_resize=64), fast_render=True)), 4)
    return PPO("CnnPolicy", venv, n_steps=16, batch_size=16, device="cpu", seed=0), venv


def test_mean_action_matches_deterministic_predict():
    model, venv = _tiny_cnn_model()
    obs = venv.reset()
    t = torch.as_tensor(obs).permute(0, 3, 1, 2).float()
    with torch.no_grad():
        mu = mean_action(model.policy, t).numpy()
    pred, _ = model.predict(obs, deterministic=True)
    low, high = venv.action_space.low, venv.action_space.high
    np.testing.assert_allclose(np.clip(mu, low, high), pred, atol=1e-6)


def test_fit_student_reduces_regression_error():
    model, venv = _tiny_cnn_model()
    rng = np.random.default_rng(0)
    x = rng.integers(0, 255, (64, 64, 64, 4), dtype=np.uint8)
    y = np.stack([x[:, :32].mean((1, 2, 3)) / 255 - 0.5, np.full(64, 0.7),
                  np.zeros(64)], 1).astype(np.float32)
    opt = torch.optim.Adam(model.policy.parameters(), lr=1e-3)
    first = fit_student(model.policy, x, y, 1, 16, opt, rng)
    last = fit_student(model.policy, x, y, 15, 16, opt, rng)
    assert last < 0.25 * first, (first, last)
