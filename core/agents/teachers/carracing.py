"""A pure-pursuit driver for CarRacing that reads the track geometry (privileged state).

It never sees pixels: it looks up the car's pose in Box2D and the track's centre line
(``env.unwrapped.track``, a list of ``(alpha, beta, x, y)``), and steers toward a point a few
tiles ahead:

    heading error  e = wrap(atan2(t - p) - (theta + pi/2))        (car's forward is +y local)
    steer          = clip(-k_steer * e, -1, 1)                   (CarRacing: -1 steers left)
    target speed   v* = v_max - (v_max - v_min) * min(1, kappa / kappa_ref)
    gas / brake    from v* - |v|

where ``kappa`` is the largest turn of the centre line over the next ``horizon`` tiles. It is
a *teacher*: PPA's black box is the pixel CNN trained to imitate it (``core/agents/dagger.py``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


def _wrap(a: float) -> float:
    return (a + math.pi) % (2 * math.pi) - math.pi


@dataclass
class CarRacingPursuit:
    """Scripted CarRacing driver (see module doc). Act with ``teacher(env)``."""

    lookahead: int = 3
    """Tiles ahead of the nearest centre-line point that the car steers toward."""
    k_steer: float = 1.0
    """Steering gain per radian of heading error."""
    v_max: float = 95.0
    """Target speed on straights (Box2D units/s)."""
    v_min: float = 35.0
    """Target speed in the sharpest turns."""
    horizon: int = 8
    """Tiles ahead over which the sharpest turn sets the target speed."""
    kappa_ref: float = 0.9
    """Turn (radians over the horizon) at which the target speed reaches ``v_min``."""
    lookahead_per_speed: float = 0.03
    """Extra lookahead tiles per unit of speed."""
    gas_max: float = 0.5
    """Largest gas command."""
    brake_max: float = 0.3
    """Largest brake command (CarRacing locks the wheels near 1)."""
    steer_gas_cut: float = 1.1
    """Gas is halved when |steer| exceeds this."""

    def __post_init__(self) -> None:
        self._last = -1

    def reset(self) -> None:
        """Forget the progress index (call at each episode start)."""
        self._last = -1

    def __call__(self, env) -> np.ndarray:
        """The teacher's action ``[steer, gas, brake]`` for the env's current state."""
        base = env.unwrapped
        track = np.asarray(base.track, dtype=np.float64)  # (n, 4): alpha, beta, x, y
        n = len(track)
        hull = base.car.hull
        p = np.array(hull.position, dtype=np.float64)
        d2 = ((track[:, 2:4] - p) ** 2).sum(1)
        if self._last < 0:
            i = int(d2.argmin())
        else:  # search a window ahead of the last index so the car never locks onto a far arm
            window = (self._last + np.arange(-3, 20)) % n
            i = int(window[d2[window].argmin()])
        self._last = i
        v = float(np.hypot(*hull.linearVelocity))
        ahead = self.lookahead + int(round(self.lookahead_per_speed * v))
        target = track[(i + ahead) % n, 2:4]
        bearing = math.atan2(target[1] - p[1], target[0] - p[0])
        e = _wrap(bearing - (hull.angle + math.pi / 2))
        steer = float(np.clip(-self.k_steer * e, -1.0, 1.0))
        betas = track[(i + np.arange(self.horizon + 1)) % n, 1]
        turn = np.abs(np.unwrap(betas) - betas[0]).max()
        v_star = self.v_max - (self.v_max - self.v_min) * min(1.0, turn / self.kappa_ref)
        if v < v_star:
            gas, brake = min(self.gas_max, 0.1 * (v_star - v) + 0.2), 0.0
        else:
            gas, brake = 0.0, min(self.brake_max, 0.05 * (v - v_star))
        if abs(steer) > self.steer_gas_cut:
            gas *= 0.5
        return np.array([steer, gas, brake], dtype=np.float32)
