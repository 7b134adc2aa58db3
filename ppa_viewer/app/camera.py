"""Frame the data: a camera pose that shows every point, beside the GUI panel.

The viewer fits each client's camera to what it draws (states, prototype frames, proxies)
when the client connects and whenever its projection changes, like TensorBoard's projector
or rerun do. viser's GUI panel floats over the canvas (on the right unless the user drags
it), so the data is fitted into the part of the canvas beside it: the camera keeps its
viewing direction and is shifted sideways, so the data sits centred in the free area. The
page measures that area itself (:mod:`ppa_viewer.app.panel_probe`); before it has, or
without it, :func:`free_fraction` guesses it from the canvas width.

Conventions are viser's (OpenCV): the camera looks along its +Z, +X is right, +Y down;
``fov`` is the vertical field of view in radians. No viser imports here.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ppa_viewer.app.state import project_to_screen

PANEL_PX = 430  # the panel's width (control_width="large", ~400 px) plus its margins
MIN_FREE = 0.45  # never fit into less than this share of the canvas width
DEFAULT_DIRECTION = (-1.35, 1.35, -0.95)  # view direction on load: from (1.35, -1.35, 0.95)
MARGIN = 1.08  # the frustum is narrowed by this much: a little air around the data
DEPTH_RATIO = 4.0  # the nearest state is drawn at most this many times larger than the farthest


@dataclass(frozen=True)
class CameraFit:
    """A camera pose: where it is, what it looks at (viser's orbit centre), and its up."""

    position: np.ndarray  # [3]
    look_at: np.ndarray  # [3]
    up: np.ndarray  # [3]
    free: tuple[float, float] = (0.0, 1.0)  # the canvas-width interval it was fitted into


def bounding_sphere(points: np.ndarray) -> tuple[np.ndarray, float]:
    """A sphere containing every point: the bounding box's centre, the farthest point's distance.

    Parameters
    ----------
    points : [n, 3] positions; non-finite rows are ignored.

    Returns
    -------
    (centre [3], radius); the radius is at least 1e-3 (one point has a small sphere).
    """
    p = np.asarray(points, np.float64).reshape(-1, 3)
    p = p[np.isfinite(p).all(1)]
    if len(p) == 0:
        return np.zeros(3), 1.0
    c = (p.min(0) + p.max(0)) / 2.0
    r = float(np.sqrt(((p - c) ** 2).sum(1).max()))
    return c, max(r, 1e-3)


def free_fraction(image_width: int, panel_px: int = PANEL_PX) -> float:
    """A guess of the share of the canvas width left of the GUI panel (1 when narrow).

    Only a guess: viser reports the canvas in drawing-buffer pixels, which are CSS pixels
    times the device pixel ratio (2 on most laptops' screens, and lowered by viser while
    frames are slow), and the panel is ``panel_px`` CSS pixels wide. The page's own
    measurement (:mod:`ppa_viewer.app.panel_probe`) replaces it as soon as it arrives.
    """
    if image_width <= 0 or image_width < 2 * panel_px:
        return 1.0  # a narrow window: viser folds the panel away; use the whole canvas
    return max(MIN_FREE, 1.0 - panel_px / image_width)


def _look_basis(direction: np.ndarray, up: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Unit forward and right (camera +Z and +X) for a view direction and world up."""
    f = np.asarray(direction, np.float64)
    f = f / (np.linalg.norm(f) or 1.0)
    r = np.cross(f, up)
    if np.linalg.norm(r) < 1e-6:  # looking straight up or down: any right will do
        r = np.cross(f, [1.0, 0.0, 0.0] if abs(f[0]) < 0.9 else [0.0, 1.0, 0.0])
    return f, r / np.linalg.norm(r)


def free_interval(free: float | tuple[float, float]) -> tuple[float, float]:
    """``free`` as ``(u0, u1)``: a bare number ``f`` is the interval ``(0, f)``; clipped to 0..1."""
    u0, u1 = (0.0, float(free)) if np.isscalar(free) else (float(free[0]), float(free[1]))
    u0 = float(np.clip(u0, 0.0, 1.0 - 1e-3))
    return u0, float(np.clip(u1, u0 + 1e-3, 1.0))


def _centre(V: np.ndarray, depth: np.ndarray, target: float, guess: float, span: float,
            steps: int = 60) -> float:
    """The offset ``o`` with ``max(w) + min(w) = 2 target``, ``w = (V - o) / depth`` (bisection:
    the sum falls as ``o`` grows), searched within ``guess ± span``."""
    lo, hi = guess - span, guess + span
    for _ in range(steps):
        mid = (lo + hi) / 2.0
        w = (V - mid) / depth
        if w.max() + w.min() > 2.0 * target:
            lo = mid
        else:
            hi = mid
    return (lo + hi) / 2.0


def fit_camera(points: np.ndarray, fov: float, aspect: float, direction: np.ndarray | None = None,
               free: float | tuple[float, float] = 1.0, up: tuple[float, float, float] = (0.0, 0.0, 1.0),
               margin: float = MARGIN, depth_ratio: float = DEPTH_RATIO) -> CameraFit:
    """The closest camera, looking along ``direction``, that sees every point beside the panel,
    and sees the nearest point at most ``depth_ratio`` times larger than the farthest.

    "Zoom to fit" for the points themselves (not a sphere around them): every point must lie
    inside the frustum narrowed to the free area (and by ``margin``). In camera coordinates
    each side of the frustum is a linear constraint on the camera's position; the closest
    feasible position along the view direction, centred between the binding sides, is found
    in closed form. Data deep along the view (CartPole's PCA seen along its length) would
    put that camera right at its nearest points, drawn huge in the foreground with the rest
    small behind them: the camera then backs off until the depths of the nearest and the
    farthest point differ by at most ``depth_ratio`` (a point's drawn size goes as 1 / depth).

    Parameters
    ----------
    points : [n, 3] what must be seen.
    fov : vertical field of view (radians).
    aspect : canvas width / height.
    direction : view direction to keep (default :data:`DEFAULT_DIRECTION`).
    free : the part of the canvas width the data may use, as ``(u0, u1)`` shares from its
        left edge, or a number ``f`` for ``(0, f)``; the rest is panel.
    up : world up (the scene's is +Z).
    margin : the frustum is narrowed by this factor: a little air around the data.
    depth_ratio : the farthest point's depth over the nearest one's is at most this (> 1).

    Returns
    -------
    The pose; ``look_at`` (the orbit centre) lies on the optical axis at the depth of the
    points' bounding-box centre.
    """
    p = np.asarray(points, np.float64).reshape(-1, 3)
    p = p[np.isfinite(p).all(1)]
    if len(p) == 0:
        p = np.zeros((1, 3))
    f, right = _look_basis(np.asarray(DEFAULT_DIRECTION if direction is None else direction),
                           np.asarray(up, np.float64))
    R = np.stack([right, np.cross(f, right), f], 1)  # camera x (right), y (down), z (forward)
    X, Y, Z = (p @ R).T
    th = float(np.tan(fov / 2.0))
    u0, u1 = free_interval(free)
    x_lo = -th * aspect * (1.0 - 2.0 * u0)  # x/z at the free area's left and right edges
    x_hi = -th * aspect * (1.0 - 2.0 * u1)
    mid, half = (x_lo + x_hi) / 2.0, (x_hi - x_lo) / 2.0 / margin
    x_lo, x_hi, th = mid - half, mid + half, th / margin
    # x_lo <= (X - px) / (Z - pz) <= x_hi and |Y - py| <= th (Z - pz), for every point
    a, b = (X - x_lo * Z).min(), (X - x_hi * Z).max()
    c, d = (Y - th * Z).max(), (Y + th * Z).min()
    _, r = bounding_sphere(p)
    q = max(float(depth_ratio), 1.0 + 1e-6)  # (Z.max - pz) <= q (Z.min - pz)
    pz = min((a - b) / (x_hi - x_lo), (d - c) / (2.0 * th), Z.min() - 0.05 * r,
             (q * Z.min() - Z.max()) / (q - 1.0))
    depth = Z - pz
    span = 10.0 * (r + float(depth.max()))
    # centred: the projected extremes sit symmetric about the free area's middle (and the
    # canvas' middle vertically); at the closest pose this is the one feasible position
    px = _centre(X, depth, (x_lo + x_hi) / 2.0, ((a + x_lo * pz) + (b + x_hi * pz)) / 2.0, span)
    py = _centre(Y, depth, 0.0, ((c + th * pz) + (d - th * pz)) / 2.0, span)
    position = R @ np.array([px, py, pz])
    z_mid = (Z.min() + Z.max()) / 2.0
    look_at = position + f * max(z_mid - pz, 1e-3)
    return CameraFit(position, look_at, np.asarray(up, np.float64), (u0, u1))


def in_view(points: np.ndarray, position: np.ndarray, wxyz: np.ndarray, fov: float, aspect: float,
            u_max: float = 1.0, u_min: float = 0.0) -> np.ndarray:
    """Per point: in front of the camera and on the canvas, between ``u_min`` and ``u_max``.

    Parameters
    ----------
    points : [n, 3].
    position, wxyz, fov, aspect : a viser camera (as :class:`viser.CameraHandle` reports it).
    u_max, u_min : right and left edges of the area that counts, as shares of the canvas width.

    Returns
    -------
    [n] bool.
    """
    uv, front = project_to_screen(np.asarray(points), position, wxyz, fov, aspect)
    eps = 1e-6
    return (front & (uv[:, 0] >= u_min - eps) & (uv[:, 0] <= u_max + eps) & (uv[:, 1] >= -eps)
            & (uv[:, 1] <= 1.0 + eps))
