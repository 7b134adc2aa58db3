"""Bring your own agent (issue #15): every shape's recorded action is the module's own, the
whole pipeline reruns from the manifest alone, and each misfit is one line before any step."""

from __future__ import annotations

import json
import pickle
import subprocess
import sys
import textwrap
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
import torch
from stable_baselines3 import PPO
from stable_baselines3.common.vec_env import DummyVecEnv, VecNormalize
from torch import nn

from core.agents.policy import load_policy
from core.agents.transforms import PostHead, identify
from core.bench.config import EvaluateConfig
from core.bench.evaluation import evaluate
from core.data.dataset import CollectConfig, collect_run, load_dataset
from core.discovery.config import DiscoverConfig
from core.discovery.run import discover_run
from core.errors import PolicyError
from core.info import describe
from core.pwnet.config import PWNetRunConfig
from core.pwnet.run import run_pwnet

ROOT = Path(__file__).resolve().parents[2]
STEPS = 1000
TOL = 1e-6



# -- the shapes --------------------------------------------------------------------------------

class TD3Actor(nn.Module):
    """A TD3-style actor: ``max_action * tanh(l3(relu(l2(relu(l1(s))))))``."""

    def __init__(self, obs_dim: int = 3, act_dim: int = 1, max_action: float = 2.0):
        super().__init__()
        self.l1, self.l2, self.l3 = nn.Linear(obs_dim, 64), nn.Linear(64, 64), nn.Linear(64, act_dim)
        self.max_action = max_action

    def forward(self, s: torch.Tensor) -> torch.Tensor:
        return self.max_action * torch.tanh(self.l3(torch.relu(self.l2(torch.relu(self.l1(s))))))


class SACActor(nn.Module):
    """A SAC-style actor: mean and log-std heads; the deterministic action squashes the mean
    onto the bounds, ``low + (tanh(mu) + 1) (high - low) / 2``."""

    def __init__(self, low: float = -2.0, high: float = 2.0):
        super().__init__()
        self.latent = nn.Sequential(nn.Linear(3, 64), nn.ReLU(), nn.Linear(64, 64), nn.ReLU())
        self.mu, self.log_std = nn.Linear(64, 1), nn.Linear(64, 1)
        self.low, self.high = low, high

    def forward(self, s: torch.Tensor) -> torch.Tensor:
        h = self.latent(s)
        self.log_std(h)  # the stochastic part, unused by the deterministic action
        return self.low + 0.5 * (torch.tanh(self.mu(h)) + 1.0) * (self.high - self.low)


class DuelingQ(nn.Module):
    """A dueling Q-network, ``Q = V + A - mean(A)``; the value head registered last."""

    def __init__(self, obs_dim: int = 4, n: int = 2):
        super().__init__()
        self.body = nn.Sequential(nn.Linear(obs_dim, 64), nn.ReLU(), nn.Linear(64, 64), nn.ReLU())
        self.advantage, self.value = nn.Linear(64, n), nn.Linear(64, 1)

    def forward(self, s: torch.Tensor) -> torch.Tensor:
        h = self.body(s)
        a = self.advantage(h)
        return self.value(h) + a - a.mean(dim=1, keepdim=True)


def _batchnorm_net() -> nn.Module:
    torch.manual_seed(3)
    net = nn.Sequential(nn.Linear(4, 32), nn.BatchNorm1d(32), nn.ReLU(), nn.Linear(32, 2))
    net.train()
    with torch.no_grad():  # running statistics that differ from the initial ones
        for _ in range(20):
            net(torch.randn(64, 4) * torch.tensor([1.0, 2.0, 0.2, 2.0]) + 0.3)
    return net


def _batchnorm_train_net() -> nn.Module:
    """BatchNorm1d over 4 channels of 8: a single state has statistics of its own."""
    torch.manual_seed(4)
    return nn.Sequential(nn.Linear(4, 32), nn.Unflatten(1, (4, 8)), nn.BatchNorm1d(4), nn.ReLU(),
                         nn.Flatten(), nn.Linear(32, 2))


