"""Where a prototype's frame goes: clear of the cloud, facing the camera.

A frame stood on its marker sits inside the cloud (PCA) or edge-on to the camera (a flat
UMAP seen from the side). So each frame faces the camera (its orientation is the camera's,
set anew as the camera moves) and is moved out of the cloud along the ray from the cloud's
centre through its prototype, a leader line joining it to its marker. A camera-facing frame
of half-diagonal ``a`` turns inside the ball of radius ``a`` around its centre, so the frame
is clear whatever the camera does when that ball holds no state and meets no other frame's::

    centre_k = m + u_k t_k,   u_k = (x_k - m) / ||x_k - m||    (m: the states' mean)
    t_k      = the least ||x_k - m|| + a + j a / 2 (j = 0, 1, ...) with
               min_i ||centre_k - s_i|| >= a + gap  and  min_{l<k} ||centre_k - centre_l|| >= 2a + gap

(frames placed in prototype order). The naive twin is in ``tests/viewer/test_prototypes.py``.
"""

from __future__ import annotations

import numpy as np

FRAME_GAP = 0.02  # scene units between a frame's ball and the nearest state or frame


def half_diagonal(w: float, h: float) -> float:
    """The radius of the ball a ``w`` x ``h`` frame turns in about its centre."""
    return float(np.hypot(w, h) / 2)


def frame_centres(states: np.ndarray, anchors: np.ndarray, a: float, gap: float = FRAME_GAP,
                  max_steps: int = 400) -> np.ndarray:
    """Centres of frames of half-diagonal ``a`` for prototypes at ``anchors``, clear of
    ``states`` and of each other (see the module). float64 ``[K, 3]``.

    Parameters
    ----------
    states : ndarray [n, 3]
        Scene positions of every state.
    anchors : ndarray [K, 3]
        Scene positions of the prototypes (their markers).
    a : float
        Half-diagonal of a frame (:func:`half_diagonal`).
    gap : float
        Clearance beyond ``a``.
    max_steps : int
        Steps of ``a / 2`` tried outwards before giving up (the last one is kept).
    """
    S = np.asarray(states, np.float64)
    X = np.asarray(anchors, np.float64)
    m = S.mean(0) if len(S) else np.zeros(3)
    out = np.zeros((len(X), 3))
    rel = S - m  # only states within a + gap of a ray's line can be within it of a centre
    rel2 = (rel ** 2).sum(1)
    for k, x in enumerate(X):
        d = x - m
        r = float(np.linalg.norm(d))
        u = d / r if r > 1e-9 else np.array([0.0, 0.0, 1.0])
        along = rel @ u
        near = S[rel2 - along ** 2 < (a + gap) ** 2]
        for j in range(max_steps):
            c = m + u * (r + a + j * a / 2)
            clear = len(near) == 0 or float(np.sqrt(((near - c) ** 2).sum(1)).min()) >= a + gap
            if clear and k:
                clear = float(np.sqrt(((out[:k] - c) ** 2).sum(1)).min()) >= 2 * a + gap
            if clear:
                break
        out[k] = c
    return out


def ball_box(centre: np.ndarray, a: float) -> np.ndarray:
    """The 8 corners of the cube around a frame's ball (what the camera fit must see). [8, 3]"""
    signs = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)], float)
    return np.asarray(centre, np.float64) + a * signs
