"""Cheaper CarRacing pixel observations: draw the track once per episode, warp per step.

Profiling CarRacing-v3 here, ~77 % of a step is ``_render_road`` drawing ~800 grass and road
polygons in Python onto a 1000x800 surface that is then scaled to 96x96. The track does not
move within an episode, so :class:`FastCarRacingPixels` draws background, grass and road once
per episode onto a world-aligned canvas and, per step, maps it into the view with one
``cv2.warpAffine`` (the same rotation, zoom and translation the stock renderer applies to every
vertex), draws the car and the indicator bar on a 200x160 canvas (the 1000x800 window at 1/5)
and area-resamples it to 96x96. Tiles whose colour changes when visited are redrawn.

Physics is untouched (rendering has no effect on the simulation), so the same seed and
actions give the same trajectory as the stock env; frames differ only by resampling
(``tests/agents/test_carracing_fast.py`` bounds the difference). Only the ``state_pixels`` render
(the observation) is replaced; ``rgb_array`` frames for people still come from the stock
renderer. Policies trained with it are evaluated on the stock env.
"""

from __future__ import annotations

import math

import cv2
import gymnasium as gym
import numpy as np
from gymnasium.envs.box2d import car_dynamics
from gymnasium.envs.box2d import car_racing as cr

F = 0.2  # canvas scale relative to the stock 1000x800 window
CANVAS_W, CANVAS_H = int(cr.WINDOW_W * F), int(cr.WINDOW_H * F)
R = F * cr.ZOOM * cr.SCALE  # world canvas pixels per world unit (= view scale after the intro)
SHIFT = 4  # fixed-point bits for sub-pixel polygon vertices
ONE = 1 << SHIFT


def _poly(points: np.ndarray, img: np.ndarray, color) -> None:
    pts = np.round(np.asarray(points, dtype=np.float64) * ONE).astype(np.int32)
    cv2.fillPoly(img, [pts], tuple(float(c) for c in color), lineType=cv2.LINE_AA, shift=SHIFT)


