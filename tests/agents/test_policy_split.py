"""``W f_enc(s) + b`` equals each black box's own output (docs/method.md,
"Policy split")."""

from __future__ import annotations

import base64
import json
import pickle
import zipfile
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
import torch
from stable_baselines3 import A2C, DQN, PPO, SAC, TD3
from stable_baselines3.common.vec_env import DummyVecEnv, VecNormalize

from core.agents.policy import load_policy
from core.errors import PolicyError
from core.types import WrapperSpec

TOL = 1e-5


def _obs_batch(env_id: str, n: int = 16, seed: int = 0, **wrap) -> np.ndarray:
    from core.agents.envs import make_vec_env

    venv = make_vec_env(env_id, 1, WrapperSpec(**wrap), seed=seed)
    obs = [venv.reset()[0]]
    rng = np.random.default_rng(seed)
    for _ in range(n - 1):
        a = np.array([venv.action_space.sample()])
        o, _, _, _ = venv.step(a)
        obs.append(o[0])
    venv.close()
    out = np.stack(obs)
    if out.dtype != np.uint8:
        out = out + rng.normal(0, 0.1, out.shape).astype(out.dtype)  # off-trajectory points too
    return out


def _expected(model, adapter, obs: np.ndarray, squash: bool) -> np.ndarray:  # noqa: ARG001
    """The policy's own output, computed through SB3's public forward path."""
    policy = model.policy
    t = policy.obs_to_tensor(obs)[0]
    with torch.no_grad():
        if isinstance(model, PPO | A2C):
            dist = policy.get_distribution(t).distribution
            if isinstance(dist, torch.distributions.Categorical):
                return torch.log_softmax(dist.logits, dim=1).numpy()
            return dist.mean.numpy()
        if isinstance(model, DQN):
            return policy.q_net(t).numpy()
        if isinstance(model, SAC):
            return policy.actor(t, deterministic=True).numpy()  # tanh of the mean
        return policy.actor(t).numpy()  # TD3: already tanh-ed


CASES = [
    ("ppo-mlp-discrete", PPO, "MlpPolicy", "CartPole-v1", {}),
    ("ppo-mlp-box", PPO, "MlpPolicy", "Pendulum-v1", {}),
    ("a2c-mlp-discrete", A2C, "MlpPolicy", "Acrobot-v1", {}),
    ("a2c-mlp-box", A2C, "MlpPolicy", "MountainCarContinuous-v0", {}),
    ("dqn-mlp", DQN, "MlpPolicy", "CartPole-v1", {}),
    ("sac-mlp", SAC, "MlpPolicy", "Pendulum-v1", {}),
    ("td3-mlp", TD3, "MlpPolicy", "Pendulum-v1", {}),
    ("ppo-cnn-box", PPO, "CnnPolicy", "CarRacing-v3", {"grey_resize": 64}),
]


def _log_softmax(x: np.ndarray) -> np.ndarray:
    m = x.max(1, keepdims=True)
    return x - m - np.log(np.exp(x - m).sum(1, keepdims=True))


def _check_split(adapter, obs: np.ndarray) -> None:
    model = adapter.model
    W, b = adapter.head()
    z = adapter.encode(obs)
    out = z @ W.T + b
    if isinstance(model, PPO | A2C) and isinstance(adapter.action_space, gym.spaces.Discrete):
        out = _log_softmax(out)  # SB3's Categorical stores normalised logits
    if isinstance(model, SAC | TD3):
        out = np.tanh(out)
    assert z.shape == (len(obs), adapter.latent_dim)
    np.testing.assert_allclose(out, _expected(model, adapter, obs, False), atol=TOL, rtol=0)
    np.testing.assert_allclose(adapter.forward(obs)[1], z @ W.T + b, atol=TOL, rtol=0)
    _check_action(adapter, obs, obs)