FACTORY = '''
import numpy as np
import torch
from torch import nn

from core.types import AgentSpec


class Dueling(nn.Module):
    def __init__(self):
        super().__init__()
        self.body = nn.Sequential(nn.Linear(8, 64), nn.ReLU())
        self.advantage, self.value = nn.Linear(64, 2), nn.Linear(64, 1)

    def forward(self, x):
        h = self.body(x)
        a = self.advantage(h)
        return self.value(h) + a - a.mean(dim=1, keepdim=True)


SCALE = np.array([1.0, 0.5, 5.0, 0.5], np.float32)


def preprocess(obs):
    """Its own features: scaled observations and their squares."""
    x = np.asarray(obs, np.float32) * SCALE
    return torch.as_tensor(np.concatenate([x, x * x], axis=1))


def make():
    torch.manual_seed(SEED)
    return AgentSpec(module=Dueling(), env_id="CartPole-v1", preprocess=preprocess,
                     head="advantage")
'''


def _zoo_pendulum(root: Path) -> Path:
    """A zoo folder ppo/Pendulum-v1_1 whose vecnormalize.pkl names old-gym spaces."""
    venv = VecNormalize(DummyVecEnv([lambda: gym.make("Pendulum-v1")]))
    venv.seed(0)
    venv.reset()
    for _ in range(300):
        venv.step(np.array([venv.action_space.sample()]))
    model = PPO("MlpPolicy", venv, seed=0, device="cpu")
    run = root / "ppo" / "Pendulum-v1_1"
    (run / "Pendulum-v1").mkdir(parents=True)
    model.save(run / "Pendulum-v1.zip")
    state = venv.__getstate__()
    raw = pickle.dumps(venv, protocol=2).replace(b"gymnasium.spaces", b"gym.spaces")
    assert b"gym.spaces" in raw and state
    (run / "Pendulum-v1" / "vecnormalize.pkl").write_bytes(raw)
    with pytest.raises(ModuleNotFoundError, match="gym"):  # the bug: a plain pickle.load fails
        pickle.loads(raw)
    return run


def _save(tmp: Path, obj, name: str) -> Path:
    path = tmp / name
    torch.save(obj, path)
    return path


def _own_actions_module(module: nn.Module, obs: np.ndarray, space: gym.Space,
                        preprocess=None, per_state: bool = False) -> np.ndarray:
    """The module's own action, computed here without ppa: argmax, or clipped to the bounds."""
    x = preprocess(obs) if preprocess else torch.as_tensor(obs, dtype=torch.float32)
    with torch.no_grad():
        y = (torch.cat([module(x[i:i + 1]) for i in range(len(x))]) if per_state
             else module(x)).numpy()
    if isinstance(space, gym.spaces.Discrete):
        return y.argmax(1)[:, None].astype(np.float32)
    return np.clip(y, space.low, space.high)


def _varied_seed(make_net, env_id: str, preprocess=None) -> int:
    """The first torch seed whose ``make_net()`` acts in two classes on its own rollout (the
    stages after collect refuse a one-class dataset)."""
    from .test_zoo import acts_varied

    space = gym.make(env_id).action_space
    for seed in range(40):
        torch.manual_seed(seed)
        net = make_net().eval()
        if acts_varied(lambda o, net=net: _own_actions_module(net, o, space, preprocess)[:, 0]
                       if isinstance(space, gym.spaces.Discrete)
                       else _own_actions_module(net, o, space, preprocess), env_id):
            return seed
    raise AssertionError(f"no seed gives a {env_id} agent that acts in two classes")