class FastCarRacingPixels(gym.Wrapper):
    """Replace CarRacing's ``state_pixels`` renderer by a cached-track warp (see module doc)."""

    def __init__(self, env: gym.Env):
        super().__init__(env)
        base = env.unwrapped
        if not isinstance(base, cr.CarRacing):
            raise TypeError(f"FastCarRacingPixels wraps CarRacing, got {type(base).__name__}")
        self._base = base
        self._stock_render = base._render
        base._render = self._render  # instance attribute: only this env is affected
        self._world: np.ndarray | None = None
        self._world_key: tuple[int, int] | None = None
        self._tile_colors: list[tuple] = []
        self._font = None
        self._text_cache: dict[str, np.ndarray] = {}

    # -- the static world -----------------------------------------------------------------
    def _to_world_px(self, pts) -> np.ndarray:
        return (np.asarray(pts, dtype=np.float64) + cr.PLAYFIELD) * R

    def _build_world(self) -> None:
        b = self._base
        size = int(math.ceil(2 * cr.PLAYFIELD * R)) + 1
        world = np.empty((size, size, 3), dtype=np.uint8)
        world[:] = np.asarray(b.bg_color, dtype=np.float64).round().astype(np.uint8)
        for x in range(-20, 20, 2):
            for y in range(-20, 20, 2):
                g = cr.GRASS_DIM
                quad = [(g * x + g, g * y), (g * x, g * y), (g * x, g * y + g), (g * x + g, g * y + g)]
                _poly(self._to_world_px(quad), world, b.grass_color)
        self._tile_colors = []
        for poly, color in b.road_poly:
            _poly(self._to_world_px(poly), world, [int(c) for c in color])
            self._tile_colors.append(tuple(int(c) for c in color))
        self._world = world
        self._world_key = (id(b.road_poly), len(b.road_poly))

    def _refresh_tiles(self) -> None:
        b = self._base
        for i, (poly, color) in enumerate(b.road_poly):
            c = tuple(int(v) for v in color)
            if c != self._tile_colors[i]:
                _poly(self._to_world_px(poly), self._world, c)
                self._tile_colors[i] = c

    # -- per step -------------------------------------------------------------------------
    def _view(self) -> tuple[float, float, float, float]:
        b = self._base
        angle = -b.car.hull.angle
        zoom = 0.1 * cr.SCALE * max(1 - b.t, 0) + cr.ZOOM * cr.SCALE * min(b.t, 1)
        sx, sy = -b.car.hull.position[0] * zoom, -b.car.hull.position[1] * zoom
        c, s = math.cos(angle), math.sin(angle)
        tx = cr.WINDOW_W / 2 + (sx * c - sy * s)
        ty = cr.WINDOW_H / 4 + (sx * s + sy * c)
        return angle, zoom, tx, ty

    def _world_to_canvas(self, angle: float, zoom: float, tx: float, ty: float) -> np.ndarray:
        """2x3 affine: world coordinates -> flipped canvas pixels."""
        c, s = math.cos(angle), math.sin(angle)
        A = F * zoom * np.array([[c, -s], [-(s), -c]])  # second row flipped (pygame flip)
        t = np.array([F * tx, CANVAS_H - F * ty])
        return np.hstack([A, t[:, None]])

    def _render(self, mode: str):
        if mode != "state_pixels":
            return self._stock_render(mode)
        b = self._base
        if "t" not in b.__dict__:
            return None
        if self._world is None or self._world_key != (id(b.road_poly), len(b.road_poly)):
            self._build_world()
        else:
            self._refresh_tiles()
        angle, zoom, tx, ty = self._view()
        M = self._world_to_canvas(angle, zoom, tx, ty)  # world -> canvas
        # world canvas pixel q = (p + PLAYFIELD) * R  =>  p = q / R - PLAYFIELD
        Mq = np.hstack([M[:, :2] / R, (M[:, 2] - M[:, :2] @ np.array([cr.PLAYFIELD, cr.PLAYFIELD]))[:, None]])
        canvas = cv2.warpAffine(self._world, Mq, (CANVAS_W, CANVAS_H), flags=cv2.INTER_LINEAR,
                                borderMode=cv2.BORDER_CONSTANT,
                                borderValue=(0.0, 0.0, 0.0))  # outside the playfield: black
        self._draw_car(canvas, M)
        self._draw_indicators(canvas)
        self._draw_reward(canvas)
        return cv2.resize(canvas, (cr.STATE_W, cr.STATE_H), interpolation=cv2.INTER_AREA)

    def _draw_car(self, canvas: np.ndarray, M: np.ndarray) -> None:
        car = self._base.car
        for obj in car.drawlist:
            for f in obj.fixtures:
                trans = f.body.transform
                path = np.array([tuple(trans * v) for v in f.shape.vertices])
                color = [int(c * 255) for c in obj.color]
                _poly(path @ M[:, :2].T + M[:, 2], canvas, color)
                if "phase" not in obj.__dict__:
                    continue
                a1, a2 = obj.phase, obj.phase + 1.2
                s1, s2, c1, c2 = math.sin(a1), math.sin(a2), math.cos(a1), math.cos(a2)
                if s1 > 0 and s2 > 0:
                    continue
                if s1 > 0:
                    c1 = np.sign(c1)
                if s2 > 0:
                    c2 = np.sign(c2)
                w, r, sz = car_dynamics.WHEEL_W, car_dynamics.WHEEL_R, car_dynamics.SIZE
                white = [(-w * sz, r * c1 * sz), (w * sz, r * c1 * sz), (w * sz, r * c2 * sz),
                         (-w * sz, r * c2 * sz)]
                white = np.array([tuple(trans * v) for v in white])
                _poly(white @ M[:, :2].T + M[:, 2], canvas, car_dynamics.WHEEL_WHITE)

    def _draw_indicators(self, canvas: np.ndarray) -> None:
        b = self._base
        W, H = CANVAS_W, CANVAS_H
        s, h = W / 40.0, H / 40.0
        _poly([(W, H), (W, H - 5 * h), (0, H - 5 * h), (0, H)], canvas, (0, 0, 0))

        def vertical(place, val):
            return [(place * s, H - (h + h * val)), ((place + 1) * s, H - (h + h * val)),
                    ((place + 1) * s, H - h), (place * s, H - h)]

        def horiz(place, val):
            return [(place * s, H - 4 * h), ((place + val) * s, H - 4 * h),
                    ((place + val) * s, H - 2 * h), (place * s, H - 2 * h)]

        def draw_if(value, pts, color):
            if abs(value) > 1e-4:
                _poly(pts, canvas, color)

        car = b.car
        speed = float(np.hypot(car.hull.linearVelocity[0], car.hull.linearVelocity[1]))
        draw_if(speed, vertical(5, 0.02 * speed), (255, 255, 255))
        for k, place, color in ((0, 7, (0, 0, 255)), (1, 8, (0, 0, 255)), (2, 9, (51, 0, 255)),
                                (3, 10, (51, 0, 255))):
            om = car.wheels[k].omega
            draw_if(om, vertical(place, 0.01 * om), color)
        ang = car.wheels[0].joint.angle
        draw_if(ang, horiz(20, -10.0 * ang), (0, 255, 0))
        av = car.hull.angularVelocity
        draw_if(av, horiz(30, -0.8 * av), (255, 0, 0))

    def _draw_reward(self, canvas: np.ndarray) -> None:
        text = f"{self._base.reward:04.0f}"
        img = self._text_cache.get(text)
        if img is None:
            import pygame

            if self._font is None:
                pygame.font.init()
                self._font = pygame.font.Font(pygame.font.get_default_font(), 42)
            surf = self._font.render(text, True, (255, 255, 255), (0, 0, 0))
            arr = np.transpose(pygame.surfarray.array3d(surf), (1, 0, 2))
            img = cv2.resize(arr, (max(1, round(arr.shape[1] * F)), max(1, round(arr.shape[0] * F))),
                             interpolation=cv2.INTER_AREA)
            if len(self._text_cache) > 2000:
                self._text_cache.clear()
            self._text_cache[text] = img
        cx, cy = 60 * F, (cr.WINDOW_H - cr.WINDOW_H * 2.5 / 40.0) * F
        h, w = img.shape[:2]
        x0, y0 = int(round(cx - w / 2)), int(round(cy - h / 2))
        x1, y1 = min(CANVAS_W, x0 + w), min(CANVAS_H, y0 + h)
        x0c, y0c = max(0, x0), max(0, y0)
        canvas[y0c:y1, x0c:x1] = img[y0c - y0:y1 - y0, x0c - x0:x1 - x0]
