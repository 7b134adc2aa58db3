"""Frame the data: a camera pose that shows every point, left of the GUI panel.

The viewer fits each client's camera to what it draws (states, prototype frames, proxies) when the client connects and whenever its projection changes,
like TensorBoard's projector or rerun do. viser's GUI panel floats over the right side of
the canvas, so the data is fitted into the part of the canvas left of it: the camera keeps
its viewing direction and is shifted sideways, so the data sits centred in the free area.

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


@dataclass(frozen=True)
class CameraFit:
    """A camera pose: where it is, what it looks at (viser's orbit centre), and its up."""

    position: np.ndarray  # [3]
    look_at: np.ndarray  # [3]
    up: np.ndarray  # [3]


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
    """Share of the canvas width left of the GUI panel (1 when the canvas is narrow)."""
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


def fit_camera(points: np.ndarray, fov: float, aspect: float, direction: np.ndarray | None = None,
               free: float = 1.0, up: tuple[float, float, float] = (0.0, 0.0, 1.0),
               margin: float = MARGIN) -> CameraFit:
    """The closest camera, looking along ``direction``, that sees every point left of the panel.

    "Zoom to fit" for the points themselves (not a sphere around them): every point must lie
    inside the frustum narrowed to the free area (and by ``margin``). In camera coordinates
    each side of the frustum is a linear constraint on the camera's position; the closest
    feasible position along the view direction, centred between the binding sides, is found
    in closed form.

    Parameters
    ----------
    points : [n, 3] what must be seen.
    fov : vertical field of view (radians).
    aspect : canvas width / height.
    direction : view direction to keep (default :data:`DEFAULT_DIRECTION`).
    free : share of the canvas width, from the left, the data may use (the rest is panel).
    up : world up (the scene's is +Z).
    margin : the frustum is narrowed by this factor: a little air around the data.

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
    x_lo = -th * aspect  # x/z at the canvas' left edge, and at the free area's right edge
    x_hi = x_lo + 2.0 * th * aspect * float(np.clip(free, 1e-3, 1.0))
    mid, half = (x_lo + x_hi) / 2.0, (x_hi - x_lo) / 2.0 / margin
    x_lo, x_hi, th = mid - half, mid + half, th / margin
    # x_lo <= (X - px) / (Z - pz) <= x_hi and |Y - py| <= th (Z - pz), for every point
    a, b = (X - x_lo * Z).min(), (X - x_hi * Z).max()
    c, d = (Y - th * Z).max(), (Y + th * Z).min()
    _, r = bounding_sphere(p)
    pz = min((a - b) / (x_hi - x_lo), (d - c) / (2.0 * th), Z.min() - 0.05 * r)
    px = ((a + x_lo * pz) + (b + x_hi * pz)) / 2.0  # centred between the binding sides
    py = ((c + th * pz) + (d - th * pz)) / 2.0
    position = R @ np.array([px, py, pz])
    z_mid = (Z.min() + Z.max()) / 2.0
    look_at = position + f * max(z_mid - pz, 1e-3)
    return CameraFit(position, look_at, np.asarray(up, np.float64))


def in_view(points: np.ndarray, position: np.ndarray, wxyz: np.ndarray, fov: float, aspect: float,
            u_max: float = 1.0) -> np.ndarray:
    """Per point: in front of the camera and on the canvas, left of ``u_max`` (0..1).

    Parameters
    ----------
    points : [n, 3].
    position, wxyz, fov, aspect : a viser camera (as :class:`viser.CameraHandle` reports it).
    u_max : right edge of the area that counts, as a share of the canvas width.

    Returns
    -------
    [n] bool.
    """
    uv, front = project_to_screen(np.asarray(points), position, wxyz, fov, aspect)
    eps = 1e-6
    return (front & (uv[:, 0] >= -eps) & (uv[:, 0] <= u_max + eps) & (uv[:, 1] >= -eps)
            & (uv[:, 1] <= 1.0 + eps))
