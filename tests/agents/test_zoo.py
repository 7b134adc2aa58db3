"""Bring your own agent, the rest of the zoo (issue #26): sb3-contrib algorithms, gSDE actors,
old env versions, tuple outputs. Each supported agent's recorded action is its own
deterministic ``predict`` on 1,000 states, and collect -> discover -> pwnet needs no flag."""

from __future__ import annotations

import json
import zipfile
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
import sb3_contrib
import stable_baselines3 as sb3
import torch
from torch import nn

from core.agents.policy import RECURRENT, SUPPORTED, adapter_from_model, load_policy
from core.data.dataset import CollectConfig, collect_run, load_dataset
from core.discovery.config import DiscoverConfig
from core.discovery.run import discover_run
from core.errors import PolicyError
from core.pwnet.config import PWNetRunConfig
from core.pwnet.run import run_pwnet

STEPS = 1000
TOL = 1e-5


def _own_actions(model, obs: np.ndarray) -> np.ndarray:
    """The agent's own deterministic action, through SB3's ``predict`` (no ppa code)."""
    act = model.predict(obs, deterministic=True)[0]
    return np.asarray(act, np.float64).reshape(len(obs), -1)


def collect_checked(tmp: Path, policy, model, **kw) -> Path:
    """Collect 1,000 steps of ``policy`` and check each recorded action is ``model``'s own."""
    run = tmp / "run"
    collect_run(CollectConfig(policy=policy, out=run, steps=STEPS, seed=0, n_envs=4, frames=False,
                              progress=False, **kw))
    ds = load_dataset(run)
    assert len(ds) == STEPS and ds.obs is not None
    err = np.abs(ds.actions.astype(np.float64) - _own_actions(model, ds.obs)).max()
    assert err <= TOL, err
    return run


def discover_and_pwnet(run: Path) -> None:
    """The pipeline after collect, with no flag beyond the run (1 epoch each)."""
    discover_run(DiscoverConfig(run=run, epochs=1, n_anchors=8, viewer_patches=4, progress=False))
    run_pwnet(PWNetRunConfig(run=run, prototypes="ppa", epochs=1))
    assert (run / "discovery" / "config.json").exists()
    assert any((run / "pwnet" / "ppa").iterdir())


# -- sb3-contrib -------------------------------------------------------------------------------

CONTRIB = [  # (id, class, policy, env, kwargs, recorded algo, transform kind)
    ("qrdqn", sb3_contrib.QRDQN, "MlpPolicy", "CartPole-v1", {"buffer_size": 1000}, "qrdqn",
     "quantile_mean"),
    ("tqc", sb3_contrib.TQC, "MlpPolicy", "Pendulum-v1", {"buffer_size": 1000}, "tqc",
     "sb3_squash"),
    ("trpo", sb3_contrib.TRPO, "MlpPolicy", "CartPole-v1", {}, "trpo", "log_softmax"),
    ("maskable-ppo", sb3_contrib.MaskablePPO, "MlpPolicy", "Acrobot-v1", {}, "maskableppo",
     "log_softmax"),
    ("ars", sb3_contrib.ARS, "MlpPolicy", "Pendulum-v1", {}, "ars", "sb3_squash"),
    ("ars-linear", sb3_contrib.ARS, "LinearPolicy", "CartPole-v1", {}, "ars", "identity"),
    ("crossq", sb3_contrib.CrossQ, "MlpPolicy", "Pendulum-v1", {"buffer_size": 1000}, "crossq",
     "sb3_squash"),
]