def _check_action(adapter, obs: np.ndarray, model_obs: np.ndarray) -> None:
    """The played action is the policy's own: SB3's deterministic ``predict``."""
    own = adapter.model.predict(model_obs, deterministic=True)[0]
    played = np.asarray(adapter.act(obs))
    replayed = np.asarray(adapter.output_to_action(adapter.forward(obs)[1]))
    for a in (played, replayed):
        np.testing.assert_allclose(a.reshape(own.shape).astype(np.float64), own, atol=TOL, rtol=0)


@pytest.mark.parametrize("name,cls,policy,env_id,wrap", CASES, ids=[c[0] for c in CASES])
def test_head_reproduces_policy_output(tmp_path, name, cls, policy, env_id, wrap):
    from core.agents.envs import make_vec_env

    venv = make_vec_env(env_id, 1, WrapperSpec(**wrap))
    extra = {"buffer_size": 1000} if cls in (DQN, SAC, TD3) else {}
    model = cls(policy, venv, seed=1, device="cpu", **extra)
    model.save(tmp_path / "model.zip")
    (tmp_path / "model_card.json").write_text(json.dumps({"env_id": env_id, "wrappers": wrap}))
    adapter = load_policy(tmp_path)  # through the file, as a user would
    assert adapter.algo == cls.__name__.lower()
    _check_split(adapter, _obs_batch(env_id, **wrap))


def test_dqn_cnn_policy():
    from core.agents.envs import GreyResize
    from core.agents.policy import adapter_from_model

    venv = DummyVecEnv([lambda: GreyResize(gym.make("CarRacing-v3", continuous=False), 64)])
    model = DQN("CnnPolicy", venv, seed=1, device="cpu", buffer_size=1000)
    adapter = adapter_from_model(model, "CarRacing-v3", WrapperSpec(grey_resize=64), None, "dqn")
    obs = [venv.reset()[0]]
    for a in (3, 3, 1, 2, 3, 0, 3, 3):
        obs.append(venv.step(np.array([a]))[0][0])
    _check_split(adapter, np.stack(obs))


def test_vecnormalize_statistics_are_applied(tmp_path):
    venv = VecNormalize(DummyVecEnv([lambda: gym.make("Pendulum-v1")]))
    venv.seed(0)
    venv.reset()
    for _ in range(200):
        venv.step(np.array([venv.action_space.sample()]))
    model = PPO("MlpPolicy", venv, seed=0, device="cpu")
    model.save(tmp_path / "model.zip")
    venv.save(str(tmp_path / "vecnormalize.pkl"))
    (tmp_path / "model_card.json").write_text(json.dumps({"env_id": "Pendulum-v1"}))
    adapter = load_policy(tmp_path)
    assert adapter.normalizer is not None
    raw = _obs_batch("Pendulum-v1")
    normed = venv.normalize_obs(raw)
    with torch.no_grad():
        ref = model.policy.get_distribution(model.policy.obs_to_tensor(normed)[0]).distribution.mean.numpy()
    W, b = adapter.head()
    np.testing.assert_allclose(adapter.encode(raw) @ W.T + b, ref, atol=TOL, rtol=0)
    _check_action(adapter, raw, normed)
    # without the statistics the output would differ: the test can fail
    with torch.no_grad():
        unnormed = model.policy.get_distribution(model.policy.obs_to_tensor(raw)[0]).distribution.mean.numpy()
    assert np.abs(unnormed - ref).max() > 1e-3


