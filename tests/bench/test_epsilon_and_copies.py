"""ε-greedy evaluation (the authors' own protocol for some agents) and copied held-out states."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

from core.bench.config import EvaluateConfig
from core.bench.evaluation import epsilon_greedy, evaluate, summary
from core.data.split import duplicated_held_out, repeated_episodes
from core.errors import PPAError


def greedy(obs: np.ndarray) -> np.ndarray:
    return np.zeros(len(obs), np.int64)


def test_epsilon_zero_plays_the_method_and_one_plays_uniformly() -> None:
    obs = np.zeros((20_000, 3))
    space = gym.spaces.Discrete(4)
    same = epsilon_greedy(greedy, space, 0.0, np.random.default_rng(0))(obs)
    assert (same == 0).all()
    a = epsilon_greedy(greedy, space, 1.0, np.random.default_rng(0))(obs)
    assert set(np.unique(a)) == {0, 1, 2, 3}
    assert np.bincount(a, minlength=4) / len(a) == pytest.approx([0.25] * 4, abs=0.02)
    a = epsilon_greedy(greedy, space, 0.1, np.random.default_rng(1))(obs)
    assert np.mean(a != 0) == pytest.approx(0.1 * 3 / 4, abs=0.01)  # a random pick may be 0 too


def test_epsilon_on_a_box_stays_in_bounds() -> None:
    space = gym.spaces.Box(np.array([-2.0, 0.0]), np.array([2.0, 1.0]), dtype=np.float32)
    fn = epsilon_greedy(lambda o: np.full((len(o), 2), 0.5, np.float32), space, 0.5,
                        np.random.default_rng(0))
    a = fn(np.zeros((5000, 3)))
    assert a.shape == (5000, 2) and (a >= space.low).all() and (a <= space.high).all()
    assert 0.4 < np.mean((a != 0.5).any(axis=1)) < 0.6


def naive_duplicated(Z, train, held):
    return sum(any(np.array_equal(Z[h], Z[t]) for t in train) for h in held)


def naive_repeated(Z, episode):
    eps = [Z[episode == e] for e in np.unique(episode)]
    return sum(any(a.shape == b.shape and np.array_equal(a, b) for b in eps[:i])
               for i, a in enumerate(eps))


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_copies_match_their_naive_twins(seed) -> None:
    rng = np.random.default_rng(seed)
    base = rng.normal(size=(5, 4)).astype(np.float32)
    episode = np.repeat(np.arange(6), 5)
    Z = np.concatenate([base if e % 2 == 0 else rng.normal(size=(5, 4)).astype(np.float32)
                        for e in range(6)])
    train, held = np.flatnonzero(episode < 4), np.flatnonzero(episode >= 4)
    assert duplicated_held_out(Z, train, held) == naive_duplicated(Z, train, held) == 5
    assert repeated_episodes(Z, episode) == naive_repeated(Z, episode) == 2
    assert repeated_episodes(Z[:5], episode[:5]) == 0 and duplicated_held_out(Z, train, held[:0]) == 0


def test_the_summary_says_when_held_out_states_are_copies() -> None:
    res = {"env_id": "ALE/Pong-v5", "method": "blackbox", "run": "runs/pong",
           "reward": {"mean": -11.0, "se": 0.0}, "config": {"epsilon": 0.0495},
           "fidelity": {"metric": "agreement", "mean": 1.0, "se": 0.0, "held_out_states": 600,
                        "held_out_duplicates": 600},
           "trainings": [{"returns": [-11.0] * 3}]}
    line = summary(res)
    assert "600 of 600 held-out states are copies of training states" in line
    assert "ε-greedy play with ε = 0.0495" in line


@pytest.mark.slow
def test_evaluate_blackbox_epsilon_is_played_and_recorded(cp_run) -> None:
    base = dict(run=cp_run, method="blackbox", trainings=1, episodes=3, progress=False)
    greedy_res = evaluate(EvaluateConfig(**base))
    noisy = evaluate(EvaluateConfig(**base, epsilon=1.0, epsilon_seed=3))
    assert noisy["config"]["epsilon"] == 1.0 and noisy["trainings"][0]["epsilon_seed"] == 3
    assert noisy["reward"]["mean"] < greedy_res["reward"]["mean"]  # random pushes: the pole falls
    assert noisy["fidelity"]["mean"] == greedy_res["fidelity"]["mean"]  # fidelity stays greedy
    again = evaluate(EvaluateConfig(**base, epsilon=1.0, epsilon_seed=3))
    assert again["trainings"][0]["returns"] == noisy["trainings"][0]["returns"]
    assert greedy_res["fidelity"]["held_out_duplicates"] == 0  # CartPole's seeded starts differ


@pytest.mark.parametrize("eps", [-0.1, 1.5])
def test_an_epsilon_outside_0_1_is_refused(cp_run, eps) -> None:
    with pytest.raises(PPAError, match=r"--epsilon must lie in \[0, 1\]"):
        evaluate(EvaluateConfig(run=cp_run, method="blackbox", epsilon=eps, progress=False))