def acts_varied(act, env_id: str, steps: int = 400) -> bool:
    """Whether a policy's own seeded rollout shows two action classes or more (every stage
    after collect tells classes apart, and refuses a one-class dataset)."""
    import gymnasium as gym

    from core.data.discretize import Discretizer

    env = gym.make(env_id)
    disc = Discretizer.for_space(env.action_space, env_id)
    obs, _ = env.reset(seed=0)
    seen = []
    for _ in range(steps):
        a = np.asarray(act(np.asarray(obs, np.float32)[None]))[0]
        seen.append(a)
        step = (int(a.reshape(-1)[0]) if isinstance(env.action_space, gym.spaces.Discrete)
                else a.reshape(env.action_space.shape))
        obs, _, term, trunc, _ = env.step(step)
        if term or trunc:
            obs, _ = env.reset()
    env.close()
    return len(np.unique(disc.labels(np.asarray(seen).reshape(len(seen), -1)))) >= 2


def varied(make, env_id: str, seeds: range = range(40)):
    """``make(seed)`` for the first seed whose agent acts in two classes or more (an untrained
    agent often plays one action everywhere)."""
    for seed in seeds:
        model = make(seed)
        if acts_varied(lambda o, m=model: m.predict(o, deterministic=True)[0], env_id):
            return model
    raise AssertionError(f"no seed in {seeds} gives an agent that acts in two classes")


def _saved(tmp: Path, cls, policy: str, env_id: str, kw: dict, learn: int = 0):
    def make(seed: int):
        model = cls(policy, env_id, seed=seed, device="cpu", **kw)
        if learn:
            model.learn(learn)
        if seed >= 20:  # ARS starts at zero weights (one action everywhere): perturb them
            torch.manual_seed(seed)
            with torch.no_grad():
                for prm in model.policy.parameters():
                    prm.add_(torch.randn_like(prm) * 0.5)
        return model

    model = varied(make, env_id)
    path = tmp / f"{env_id}.zip"
    model.save(path)
    return model, path


@pytest.mark.slow
@pytest.mark.parametrize("name,cls,policy,env_id,kw,algo,kind", CONTRIB, ids=[c[0] for c in CONTRIB])
def test_contrib_agent_plays_its_own_action_end_to_end(tmp_path, name, cls, policy, env_id, kw,
                                                       algo, kind):
    model, path = _saved(tmp_path, cls, policy, env_id, kw)
    run = collect_checked(tmp_path, path, model)
    m = load_dataset(run).manifest
    assert (m["policy"]["algo"], m["policy"]["transform"]["kind"]) == (algo, kind)
    discover_and_pwnet(run)


def test_qrdqn_head_is_its_quantile_layer(tmp_path):
    """The head is quantile_net's last Linear, [A * Q] wide; the action is argmax of the means;
    PW-Net's targets and fidelity are the recorded actions, not argmax of the quantiles."""
    from core.pwnet.task import load_task

    model, path = _saved(tmp_path, sb3_contrib.QRDQN, "MlpPolicy", "CartPole-v1",
                         {"buffer_size": 1000, "policy_kwargs": {"n_quantiles": 7}})
    adapter = load_policy(path)
    assert adapter.n_outputs == 2 * 7 and adapter.split.transform.to_dict() == {
        "kind": "quantile_mean", "quantiles": 7}
    run = tmp_path / "run"
    collect_run(CollectConfig(policy=path, out=run, steps=400, n_envs=4, frames=False,
                              progress=False))
    ds = load_dataset(run)
    with torch.no_grad():
        q = model.policy.quantile_net(torch.as_tensor(ds.obs)).mean(dim=1).numpy()
    np.testing.assert_allclose(adapter.split.transform.apply(ds.outputs), q, atol=1e-5)
    assert (ds.actions[:, 0] == q.argmax(1)).all()
    task = load_task(run)
    assert (task.targets(task.train_rows) == q[task.train_rows].argmax(1)).all()
    assert ds.outputs.shape == (400, 14) and ds.n_classes == 2