def _shape(name: str, tmp: Path) -> tuple[dict, callable]:
    """``(collect kwargs, own(obs, space) -> the agent's own actions)`` for one shape."""
    if name == "td3-tanh-bound":
        torch.manual_seed(0)
        net = TD3Actor()
        return ({"policy": _save(tmp, net, "td3.pt"), "env": "Pendulum-v1"},
                lambda o, s: _own_actions_module(net.eval(), o, s))
    if name == "sac-squashed":
        torch.manual_seed(1)
        net = SACActor()
        path = _save(tmp, {"module": net, "env_id": "Pendulum-v1"}, "sac.pt")
        return {"policy": path, "head": "mu"}, lambda o, s: _own_actions_module(net.eval(), o, s)
    if name == "dueling-q":
        torch.manual_seed(_varied_seed(DuelingQ, "CartPole-v1"))
        net = DuelingQ()
        return ({"policy": _save(tmp, net, "dueling.pt"), "env": "CartPole-v1", "head": "advantage"},
                lambda o, s: _own_actions_module(net.eval(), o, s))
    if name == "batchnorm":
        net = _batchnorm_net()
        return ({"policy": _save(tmp, net, "bn.pt"), "env": "CartPole-v1"},
                lambda o, s: _own_actions_module(net.eval(), o, s))
    if name == "batchnorm-train":
        net = _batchnorm_train_net()
        path = _save(tmp, net, "bn_train.pt")

        def own(o, s):
            net.train()
            return _own_actions_module(net, o, s, per_state=True)

        return {"policy": path, "env": "CartPole-v1", "batchnorm_train": True}, own
    if name == "torchscript":
        def actor() -> nn.Module:
            return nn.Sequential(nn.Linear(3, 32), nn.Tanh(), nn.Linear(32, 1), nn.Tanh())

        torch.manual_seed(_varied_seed(actor, "Pendulum-v1"))
        net = torch.jit.script(actor())
        path = tmp / "actor.ts"
        torch.jit.save(net, str(path))
        return {"policy": path, "env": "Pendulum-v1"}, lambda o, s: _own_actions_module(
            net, o, s)
    if name == "factory-preprocess":
        ns: dict = {}
        exec(FACTORY.replace("SEED", "0"), ns)  # the factory's own classes, to pick its seed
        seed = _varied_seed(ns["Dueling"], "CartPole-v1", ns["preprocess"])
        (tmp / "agent.py").write_text(FACTORY.replace("SEED", str(seed)))
        spec = f"{tmp / 'agent.py'}:make"
        from core.agents.factory import load_factory

        agent = load_factory(spec)
        return {"policy": spec}, lambda o, s: _own_actions_module(agent.module.eval(), o, s,
                                                                    agent.preprocess)
    if name == "zoo-old-gym-vecnormalize":
        run = _zoo_pendulum(tmp)
        adapter = load_policy(run)
        model = adapter.model

        def own(o, s):
            normed = adapter.normalizer(o)
            return model.predict(normed, deterministic=True)[0].reshape(len(o), -1)

        return {"policy": run}, own
    raise ValueError(name)


SHAPES = ["td3-tanh-bound", "sac-squashed", "dueling-q", "batchnorm", "batchnorm-train",
          "torchscript", "factory-preprocess", "zoo-old-gym-vecnormalize"]
KINDS = {"td3-tanh-bound": "tanh", "sac-squashed": "tanh", "dueling-q": "shift",
         "batchnorm": "identity", "batchnorm-train": "identity", "torchscript": "tanh",
         "factory-preprocess": "shift", "zoo-old-gym-vecnormalize": "identity"}


@pytest.mark.slow
@pytest.mark.parametrize("name", SHAPES)
def test_each_shape_plays_its_own_action_end_to_end(tmp_path, name):
    kw, own = _shape(name, tmp_path)
    run = tmp_path / "run"
    collect_run(CollectConfig(out=run, steps=STEPS, seed=0, n_envs=4, frames=False,
                              progress=False, **kw))
    ds = load_dataset(run)
    m = ds.manifest["policy"]
    assert m["transform"]["kind"] == KINDS[name]
    space = load_policy(kw["policy"], kw.get("env"), kw.get("head"),
                        kw.get("batchnorm_train")).action_space
    # recorded action == the module's own action on the 1,000 recorded states
    assert len(ds) == STEPS
    np.testing.assert_allclose(ds.actions, own(ds.obs, space), atol=TOL, rtol=0)
    # ... and the recorded transform maps the head output to it (what evaluation replays)
    adapter = load_policy(kw["policy"], kw.get("env"), kw.get("head"), kw.get("batchnorm_train"))
    played = np.asarray(adapter.output_to_action(ds.outputs), np.float32).reshape(STEPS, -1)
    np.testing.assert_allclose(played, ds.actions, atol=TOL, rtol=0)
    W, b = adapter.head()
    np.testing.assert_allclose(ds.latents @ W.T + b, ds.outputs, atol=1e-4, rtol=1e-5)
    # no flag beyond collect's: the env, head and BatchNorm mode come from the manifest
    discover_run(DiscoverConfig(run=run, epochs=1, n_anchors=8, viewer_patches=4, progress=False))
    run_pwnet(PWNetRunConfig(run=run, prototypes="ppa", epochs=1))
    res = evaluate(EvaluateConfig(run=run, method="blackbox", trainings=1, episodes=2,
                                  progress=False))
    assert res["env_id"] == ds.env_id and len(res["trainings"][0]["returns"]) == 2
    res = evaluate(EvaluateConfig(run=run, method="ppa", trainings=1, episodes=2, epochs=1,
                                  progress=False))
    assert np.isfinite(res["reward"]["mean"])
    text = describe(run)
    assert f"action   {KINDS[name]}" in text


