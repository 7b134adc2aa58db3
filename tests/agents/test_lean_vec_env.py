"""``LeanVecEnv`` (the fast rollout VecEnv) against SB3's ``DummyVecEnv`` + ``VecFrameStack``."""

from __future__ import annotations

import numpy as np
import pytest

from core.agents.envs import make_lean_vec_env, make_vec_env
from core.types import WrapperSpec


@pytest.mark.parametrize("env_id,frame_stack", [("CartPole-v1", 1), ("CartPole-v1", 3),
                                                ("Acrobot-v1", 1), ("Pendulum-v1", 2)])
def test_lean_matches_dummy_vec_env(env_id, frame_stack):
    wrappers = WrapperSpec(frame_stack=frame_stack)
    lean = make_lean_vec_env(env_id, 3, wrappers, seed=5)
    ref = make_vec_env(env_id, 3, wrappers, seed=5)
    rng = np.random.default_rng(0)
    np.testing.assert_array_equal(lean.reset(), ref.reset())
    n_done = 0
    for _ in range(600):  # CartPole episodes end within this horizon, Pendulum truncates at 200
        if hasattr(lean.action_space, "n"):
            a = rng.integers(0, lean.action_space.n, 3)
        else:
            a = rng.uniform(-2, 2, (3, *lean.action_space.shape)).astype(np.float32)
        o1, r1, d1, i1 = lean.step(a)
        o2, r2, d2, i2 = ref.step(a)
        np.testing.assert_array_equal(o1, o2)
        np.testing.assert_allclose(r1, r2, rtol=0, atol=0)
        np.testing.assert_array_equal(d1, d2)
        for k in np.flatnonzero(d1):
            n_done += 1
            np.testing.assert_array_equal(i1[k]["terminal_observation"], i2[k]["terminal_observation"])
            assert i1[k]["TimeLimit_truncated"] == i2[k]["TimeLimit.truncated"]
    assert n_done > 0


def test_lean_env_has_no_order_enforcing_wrapper():
    import gymnasium as gym

    env = make_lean_vec_env("CartPole-v1", 1).envs[0]
    names = []
    while isinstance(env, gym.Wrapper):
        names.append(type(env).__name__)
        env = env.env
    assert "OrderEnforcing" not in names and "PassiveEnvChecker" not in names
    assert "TimeLimit" in names  # truncation semantics kept