def test_recurrent_ppo_is_refused(tmp_path):
    model = sb3_contrib.RecurrentPPO("MlpLstmPolicy", "CartPole-v1", seed=0, device="cpu",
                                     n_steps=16, batch_size=16)
    model.save(tmp_path / "lstm.zip")
    with pytest.raises(PolicyError, match="RecurrentPPO is not supported: its LSTM state") as e:
        load_policy(tmp_path / "lstm.zip")
    assert str(e.value) == f"{tmp_path / 'lstm.zip'}: {RECURRENT}"
    with pytest.raises(PolicyError, match="RecurrentPPO is not supported"):
        adapter_from_model(model, "CartPole-v1", None, None, "recurrentppo")


def test_unknown_policy_module_names_what_is_supported(tmp_path):
    path = tmp_path / "odd.zip"
    with zipfile.ZipFile(path, "w") as zf:
        zf.writestr("data", json.dumps({"policy_class": {"__module__": "my_rl.policies"}}))
    with pytest.raises(PolicyError, match="cannot tell the SB3 algorithm from policy module "
                                          "'my_rl.policies'; supported: PPO, A2C, DQN"):
        load_policy(path, "CartPole-v1")
    assert "QR-DQN, TQC, TRPO, MaskablePPO, ARS, CrossQ" in SUPPORTED


# -- gSDE --------------------------------------------------------------------------------------

GSDE = [  # (id, class, env, kwargs, transform kind)
    ("sac", sb3.SAC, "Pendulum-v1", {"buffer_size": 1000}, "sb3_clip_squash"),
    ("tqc", sb3_contrib.TQC, "LunarLanderContinuous-v3", {"buffer_size": 1000},
     "sb3_clip_squash"),
    ("ppo-squashed", sb3.PPO, "Pendulum-v1", {"policy_kwargs": {"squash_output": True}},
     "sb3_squash"),
]


@pytest.mark.slow
@pytest.mark.parametrize("name,cls,env_id,kw,kind", GSDE, ids=[c[0] for c in GSDE])
def test_gsde_actor_plays_its_own_action_end_to_end(tmp_path, name, cls, env_id, kw, kind):
    """gSDE's mean is ``Hardtanh(-c, c)(Linear(latent))``: the head is the Linear, the transform
    ``sb3_squash(clip(pi, -c, c))``; a mean moved to the clip's edge so that it bites on
    about half of the states."""
    def make(seed: int):
        model = cls("MlpPolicy", env_id, seed=seed, device="cpu", use_sde=True, **kw)
        mean = model.policy.action_net if name.startswith("ppo") else model.policy.actor.mu[0]
        with torch.no_grad():  # a wide mean: the clip bites on the states far out on either side
            mean.weight.mul_(30.0)
        return model

    model = varied(make, env_id)
    path = tmp_path / f"{env_id}.zip"
    model.save(path)
    run = collect_checked(tmp_path, path, model)
    ds = load_dataset(run)
    t = ds.manifest["policy"]["transform"]
    assert t["kind"] == kind
    if kind == "sb3_clip_squash":
        assert t["clip"] == 2.0 and t["low"] == [float(v) for v in model.action_space.low]
        clipped = (np.abs(ds.outputs) > t["clip"]).mean()
        assert 0.05 < clipped < 0.95, clipped  # both sides of the clip are exercised
    discover_and_pwnet(run)


def test_new_transforms_round_trip_through_the_manifest():
    from core.agents.transforms import PostHead

    rng = np.random.default_rng(0)
    out = rng.normal(0, 3, (50, 6)).astype(np.float32)
    t = PostHead("sb3_clip_squash", clip=2.0, low=(-1.0,) * 6, high=(3.0,) * 6)
    want = -1 + (np.tanh(np.clip(out, -2, 2)) + 1) * 2
    np.testing.assert_allclose(t.apply(out), want, atol=1e-6)
    q = PostHead("quantile_mean", quantiles=3)
    np.testing.assert_allclose(q.apply(out), out.reshape(50, 3, 2).mean(1), atol=1e-6)
    for x in (t, q):
        assert PostHead.from_dict(json.loads(json.dumps(x.to_dict()))) == x
    with pytest.raises(PolicyError, match="quantile_mean of 4 quantiles does not divide"):
        PostHead("quantile_mean", quantiles=4).apply(out)


