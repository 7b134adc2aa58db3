"""The study's OOD CarRacing environments: registered, rendered, seeded, obstacles on the road."""

from __future__ import annotations

import math

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.envs.box2d import car_racing as cr

import core.study  # noqa: F401  (registers the envs)
from core.study.envs import OBSTACLE_COLOR, OBSTACLES_ID, SHAPES_ID, max_turn

NOOP = np.array([0.0, 0.0, 0.0])


def _red(frame: np.ndarray) -> int:
    return int((np.abs(frame.astype(int) - np.array(OBSTACLE_COLOR)).sum(-1) < 25).sum())  # the car is (204, 0, 0): not counted


@pytest.mark.parametrize("env_id", [OBSTACLES_ID, SHAPES_ID])
def test_registered_renders_and_reports_off_road(env_id):
    env = gym.make(env_id, render_mode="rgb_array")
    obs, _ = env.reset(seed=0)
    assert obs.shape == (96, 96, 3) and obs.dtype == np.uint8
    obs, _, _, _, info = env.step(NOOP)
    assert "off_road" in info and info["off_road"] is False  # starts on the road
    frame = env.render()
    assert frame.shape == (400, 600, 3) and frame.std() > 5
    env.close()


@pytest.mark.parametrize("env_id", [OBSTACLES_ID, SHAPES_ID])
def test_seeded_and_deterministic(env_id):
    def run(seed):
        env = gym.make(env_id)
        obs, _ = env.reset(seed=seed)
        frames = [obs]
        for t in range(15):
            frames.append(env.step(np.array([0.3 * math.sin(t), 0.5, 0.0]))[0])
        track = np.array([p[2:] for p in env.unwrapped.track])
        extra = list(getattr(env.unwrapped, "obstacles", []))
        env.close()
        return np.stack(frames), track, extra

    a, b, c = run(3), run(3), run(4)
    assert np.array_equal(a[0], b[0]) and np.array_equal(a[1], b[1]) and a[2] == b[2]
    assert a[1].shape != c[1].shape or not np.allclose(a[1], c[1])


def test_obstacles_lie_on_the_road_and_are_drawn():
    env = gym.make(OBSTACLES_ID)
    env.reset(seed=1)
    u = env.unwrapped
    assert len(u.obstacles) == u.n_obstacles
    track = np.array([p[2:] for p in u.track])
    for cx, cy, _ in u.obstacles:
        # the box centre is within the road's half-width of the centre line
        assert np.min(np.hypot(track[:, 0] - cx, track[:, 1] - cy)) < cr.TRACK_WIDTH
        # and on a road tile's polygon
        assert any(_inside((cx, cy), poly) for poly, color in u.road_poly[: 2 * len(u.track)]
                   if tuple(color) != OBSTACLE_COLOR)
    # put the car a few tiles before the first box, facing along the track: it is in view
    tile = min(range(len(u.track)), key=lambda i: math.hypot(u.track[i][2] - u.obstacles[0][0],
                                                             u.track[i][3] - u.obstacles[0][1]))
    _, beta, x, y = u.track[max(0, tile - 4)]
    u.car.hull.position = (x, y)
    u.car.hull.angle = beta
    u.t = 2.0  # after the zoom-in of the first second
    assert _red(u._render("state_pixels")) > 20
    # a standard track has no such pixels
    std = gym.make("CarRacing-v3")
    std.reset(seed=1)
    s = std.unwrapped
    s.car.hull.position, s.car.hull.angle, s.t = (x, y), beta, 2.0
    assert _red(s._render("state_pixels")) == 0
    env.close()
    std.close()


def test_driving_into_an_obstacle_is_a_hit_and_ends_the_episode():
    env = gym.make(OBSTACLES_ID)
    env.reset(seed=2)
    u = env.unwrapped
    _, _, term, _, info = env.step(NOOP)
    assert not info["obstacle_hit"] and not term
    cx, cy, beta = u.obstacles[0]
    for body in [u.car.hull] + list(u.car.wheels):
        body.position = (cx, cy)
    _, reward, term, _, info = env.step(NOOP)
    assert info["obstacle_hit"] and term and reward == -100.0
    env.close()


def test_shapes_have_sharper_turns_than_standard():
    std, odd = [], []
    for seed in range(4):
        for env_id, out in (("CarRacing-v3", std), (SHAPES_ID, odd)):
            env = gym.make(env_id)
            env.reset(seed=seed)
            out.append(max_turn(env.unwrapped, 4))
            env.close()
    assert min(odd) > max(std)
    # the stock generator's constants are restored afterwards
    assert cr.TRACK_TURN_RATE == 0.31 and cr.SCALE == 6.0


def _inside(p, poly) -> bool:
    x, y = p
    inside = False
    for (x1, y1), (x2, y2) in zip(poly, poly[1:] + poly[:1]):
        if (y1 > y) != (y2 > y) and x < x1 + (y - y1) * (x2 - x1) / (y2 - y1):
            inside = not inside
    return inside
