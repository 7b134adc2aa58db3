"""Seeded evaluation episodes: side by side (batched policy) against one after another."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from core.agents.policy import load_policy
from core.data.rollout import evaluate_episodes

POLICIES = Path(__file__).resolve().parents[2] / "assets" / "policies"


@pytest.fixture(autouse=True)
def _one_thread():
    threads = torch.get_num_threads()
    torch.set_num_threads(1)  # as `ppa evaluate` runs
    yield
    torch.set_num_threads(threads)


def naive_episodes(policy_fn, make_venv, n_episodes, seed, max_steps=None):
    """Straight from the protocol: a fresh env per episode, reset with seed + i, played out."""
    returns, lengths = [], []
    for i in range(n_episodes):
        venv = make_venv()
        venv.seed(seed + i)
        obs = venv.reset()
        total, length = 0.0, 0
        while True:
            obs, reward, done, infos = venv.step(policy_fn(obs))
            total += float(reward[0])
            length += 1
            if done[0] or (max_steps is not None and length >= max_steps):
                if "episode" in infos[0]:
                    total, length = float(infos[0]["episode"]["r"]), int(infos[0]["episode"]["l"])
                break
        venv.close()
        returns.append(total)
        lengths.append(length)
    return returns, lengths


CASES = [  # (policy, episodes, max_steps): discrete, normalised, continuous; truncated runs
    ("CartPole-v1", 5, None),
    ("Acrobot-v1", 4, None),
    ("LunarLander-v3", 3, 300),
    ("BipedalWalker-v3", 3, 150),
]


def row_by_row(policy_fn):
    """The policy asked one observation at a time: batch-invariant by construction."""
    return lambda obs: np.concatenate([policy_fn(obs[i:i + 1]) for i in range(len(obs))])


@pytest.mark.parametrize(("env", "episodes", "max_steps"), CASES)
@pytest.mark.parametrize("parallel", [1, 2, 8])
def test_side_by_side_episodes_equal_the_naive_ones(env, episodes, max_steps, parallel):
    """The scheduling: same seeds, same episodes, in episode order, whatever the slots."""
    adapter = load_policy(POLICIES / env)
    act = row_by_row(adapter.act)

    def make():
        return adapter.make_vec_env(1)

    want_r, want_l = naive_episodes(act, make, episodes, 77, max_steps)
    got = evaluate_episodes(act, make, episodes, 77, max_steps=max_steps, parallel=parallel)
    assert got.lengths == want_l
    np.testing.assert_allclose(got.returns, want_r, rtol=0, atol=1e-9)
    assert got.mean == pytest.approx(np.mean(want_r)) and got.seed == 77


@pytest.mark.parametrize("env", ["CartPole-v1", "Acrobot-v1", "LunarLander-v3"])
def test_batched_discrete_black_box_plays_the_naive_episodes(env):
    """Discrete actions are an argmax: batching's float rounding (~1e-7) does not flip them."""
    adapter = load_policy(POLICIES / env)

    def make():
        return adapter.make_vec_env(1)

    want_r, want_l = naive_episodes(adapter.act, make, 4, 300, 300)
    got = evaluate_episodes(adapter.act, make, 4, 300, max_steps=300, parallel=4)
    assert got.lengths == want_l
    np.testing.assert_allclose(got.returns, want_r, rtol=0, atol=1e-9)


def test_batched_continuous_episodes_are_deterministic():
    """Continuous actions carry batching's rounding into chaotic physics (BipedalWalker): a
    batched run is not the sequential one, but the same setting repeats exactly."""
    adapter = load_policy(POLICIES / "BipedalWalker-v3")

    def run():
        return evaluate_episodes(adapter.act, lambda: adapter.make_vec_env(1), 3, 9,
                                 max_steps=120, parallel=2)

    first, second = run(), run()
    assert first.returns == second.returns and first.lengths == second.lengths


def test_side_by_side_batches_the_policy_calls():
    """Degenerate lengths: 1-step and long episodes together; every call sees all live envs."""
    adapter = load_policy(POLICIES / "CartPole-v1")
    sizes = []

    def act(obs):
        sizes.append(len(obs))
        return adapter.act(obs)

    stats = evaluate_episodes(act, lambda: adapter.make_vec_env(1), 3, 5, max_steps=1,
                              parallel=8)
    assert stats.lengths == [1, 1, 1] and sizes == [3]  # fewer episodes than slots
    sizes.clear()
    stats = evaluate_episodes(act, lambda: adapter.make_vec_env(1), 6, 5, max_steps=40,
                              parallel=4)
    assert stats.lengths == [40] * 6 and sizes == [4] * 40 + [2] * 40


@pytest.mark.parametrize(("kwargs", "match"), [
    (dict(n_episodes=0), "n_episodes and parallel must be >= 1, got 0 and 1"),
    (dict(n_episodes=2, parallel=0), "n_episodes and parallel must be >= 1, got 2 and 0"),
])
def test_evaluate_episodes_rejects_bad_counts(kwargs, match):
    adapter = load_policy(POLICIES / "CartPole-v1")
    with pytest.raises(ValueError, match=match):
        evaluate_episodes(adapter.act, lambda: adapter.make_vec_env(1), **kwargs)