# -- old env versions --------------------------------------------------------------------------

def _needs_a_package(**_):
    raise ImportError("PPATest envs need the ppa-test-physics package")


def test_env_version_that_needs_a_missing_package():
    """Hopper-v3 is registered but needs mujoco-py: the newest version that builds is played."""
    from core.agents.envs import resolve_env_id
    from core.errors import EnvError

    with pytest.warns(UserWarning, match=r"env 'Hopper-v3' cannot be built here \(The mujoco v2 "
                                         r"and v3 .*\); playing it on 'Hopper-v5' instead .*"
                                         r"--env Hopper-v5 says so"):
        assert resolve_env_id("Hopper-v3") == "Hopper-v5"
    assert resolve_env_id("Hopper-v5") == "Hopper-v5"
    for v in (0, 1):
        if f"PPATest/Physics-v{v}" not in gym.envs.registry:
            gym.register(f"PPATest/Physics-v{v}", entry_point=_needs_a_package)
    with pytest.raises(EnvError, match=r"env 'PPATest/Physics-v0' cannot be built here: PPATest "
                                       r"envs need the ppa-test-physics package"):
        resolve_env_id("PPATest/Physics-v0")


@pytest.mark.slow
def test_zoo_agent_of_an_old_env_version_plays_the_newest_that_builds(tmp_path):
    """A zoo folder td3/Hopper-v3_1 (trained, here, on Hopper-v5: same spaces) collects on
    Hopper-v5, which the manifest records, and the later stages reload it with no flag."""
    model = sb3.TD3("MlpPolicy", "Hopper-v5", seed=0, device="cpu", buffer_size=1000)
    run_dir = tmp_path / "td3" / "Hopper-v3_1"
    run_dir.mkdir(parents=True)
    model.save(run_dir / "Hopper-v3.zip")
    with pytest.warns(UserWarning, match="playing it on 'Hopper-v5'"):
        run = collect_checked(tmp_path, run_dir, model)
    assert load_dataset(run).env_id == "Hopper-v5"
    discover_and_pwnet(run)


# -- tuple outputs -----------------------------------------------------------------------------

class BetaActorCritic(nn.Module):
    """``forward -> ((alpha, beta), v)``: a Beta policy's two heads (softplus + 1) and a value."""

    def __init__(self, obs_dim: int = 3, act_dim: int = 1):
        super().__init__()
        self.body = nn.Sequential(nn.Linear(obs_dim, 32), nn.Tanh())
        self.value = nn.Linear(32, 1)
        self.alpha, self.beta = nn.Linear(32, act_dim), nn.Linear(32, act_dim)

    def forward(self, s):
        h = self.body(s)
        soft = nn.functional.softplus
        return (soft(self.alpha(h)) + 1, soft(self.beta(h)) + 1), self.value(h)


class ValueThenLogits(nn.Module):
    """``forward -> (v, logits)``: the action part is element 1."""

    def __init__(self):
        super().__init__()
        self.body = nn.Sequential(nn.Linear(4, 32), nn.Tanh())
        self.value, self.logits = nn.Linear(32, 1), nn.Linear(32, 2)

    def forward(self, s):
        h = self.body(s)
        return self.value(h), self.logits(h)


