"""The numpy forward of MLP policies against its naive twin, the torch modules themselves."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch
from torch import nn

from core.agents.envs import NO_WRAPPERS
from core.agents.numpy_mlp import compile_mlp
from core.agents.policy import adapter_from_model, load_policy

POLICIES = Path(__file__).resolve().parents[2] / "assets" / "policies"
MLP_POLICIES = ["CartPole-v1", "Acrobot-v1", "LunarLander-v3", "BipedalWalker-v3",
                "HumanoidStandup-v5"]


def observations(adapter, kind: str, n: int = 16) -> np.ndarray:
    dim = adapter.observation_space.shape[0]
    rng = np.random.default_rng(0)
    if kind == "env":
        venv = adapter.make_vec_env(n_envs=4, seed=0, lean=True)
        try:
            obs = [venv.reset()]
            for _ in range(n // 4 - 1):
                obs.append(venv.step(adapter.act(obs[-1]))[0])
        finally:
            venv.close()
        return np.concatenate(obs)
    if kind == "random":
        return rng.normal(0, 3, (n, dim)).astype(np.float32)
    if kind == "zeros":
        return np.zeros((n, dim), np.float32)
    if kind == "huge":  # saturates every tanh
        return rng.choice([-1e4, 1e4], (n, dim)).astype(np.float32)
    if kind == "one":
        return rng.normal(size=(1, dim)).astype(np.float32)
    raise ValueError(kind)


@pytest.mark.parametrize("kind", ["env", "random", "zeros", "huge", "one"])
@pytest.mark.parametrize("name", MLP_POLICIES)
def test_numpy_forward_equals_torch_on_shipped_policies(name, kind):
    adapter = load_policy(POLICIES / name)
    assert adapter.numpy_mlp() is not None, f"{name} should take the numpy path"
    obs = observations(adapter, kind)
    z, out = adapter.forward(obs)
    z_ref, out_ref = adapter.forward_torch(obs)
    assert z.dtype == np.float32 and z.shape == z_ref.shape and out.shape == out_ref.shape
    np.testing.assert_allclose(z, z_ref, rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(out, out_ref, rtol=1e-5, atol=1e-4)
    if adapter.action_space.__class__.__name__ == "Discrete":
        gap = np.sort(out_ref, axis=1)[:, -1] - np.sort(out_ref, axis=1)[:, -2]
        clear = gap > 1e-4  # no near-tie: the argmax must be the same
        assert (out.argmax(1)[clear] == out_ref.argmax(1)[clear]).all()


@pytest.mark.parametrize("name", ["ALE-Pong-v5", "CarRacing-v3"])
def test_cnn_policies_stay_on_torch(name):
    assert load_policy(POLICIES / name).numpy_mlp() is None


@pytest.mark.parametrize("act", [nn.Tanh, nn.ReLU, nn.Identity])
@pytest.mark.parametrize("bias", [True, False])
def test_compile_mlp_matches_sequential(act, bias):
    torch.manual_seed(0)
    body = nn.Sequential(nn.Flatten(), nn.Linear(5, 7, bias=bias), act(), nn.Linear(7, 3), act())
    head = nn.Linear(3, 2, bias=bias)
    fast = compile_mlp(body, head)
    x = torch.randn(9, 5)
    with torch.no_grad():
        z_ref = body(x)
        out_ref = head(z_ref)
    z, out = fast(x.numpy())
    np.testing.assert_allclose(z, z_ref.numpy(), rtol=1e-6, atol=1e-6)
    np.testing.assert_allclose(out, out_ref.numpy(), rtol=1e-6, atol=1e-6)


def test_compile_mlp_refuses_other_layers():
    assert compile_mlp(nn.Sequential(nn.Linear(4, 4), nn.LayerNorm(4)), nn.Linear(4, 2)) is None
    assert compile_mlp(nn.Sequential(nn.Linear(4, 4)), nn.Sequential(nn.Linear(4, 2))) is None


def test_numpy_twin_follows_in_place_weight_updates():
    """An optimiser step changes the weights in place: the twin must not run stale ones."""
    import gymnasium as gym
    from stable_baselines3 import PPO

    model = PPO("MlpPolicy", gym.make("CartPole-v1"), n_steps=64, batch_size=32, seed=0,
                device="cpu")
    adapter = adapter_from_model(model, "CartPole-v1", NO_WRAPPERS, None, "ppo")
    obs = np.random.default_rng(1).normal(size=(8, 4)).astype(np.float32)
    before = adapter.forward(obs)[1].copy()
    with torch.no_grad():
        for p in model.policy.parameters():
            p.mul_(1.5)
    after, ref = adapter.forward(obs)[1], adapter.forward_torch(obs)[1]
    assert not np.allclose(before, after)
    np.testing.assert_allclose(after, ref, rtol=1e-5, atol=1e-5)


@pytest.mark.parametrize("algo", ["DQN", "SAC", "TD3", "A2C"])
def test_every_sb3_mlp_algorithm_takes_the_numpy_path(algo):
    import gymnasium as gym
    import stable_baselines3 as sb3

    env_id = "CartPole-v1" if algo in ("DQN", "A2C") else "Pendulum-v1"
    model = getattr(sb3, algo)("MlpPolicy", gym.make(env_id), seed=0, device="cpu")
    adapter = adapter_from_model(model, env_id, NO_WRAPPERS, None, algo.lower())
    assert adapter.numpy_mlp() is not None
    obs = np.random.default_rng(2).normal(size=(6, adapter.observation_space.shape[0]))
    obs = obs.astype(np.float32)
    z, out = adapter.forward(obs)
    z_ref, out_ref = adapter.forward_torch(obs)
    np.testing.assert_allclose(z, z_ref, rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(out, out_ref, rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(adapter.output_to_action(out), adapter.output_to_action(out_ref),
                               rtol=1e-5, atol=1e-5)


def test_collect_with_numpy_forward_equals_torch_forward():
    from core.data.dataset import collect

    adapter = load_policy(POLICIES / "LunarLander-v3")
    fast, _ = collect(adapter, 600, seed=3, n_envs=4, frames=False, progress=False)
    adapter.use_numpy = False
    slow, _ = collect(adapter, 600, seed=3, n_envs=4, frames=False, progress=False)
    assert (fast["labels"] == slow["labels"]).all() and (fast["episode"] == slow["episode"]).all()
    np.testing.assert_allclose(fast["latents"], slow["latents"], rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(fast["obs"], slow["obs"], rtol=1e-4, atol=1e-4)