def test_plain_torch_module(tmp_path):
    torch.manual_seed(0)
    net = torch.nn.Sequential(torch.nn.Linear(4, 32), torch.nn.Tanh(), torch.nn.Linear(32, 16),
                              torch.nn.ReLU(), torch.nn.Linear(16, 2))
    torch.save(net, tmp_path / "net.pt")
    with pytest.raises(PolicyError, match="pass --env"):
        load_policy(tmp_path / "net.pt")
    adapter = load_policy(tmp_path / "net.pt", env_id="CartPole-v1")
    obs = _obs_batch("CartPole-v1")
    t = torch.as_tensor(obs, dtype=torch.float32)
    with torch.no_grad():
        z_ref = net[:4](t).numpy()
        out_ref = net(t).numpy()
    W, b = adapter.head()
    z = adapter.encode(obs)
    np.testing.assert_allclose(z, z_ref, atol=TOL, rtol=0)
    np.testing.assert_allclose(z @ W.T + b, out_ref, atol=TOL, rtol=0)
    assert adapter.act(obs).tolist() == out_ref.argmax(1).tolist()
    assert adapter.split.transform.kind == "identity"


def _make_zoo_agent(root: Path, old_gym_pickles: bool) -> Path:
    """An rl-baselines3-zoo style folder: ppo/LunarLander-v2_1/LunarLander-v2.zip + LunarLander-v2/."""
    venv = VecNormalize(DummyVecEnv([lambda: gym.make("LunarLander-v3")]))
    venv.reset()
    model = PPO("MlpPolicy", venv, seed=0, device="cpu")
    run = root / "ppo" / "LunarLander-v2_1"
    (run / "LunarLander-v2").mkdir(parents=True)
    zpath = run / "LunarLander-v2.zip"
    model.save(zpath)
    venv.save(str(run / "LunarLander-v2" / "vecnormalize.pkl"))
    (run / "LunarLander-v2" / "config.yml").write_text(
        "!!python/object/apply:collections.OrderedDict\n- - - n_envs\n    - 16\n  - - normalize\n    - true\n"
    )
    if old_gym_pickles:  # re-serialise the spaces as an old zoo release pickled them: module gym
        with zipfile.ZipFile(zpath) as zf:
            members = {n: zf.read(n) for n in zf.namelist()}
        data = json.loads(members["data"])
        for key in ("observation_space", "action_space"):
            space = getattr(model, key)
            raw = pickle.dumps(space, protocol=2).replace(b"gymnasium.spaces", b"gym.spaces")
            assert b"gym.spaces" in raw
            data[key][":serialized:"] = base64.b64encode(raw).decode()
        members["data"] = json.dumps(data).encode()
        with zipfile.ZipFile(zpath, "w") as zf:
            for n, blob in members.items():
                zf.writestr(n, blob)
    return run


@pytest.mark.parametrize("old_gym", [False, True], ids=["gymnasium-pickles", "old-gym-pickles"])
def test_zoo_agent_with_older_env_version(tmp_path, old_gym):
    run = _make_zoo_agent(tmp_path, old_gym)
    with pytest.warns(UserWarning, match="LunarLander-v2.*LunarLander-v3"):
        adapter = load_policy(run)
    assert adapter.env_id == "LunarLander-v3"
    assert adapter.normalizer is not None
    assert isinstance(adapter.observation_space, gym.spaces.Box)
    venv = adapter.make_vec_env(1, seed=0)
    obs = venv.reset()
    assert adapter.act(obs).shape == (1,)
    # the .zip itself (not its folder) loads too
    with pytest.warns(UserWarning):
        assert load_policy(run / "LunarLander-v2.zip").latent_dim == 64


def test_spaces_mismatch_is_refused():
    adapter = load_policy("assets/policies/CartPole-v1", env_id="Acrobot-v1")
    with pytest.raises(PolicyError, match=r"expects observations of shape \(4,\) but env 'Acrobot-v1' gives \(6,\)"):
        adapter.make_vec_env(1)


def test_not_a_policy_file(tmp_path):
    bad = tmp_path / "model.zip"
    bad.write_bytes(b"not a zip")
    with pytest.raises(PolicyError, match="is not a Stable-Baselines3 zip"):
        load_policy(bad)
    with pytest.raises(PolicyError, match="does not exist"):
        load_policy(tmp_path / "nothing.zip")