def test_tuple_output_says_what_it_is_and_how_to_pick(tmp_path):
    torch.manual_seed(0)
    path = tmp_path / "beta.pt"
    torch.save({"module": BetaActorCritic(), "env_id": "Pendulum-v1"}, path)
    with pytest.raises(PolicyError) as e:
        load_policy(path)
    msg = str(e.value)
    assert msg.startswith(f"{path}: the module's forward returns a tuple ((tensor [256, 1], "
                          "tensor [256, 1]), tensor [256, 1]), and its element 0 is not a tensor")
    assert "--output-index I" in msg and "AgentSpec(output_index=I)" in msg and "factory" in msg
    assert "reshape" not in msg and "\n" not in msg
    with pytest.raises(PolicyError, match=r"--output-index 2 is not one of its 2 elements"):
        load_policy(path, output_index=2)
    plain = tmp_path / "plain.pt"
    torch.save(nn.Sequential(nn.Linear(4, 2)), plain)
    with pytest.raises(PolicyError, match=r"--output-index 0 given, but the module's forward "
                                          r"returns one tensor \[256, 2\]"):
        load_policy(plain, "CartPole-v1", output_index=0)
    _, zpath = _saved(tmp_path, sb3.PPO, "MlpPolicy", "CartPole-v1", {})
    with pytest.raises(PolicyError, match="--output-index apply to plain torch modules"):
        load_policy(zpath, output_index=1)


@pytest.mark.slow
def test_output_index_picks_the_action_part_end_to_end(tmp_path):
    def make(seed: int):
        torch.manual_seed(seed)
        net = ValueThenLogits().eval()

        def act(o: np.ndarray, net=net) -> np.ndarray:
            with torch.no_grad():
                return net(torch.as_tensor(o))[1].numpy().argmax(1)

        return act, net

    for seed in range(40):
        act, net = make(seed)
        if acts_varied(act, "CartPole-v1"):
            break
    path = tmp_path / "vl.pt"
    torch.save(net, path)
    run = tmp_path / "run"
    collect_run(CollectConfig(policy=path, out=run, env="CartPole-v1", output_index=1,
                              steps=STEPS, n_envs=4, frames=False, progress=False))
    ds = load_dataset(run)
    with torch.no_grad():
        own = net(torch.as_tensor(ds.obs))[1].numpy().argmax(1)
    assert (ds.actions[:, 0] == own).all()
    assert ds.manifest["policy"]["output_index"] == 1
    discover_and_pwnet(run)  # reloads with the recorded element, no flag


# -- --batchnorm-train / --no-batchnorm-train ------------------------------------------------------

BN_FACTORY = """
import torch
from torch import nn

from core.types import AgentSpec


def make():
    torch.manual_seed(SEED)  # BatchNorm1d over 4 channels of 8: one state has statistics of its own
    net = nn.Sequential(nn.Linear(4, 32), nn.Unflatten(1, (4, 8)), nn.BatchNorm1d(4), nn.ReLU(),
                        nn.Flatten(), nn.Linear(32, 2))
    return AgentSpec(module=net, env_id="CartPole-v1", batchnorm_train=True)
"""


@pytest.mark.slow
def test_the_command_line_batchnorm_mode_wins(tmp_path):
    """The factory says train-mode BatchNorm: no flag and --batchnorm-train keep it,
    --no-batchnorm-train runs the running statistics; both flags are refused."""
    from core.agents.factory import load_factory
    from core.errors import PPAError
    from ppa_viewer.cli import main

    def running_mode(seed: int):
        ns: dict = {}
        exec(BN_FACTORY.replace("SEED", str(seed)), ns)  # the factory's own net with that seed
        net = ns["make"]().module.eval()

        def act(o: np.ndarray) -> np.ndarray:
            with torch.no_grad():
                return net(torch.as_tensor(o)).numpy().argmax(1)

        return act

    seed = next(s for s in range(40) if acts_varied(running_mode(s), "CartPole-v1"))
    (tmp_path / "agent.py").write_text(BN_FACTORY.replace("SEED", str(seed)))
    spec = f"{tmp_path / 'agent.py'}:make"
    recorded, actions = {}, {}
    for flag in ("", "--batchnorm-train", "--no-batchnorm-train"):
        run = tmp_path / f"run{flag}"
        argv = ["collect", "--policy", spec, "--out", str(run), "--steps", "400", "--n-envs", "4",
                "--no-frames", "--no-progress"] + ([flag] if flag else [])
        assert main(argv) == 0
        ds = load_dataset(run)
        recorded[flag], actions[flag] = ds.manifest["policy"]["batchnorm_train"], ds.actions
        net = load_factory(spec).module
        with torch.no_grad():
            x = torch.as_tensor(ds.obs)
            running = net.eval()(x).numpy().argmax(1)
            net.train()
            per_state = torch.cat([net(x[i:i + 1]) for i in range(len(x))]).numpy().argmax(1)
        assert (running != per_state).mean() > 0.05  # the two modes act differently here
        assert (ds.actions[:, 0] == (per_state if recorded[flag] else running)).all(), flag
        if flag == "--no-batchnorm-train":
            discover_and_pwnet(run)  # reloads with BatchNorm on running statistics
    assert recorded == {"": True, "--batchnorm-train": True, "--no-batchnorm-train": False}
    with pytest.raises(PPAError, match="--batchnorm-train and --no-batchnorm-train contradict"):
        collect_run(CollectConfig(policy=spec, out=tmp_path / "both", batchnorm_train=True,
                                  no_batchnorm_train=True, steps=10, frames=False))
    assert main(["info", spec, "--no-batchnorm-train"]) == 0


