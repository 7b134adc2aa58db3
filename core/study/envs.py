"""Out-of-distribution CarRacing environments for the user study.

Two variants of gymnasium's ``CarRacing-v3``, registered on import of :mod:`core.study`:

``PPA/CarRacingObstacles-v0``
    The standard track with red boxes lying on the road ahead of the car. A box is drawn as
    an extra road polygon (so it appears in every rendered and observed frame) and driving
    into one is a *hit*: ``info["obstacle_hit"]`` is set and, by default, the episode
    terminates with a reward of ``-100`` (a crash).
``PPA/CarRacingShapes-v0``
    The same physics on unusual road shapes: the track generator runs with a higher turn
    rate and a smaller radius, which gives hairpins and sharp S-bends the standard generator
    never makes.

Both are deterministic given the reset seed. Every step also reports ``info["off_road"]``:
True when none of the car's four wheels touches a road tile (the car is on the grass).
"""

from __future__ import annotations

import contextlib
import math
import threading
from collections.abc import Iterator

import gymnasium as gym
import numpy as np
from gymnasium.envs.box2d import car_racing as _cr

OBSTACLES_ID = "PPA/CarRacingObstacles-v0"
SHAPES_ID = "PPA/CarRacingShapes-v0"
OBSTACLE_COLOR = (230, 20, 20)
"""RGB colour of the obstacle boxes (the curbs use pure (255, 0, 0) and white)."""

_TRACK_LOCK = threading.Lock()


def wheels_off_road(env: _cr.CarRacing) -> bool:
    """True when no wheel of the car touches a road tile."""
    car = env.car
    if car is None:
        return False
    return all(len(w.tiles) == 0 for w in car.wheels)


class _OffRoadInfo(_cr.CarRacing):
    """CarRacing that reports ``info["off_road"]`` every step."""

    def step(self, action):
        obs, reward, terminated, truncated, info = super().step(action)
        info["off_road"] = wheels_off_road(self)
        return obs, reward, terminated, truncated, info


