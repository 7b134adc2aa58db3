"""Action discretisation against a naive implementation of the rule in docs/method.md
("Action discretisation")."""

from __future__ import annotations

import math

import gymnasium as gym
import numpy as np
import pytest

from core.data.discretize import Discretizer


def naive_label(action, low, high) -> int:
    """Straight from the text: unsigned controls, then (negative, positive) parts of signed ones."""
    parts = [a for a, lo, hi in zip(action, low, high) if not (lo < 0 < hi)]
    for a, lo, hi in zip(action, low, high):
        if lo < 0 < hi:
            parts += [max(0.0, -a), max(0.0, a)]
    scores = [1 / (1 + math.exp(-abs(p))) for p in parts]
    return scores.index(max(scores))


SPACES = {
    "CarRacing": (gym.spaces.Box(np.array([-1, 0, 0], np.float32), np.array([1, 1, 1], np.float32)), 4),
    "BipedalWalker": (gym.spaces.Box(-1, 1, (4,), np.float32), 8),
    "HumanoidStandup": (gym.spaces.Box(-0.4, 0.4, (17,), np.float32), 34),
    "Pendulum": (gym.spaces.Box(-2, 2, (1,), np.float32), 2),
}


@pytest.mark.parametrize("name", list(SPACES))
def test_box_labels_match_naive_rule(name):
    space, n_classes = SPACES[name]
    d = Discretizer.for_space(space, f"{name}-v3")
    assert d.n_classes == n_classes
    rng = np.random.default_rng(0)
    acts = rng.uniform(space.low, space.high, (500, space.shape[0])).astype(np.float32)
    acts[:20] = 0.0  # ties: argmax takes the first class
    expected = [naive_label(a, space.low, space.high) for a in acts]
    assert d.labels(acts).tolist() == expected


def test_carracing_restructuring_and_canonical_rows():
    space, _ = SPACES["CarRacing"]
    d = Discretizer.for_space(space, "CarRacing-v3")
    assert d.class_names == ("gas", "brake", "left", "right")
    acts = np.array([[-0.9, 0.2, 0.0], [0.8, 0.1, 0.0], [0.0, 0.9, 0.0], [0.0, 0.1, 0.7]], np.float32)
    assert d.labels(acts).tolist() == [2, 3, 0, 1]
    np.testing.assert_allclose(d.restructure(acts[:1]), [[0.2, 0.0, 0.9, 0.0]], atol=1e-6)
    W = d.canonical_actions(3)
    np.testing.assert_array_equal(W, [[0, 1, 0], [0, 0, 1], [-1, 0, 0], [1, 0, 0]])


def test_bipedal_joint_classes_have_signed_rows():
    space, _ = SPACES["BipedalWalker"]
    d = Discretizer.for_space(space, "BipedalWalker-v3")
    assert d.class_names[:4] == ("hip1-", "hip1+", "knee1-", "knee1+")
    W = d.canonical_actions(4)
    np.testing.assert_array_equal(W[0], [-1, 0, 0, 0])
    np.testing.assert_array_equal(W[7], [0, 0, 0, 1])


def test_discrete_actions_are_their_own_class():
    d = Discretizer.for_space(gym.spaces.Discrete(6))
    assert d.n_classes == 6
    assert d.labels(np.array([5, 0, 3])).tolist() == [5, 0, 3]


def test_unsupported_space():
    with pytest.raises(ValueError, match="cannot discretise action space"):
        Discretizer.for_space(gym.spaces.MultiBinary(3))


@pytest.mark.parametrize(("env_id", "names"), [
    ("CartPole-v1", ("push left", "push right")),
    ("Acrobot-v1", ("torque -1", "torque 0", "torque +1")),
    ("LunarLander-v3", ("noop", "left engine", "main engine", "right engine")),
    ("ALE/Pong-v5", ("noop", "fire", "right", "left", "right fire", "left fire")),
])
def test_discrete_classes_take_the_env_action_names(env_id, names):
    from core.agents.envs import make_env

    env = make_env(env_id)
    try:
        assert Discretizer.for_space(env.action_space, env_id).class_names == names
    finally:
        env.close()


def test_mujoco_classes_take_the_actuator_names():
    import mujoco

    from core.agents.envs import make_env

    env = make_env("HumanoidStandup-v5")
    try:
        model = env.unwrapped.model
        first = mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_ACTUATOR, 0)
        d = Discretizer.for_space(env.action_space, "HumanoidStandup-v5")
    finally:
        env.close()
    assert d.n_classes == 34 and d.class_names[:2] == (f"{first}-", f"{first}+")
    assert len(set(d.class_names)) == 34


def test_unknown_env_falls_back_to_indices():
    assert Discretizer.for_space(gym.spaces.Discrete(3), "NoSuchEnv-v0").class_names == (
        "action 0", "action 1", "action 2")
    assert Discretizer.for_space(gym.spaces.Box(-1, 1, (2,), np.float32), "NoSuchEnv-v0"
                                 ).class_names == ("a0-", "a0+", "a1-", "a1+")