# -- a Beta policy: a head of two Linears ----------------------------------------------------------

class RawTwoHeads(BetaActorCritic):
    """Two heads whose outputs the module returns as they are: no single action."""

    def forward(self, s):
        h = self.body(s)
        return torch.cat([self.alpha(h), self.beta(h)], dim=1)


@pytest.mark.slow
def test_beta_policy_two_heads_end_to_end(tmp_path):
    """Heads alpha,beta explained as one (W = [W_alpha; W_beta]); the transform beta maps
    the 2A outputs to the action low + (high - low) alpha / (alpha + beta)."""
    torch.manual_seed(2)
    net = BetaActorCritic(8, 2).eval()
    with torch.no_grad():  # spread alpha and beta, so the actions cover the box
        for lin in (net.alpha, net.beta):
            lin.weight.mul_(8.0)
    path = tmp_path / "beta.pt"
    torch.save({"module": net, "env_id": "LunarLanderContinuous-v3", "head": "alpha,beta",
                "output_index": 0}, path)
    run = tmp_path / "run"
    collect_run(CollectConfig(policy=path, out=run, steps=STEPS, n_envs=4, frames=False,
                              progress=False))
    ds = load_dataset(run)
    space = gym.make("LunarLanderContinuous-v3").action_space
    with torch.no_grad():
        (alpha, beta), _ = net(torch.as_tensor(ds.obs))
        own = space.low + (space.high - space.low) * (alpha / (alpha + beta)).numpy()
    err = np.abs(ds.actions - own).max()
    assert err <= TOL, err
    assert ds.actions.std(0).min() > 0.03  # the actions vary from state to state
    m = ds.manifest["policy"]
    assert (m["transform"]["kind"], m["head"], ds.outputs.shape) == ("beta", "alpha,beta",
                                                                     (STEPS, 4))
    W, b = ds.head_W, ds.head_b
    np.testing.assert_allclose(ds.latents @ W.T + b, ds.outputs, atol=1e-4, rtol=1e-5)
    adapter = load_policy(path)
    np.testing.assert_allclose(adapter.output_to_action(ds.outputs), ds.actions, atol=TOL)
    discover_and_pwnet(run)


def test_several_heads_need_a_transform_that_makes_one_action(tmp_path):
    torch.manual_seed(3)
    path = tmp_path / "raw.pt"
    torch.save({"module": RawTwoHeads(), "env_id": "Pendulum-v1", "head": "alpha,beta"}, path)
    with pytest.raises(PolicyError, match="heads alpha,beta map to the module's output by "
                                          "identity, which does not make one action of their 2 "
                                          "outputs; supported: beta"):
        load_policy(path)
    with pytest.raises(PolicyError, match=r"heads alpha,value output 2 values, but a head of 2 "
                                          r"Linears needs 2 x 2"):
        load_policy(path, "LunarLanderContinuous-v3", head="alpha,value")
