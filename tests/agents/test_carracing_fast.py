"""The cached-track CarRacing renderer matches the stock one closely and changes no physics."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

from core.agents.carracing_fast import FastCarRacingPixels


@pytest.mark.parametrize("seed", [3, 11])
def test_frames_match_stock_renderer(seed):
    stock = gym.make("CarRacing-v3")
    fast = FastCarRacingPixels(gym.make("CarRacing-v3"))
    o1, _ = stock.reset(seed=seed)
    o2, _ = fast.reset(seed=seed)
    rng = np.random.default_rng(seed)
    diffs = []
    for i in range(120):
        a = np.array([rng.uniform(-0.2, 0.2), 0.4 if i % 3 else 0.0, 0.0], np.float32)
        o1, r1, t1, _, _ = stock.step(a)
        o2, r2, t2, _, _ = fast.step(a)
        assert r1 == r2 and t1 == t2  # same physics, same rewards
        assert o1.shape == o2.shape == (96, 96, 3) and o2.dtype == np.uint8
        diffs.append(np.abs(o1.astype(int) - o2.astype(int)).mean())
    # per-frame mean absolute difference in grey levels (0-255): only edges differ
    assert max(diffs) < 5.0, max(diffs)
    # and the frames are not trivially equal (both show a real road and car)
    assert o2.std() > 10


def test_people_frames_still_come_from_the_stock_renderer():
    fast = FastCarRacingPixels(gym.make("CarRacing-v3", render_mode="rgb_array"))
    fast.reset(seed=0)
    assert fast.render().shape == (400, 600, 3)


def test_refuses_other_envs():
    with pytest.raises(TypeError, match="wraps CarRacing, got CartPoleEnv"):
        FastCarRacingPixels(gym.make("CartPole-v1"))