def test_blackbox_return_equals_the_modules_own_loop(tmp_path):
    """ppa's black-box return for a plain .pt actor is the module's own seeded loop's."""
    torch.manual_seed(0)
    net = TD3Actor().eval()
    path = _save(tmp_path, net, "td3.pt")
    run = tmp_path / "run"
    collect_run(CollectConfig(policy=path, out=run, env="Pendulum-v1", steps=200, n_envs=2,
                              frames=False, progress=False))
    res = evaluate(EvaluateConfig(run=run, method="blackbox", trainings=1, episodes=3,
                                  parallel_episodes=1, episode_seed=500, progress=False))
    own = []
    for i in range(3):
        env = gym.make("Pendulum-v1")
        obs, _ = env.reset(seed=500 + i)
        total, done = 0.0, False
        while not done:
            with torch.no_grad():
                a = net(torch.as_tensor(obs[None], dtype=torch.float32)).numpy()[0]
            obs, r, term, trunc, _ = env.step(a)
            total, done = total + float(r), term or trunc
        own.append(total)
    assert res["trainings"][0]["returns"] == pytest.approx(own, abs=1e-4)


def test_identify_finds_each_transform():
    rng = np.random.default_rng(0)
    out = rng.normal(0, 2, (300, 3)).astype(np.float32)
    box = gym.spaces.Box(-2, 2, (3,), np.float32)
    disc = gym.spaces.Discrete(3)
    assert identify(out, out, box).kind == "identity"
    t = identify(out, 2 * np.tanh(out), box)
    assert t.kind == "tanh" and np.allclose(t.scale, 2) and np.allclose(t.offset, 0)
    t = identify(out, 0.5 + 3 * (1 / (1 + np.exp(-out))), box)
    assert t.kind == "sigmoid" and np.allclose(t.scale, 3) and np.allclose(t.offset, 0.5)
    assert identify(out, np.clip(out, -1, 1), box).kind == "clamp"
    sm = np.exp(out) / np.exp(out).sum(1, keepdims=True)
    assert identify(out, sm, disc).kind == "softmax"
    assert identify(out, np.log(sm), disc).kind == "log_softmax"
    assert identify(out, out + rng.normal(size=(300, 1)), disc).kind == "shift"
    assert identify(out, out ** 3, disc).kind == "argmax"
    assert identify(out, np.sin(out), box) is None
    rt = PostHead.from_dict(json.loads(json.dumps(t.to_dict())))
    assert rt == t


def test_sb3_policies_record_their_transform():
    assert load_policy(ROOT / "assets/policies/CartPole-v1").split.transform.kind == "log_softmax"
    bw = load_policy(ROOT / "assets/policies/BipedalWalker-v3").split.transform
    assert bw.kind == "identity"


# -- one test per mismatch ---------------------------------------------------------------------

def test_value_head_taken_as_head_is_refused(tmp_path):
    path = _save(tmp_path, DuelingQ(), "dueling.pt")
    with pytest.raises(PolicyError, match=r"head value outputs 1 value, but CartPole-v1 acts in "
                                          r"Discrete\(2\), which needs 2; name the head with --head "
                                          r"LAYER \(Linear layers: .*advantage \(2\), value \(1\)\)"):
        load_policy(path, "CartPole-v1")


def test_observation_shape_mismatch_is_one_line_exit_2(tmp_path):
    path = _save(tmp_path, nn.Sequential(nn.Linear(8, 16), nn.ReLU(), nn.Linear(16, 2)), "net.pt")
    with pytest.raises(PolicyError, match=r"does not take CartPole-v1's observations of shape "
                                          r"\(4,\): RuntimeError: mat1 and mat2"):
        load_policy(path, "CartPole-v1")
    proc = subprocess.run([sys.executable, "-m", "ppa_viewer.cli", "collect", "--policy", str(path),
                           "--env", "CartPole-v1", "--out", str(tmp_path / "run"), "--steps", "10"],
                          capture_output=True, text=True, cwd=ROOT, timeout=120,
                          env={**__import__("os").environ, "OMP_NUM_THREADS": "1"})
    assert proc.returncode == 2
    lines = [ln for ln in proc.stderr.splitlines() if ln.strip() and "Warning" not in ln
             and not ln.startswith(" ")]
    assert lines[-1].startswith("ppa collect: error: ") and "observations of shape (4,)" in lines[-1]
    assert "Traceback" not in proc.stderr
    assert not (tmp_path / "run").exists()