class CarRacingObstacles(_OffRoadInfo):
    """CarRacing with ``n_obstacles`` red boxes on the road.

    Parameters
    ----------
    n_obstacles:
        How many boxes to place along the track.
    first_tile:
        Index of the track tile (from the start) where the first box may lie; the car starts
        on tile 0 and needs a few seconds to get going.
    box_size:
        Side of a (square) box in world units; the road is ``2 * TRACK_WIDTH`` ≈ 13.3 wide.
    terminate_on_hit:
        End the episode (reward -100) when the car drives into a box.
    **kwargs:
        Passed to ``CarRacing`` (``render_mode``, ``continuous``, ...).
    """

    def __init__(self, n_obstacles: int = 6, first_tile: int = 25, box_size: float = 5.0,
                 terminate_on_hit: bool = True, **kwargs):
        super().__init__(**kwargs)
        self.n_obstacles = n_obstacles
        self.first_tile = first_tile
        self.box_size = box_size
        self.terminate_on_hit = terminate_on_hit
        self.obstacles: list[tuple[float, float, float]] = []
        """``(x, y, heading)`` of each box centre in world coordinates."""

    def _create_track(self) -> bool:
        if not super()._create_track():
            return False
        self._place_obstacles()
        return True

    def _place_obstacles(self) -> None:
        n_tiles = len(self.track)
        span = max(1, n_tiles - self.first_tile - 5)
        step = max(1, span // max(1, self.n_obstacles))
        self.obstacles = []
        half = self.box_size / 2
        for j in range(self.n_obstacles):
            i = self.first_tile + j * step + int(self.np_random.integers(0, max(1, step // 3)))
            if i >= n_tiles:
                break
            _, beta, x, y = self.track[i]
            # lateral offset within the road, so that a box blocks one side or the middle
            lateral = float(self.np_random.uniform(-0.45, 0.45)) * _cr.TRACK_WIDTH
            cx = x + lateral * math.cos(beta)
            cy = y + lateral * math.sin(beta)
            self.obstacles.append((cx, cy, beta))
            c, s = math.cos(beta), math.sin(beta)
            corners = [(-half, -half), (half, -half), (half, half), (-half, half)]
            poly = [(cx + u * c - v * s, cy + u * s + v * c) for u, v in corners]
            self.road_poly.append((poly, OBSTACLE_COLOR))

    def obstacle_hit(self) -> bool:
        """True when the car's centre lies within a box enlarged by the car's half-width."""
        if self.car is None:
            return False
        px, py = self.car.hull.position
        reach = self.box_size / 2 + 1.0
        for cx, cy, beta in self.obstacles:
            dx, dy = px - cx, py - cy
            c, s = math.cos(beta), math.sin(beta)
            u, v = dx * c + dy * s, -dx * s + dy * c
            if abs(u) <= reach and abs(v) <= reach:
                return True
        return False

    def step(self, action):
        obs, reward, terminated, truncated, info = super().step(action)
        hit = action is not None and self.obstacle_hit()
        info["obstacle_hit"] = hit
        if hit and self.terminate_on_hit:
            terminated = True
            reward = -100.0
        return obs, reward, terminated, truncated, info


@contextlib.contextmanager
def _track_parameters(turn_rate: float, steer_gain: float) -> Iterator[None]:
    """Temporarily change the module constants gymnasium's track generator reads.

    The generator reads ``TRACK_TURN_RATE`` (the largest heading change per segment) and
    ``SCALE`` (the gain from "distance to the next checkpoint" to steering) as module
    globals; they are patched under a lock and restored at once. A standard ``CarRacing``
    generating a track in another thread at that moment would see them: the study builds
    its envs in one thread.
    """
    with _TRACK_LOCK:
        old = (_cr.TRACK_TURN_RATE, _cr.SCALE)
        _cr.TRACK_TURN_RATE = turn_rate
        _cr.SCALE = old[1] * steer_gain
        try:
            yield
        finally:
            _cr.TRACK_TURN_RATE, _cr.SCALE = old


class _ExtremeRadii:
    """Proxy of the env's RNG that pushes checkpoint radii to the extremes of their range.

    ``_create_track`` draws each checkpoint's radius with ``uniform(TRACK_RAD / 3,
    TRACK_RAD)``; this proxy answers such draws with either end of the range (chosen by the
    same draw), so neighbouring checkpoints jump between the inner and the outer ring and the
    road zig-zags. Every other call goes to the real generator: the track stays a function
    of the seed.
    """

    def __init__(self, rng: np.random.Generator):
        self._rng = rng

    def uniform(self, low=0.0, high=1.0, size=None):
        u = self._rng.uniform(low, high, size)
        if size is None and math.isclose(low, _cr.TRACK_RAD / 3) and math.isclose(high, _cr.TRACK_RAD):
            return high if u > (low + high) / 2 else low
        return u

    def __getattr__(self, name):
        return getattr(self._rng, name)


class CarRacingShapes(_OffRoadInfo):
    """CarRacing on tracks with hairpins and sharp bends.

    Parameters
    ----------
    turn_rate:
        Maximum heading change per track segment (stock: 0.31 rad); higher allows sharper
        bends.
    steer_gain:
        How hard the generator steers towards the next checkpoint, relative to stock.
    extreme_radii:
        Put every checkpoint on the inner or the outer ring (a zig-zag, star-like loop).
    **kwargs:
        Passed to ``CarRacing``.
    """

    def __init__(self, turn_rate: float = 0.8, steer_gain: float = 4.0,
                 extreme_radii: bool = True, **kwargs):
        super().__init__(**kwargs)
        self.turn_rate = turn_rate
        self.steer_gain = steer_gain
        self.extreme_radii = extreme_radii

    def _create_track(self) -> bool:
        rng = self._np_random
        if self.extreme_radii:
            self._np_random = _ExtremeRadii(rng)  # type: ignore[assignment]
        try:
            with _track_parameters(self.turn_rate, self.steer_gain):
                return super()._create_track()
        finally:
            self._np_random = rng


def max_turn(env: _cr.CarRacing, window: int = 8) -> float:
    """Largest heading change (radians) over ``window`` consecutive track points."""
    betas = np.unwrap(np.array([t[1] for t in env.track]))
    if len(betas) <= window:
        return 0.0
    return float(np.max(np.abs(betas[window:] - betas[:-window])))


def register() -> None:
    """Register the study environments with gymnasium (idempotent)."""
    registry = gym.envs.registry
    if OBSTACLES_ID not in registry:
        gym.register(id=OBSTACLES_ID, entry_point=f"{__name__}:CarRacingObstacles",
                     max_episode_steps=1000)
    if SHAPES_ID not in registry:
        gym.register(id=SHAPES_ID, entry_point=f"{__name__}:CarRacingShapes",
                     max_episode_steps=1000)


register()