def test_head_size_mismatch_through_the_cli(tmp_path):
    path = _save(tmp_path, nn.Sequential(nn.Linear(4, 16), nn.ReLU(), nn.Linear(16, 3)), "net.pt")
    proc = subprocess.run([sys.executable, "-m", "ppa_viewer.cli", "info", str(path), "--env",
                           "CartPole-v1"], capture_output=True, text=True, cwd=ROOT, timeout=120)
    assert proc.returncode == 2 and "Traceback" not in proc.stderr
    assert "head 2 outputs 3 values, but CartPole-v1 acts in Discrete(2), which needs 2" in proc.stderr


def test_unknown_transform_is_refused(tmp_path):
    path = _save(tmp_path, {"module": SACActor(), "env_id": "Pendulum-v1"}, "sac.pt")
    with pytest.raises(PolicyError, match="cannot tell how the module maps its head log_std to its "
                                          "output .*name another head with --head"):
        load_policy(path)  # the last Linear is the log-std head


def test_named_transform_that_does_not_fit_is_refused(tmp_path):
    path = _save(tmp_path, {"module": TD3Actor(), "env_id": "Pendulum-v1", "transform": "sigmoid"},
                 "td3.pt")
    with pytest.raises(PolicyError, match="the named post-head transform sigmoid .*does not "
                                          "reproduce the module's output"):
        load_policy(path)


def test_head_that_is_not_a_linear_is_refused(tmp_path):
    path = _save(tmp_path, DuelingQ(), "dueling.pt")
    with pytest.raises(PolicyError, match="--head body.1 is a ReLU, not an nn.Linear"):
        load_policy(path, "CartPole-v1", head="body.1")
    with pytest.raises(PolicyError, match="--head nope is not a layer of the module"):
        load_policy(path, "CartPole-v1", head="nope")


def test_batchnorm_train_without_batchnorm_is_refused(tmp_path):
    path = _save(tmp_path, DuelingQ(), "dueling.pt")
    with pytest.raises(PolicyError, match="--batchnorm-train given, but the module has no BatchNorm"):
        load_policy(path, "CartPole-v1", head="advantage", batchnorm_train=True)


def test_head_flag_on_an_sb3_agent_is_refused():
    with pytest.raises(PolicyError, match="--head, --batchnorm-train and --output-index apply to plain torch"):
        load_policy(ROOT / "assets/policies/CartPole-v1", head="action_net")


def test_torchscript_that_is_not_sequential_is_refused(tmp_path):
    path = tmp_path / "q.ts"
    torch.jit.save(torch.jit.script(DuelingQ()), str(path))
    with pytest.raises(PolicyError, match="TorchScript module only when it is a"):
        load_policy(path, "CartPole-v1", head="advantage")


def test_factory_errors_are_one_line(tmp_path):
    bad = tmp_path / "bad.py"
    bad.write_text(textwrap.dedent("""
        def make():
            return 42
        def boom():
            raise ValueError("no weights here")
    """))
    with pytest.raises(PolicyError, match="returned a int; it must return a core.types.AgentSpec"):
        load_policy(f"{bad}:make")
    with pytest.raises(PolicyError, match="failed: ValueError: no weights here"):
        load_policy(f"{bad}:boom")
    with pytest.raises(PolicyError, match="has no function 'nothing'"):
        load_policy(f"{bad}:nothing")
    with pytest.raises(PolicyError, match="does not exist"):
        load_policy(f"{tmp_path / 'missing.py'}:make")


def test_plain_module_run_reloads_without_env(tmp_path):
    """Issue #15.2: a run of a .pt played with --env reloads from its manifest alone."""
    from core.pwnet.task import load_run_policy

    path = _save(tmp_path, nn.Sequential(nn.Linear(4, 16), nn.Tanh(), nn.Linear(16, 2)), "net.pt")
    run = tmp_path / "run"
    collect_run(CollectConfig(policy=path, out=run, env="CartPole-v1", steps=40, n_envs=2,
                              frames=False, progress=False))
    ds = load_dataset(run)
    adapter = load_run_policy(ds)
    assert adapter.env_id == "CartPole-v1" and ds.manifest["policy"]["transform"] == {
        "kind": "identity"}
