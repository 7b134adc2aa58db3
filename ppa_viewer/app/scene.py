"""Draw a :class:`ViewerState` into one client's viser scene.

Scene tree::

    /states                      point cloud of all states (class colours, greyed classes)
    /patches/class_<c>           translucent local-PCA discs of patches anchored in class c
    /prototypes/<k>/marker       grounded prototype k (clickable icosphere)
    /prototypes/<k>/frame        its frame, clear of the cloud, facing the camera (clickable)
    /prototypes/<k>/leader       the line from the marker to its frame
    /prototypes/<k>/theta_q      learned proxy (ppa set only), /theta_m its momentum twin
    /prototypes/<k>/arrows       theta_q -> theta_m -> prototype
    /selection/point, /outline   the clicked state (bright, dark-rimmed); /nearest its prototype
    /selection/box               states picked with shift-drag
    /trajectory/line, /current   the clicked state's episode and the step being shown
    /live/agent, /live/trail     the live agent's position and recent path
    /curation/marked/<row>       states marked as prototypes in the Curate tab (curate.py)
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import viser

from ppa_viewer.app.frame_layout import ball_box, frame_centres, half_diagonal
from ppa_viewer.app.state import ViewerState

FRAME_W = 0.36
TRAJ_WINDOW = 15  # steps either side of the shown state drawn bold
# viser draws images OpenCV-style (rows along local +Y, seen from local -Z), as its camera
# looks (+Z forward, +Y down): an image turned as the camera is faces it, upright. Before the
# camera is known, a quarter turn of -90 degrees about X stands it up, readable from -Y
UP_WXYZ = (np.sqrt(0.5), -np.sqrt(0.5), 0.0, 0.0)
FRAME_BORDER = 5  # pixels of class colour around a frame (:func:`framed`)


# three.js's MeshStandardMaterial (viser's default) takes 3-4 s to compile in software WebGL
# (SwiftShader: a headless or GPU-less browser), on the page's main thread before the first
# frame; the toon material compiles at once and shades spheres and discs as clearly (#31)
MESH_MATERIAL = "toon3"
SELECTED_RGB = (255, 230, 0)  # the clicked state: bright yellow, in no class palette
OUTLINE_RGB = (20, 20, 20)  # ... with a dark outline (a larger back-facing shell)
NEAREST_RGB = (255, 200, 0)  # wire ring around the clicked state's nearest prototype
BOX_RGB = (10, 10, 10)  # states picked with shift-drag
CURRENT_RGB = (255, 255, 255)  # the trajectory's step being shown
LIVE_RGB = (230, 0, 120)  # the live agent and its trail: magenta
SELECTED_MIN_RADIUS = 0.045  # scene units (the cloud's RMS radius is 1)


def selected_radius(point_size: float) -> float:
    """Radius of the selected-state marker: well above a point's, never tiny."""
    return max(2.5 * point_size, SELECTED_MIN_RADIUS)


def frame_size(img_shape: tuple[int, ...]) -> tuple[float, float]:
    """Width and height (scene units) of a prototype frame of image shape ``img_shape``."""
    return FRAME_W, FRAME_W * img_shape[0] / img_shape[1]


def arrow_segments(path: np.ndarray, head: float = 0.03, spread: float = 0.5) -> np.ndarray:
    """Line segments drawing arrows along a polyline: each leg a shaft and a two-stroke head.

    ``path`` (P, 3): the points the arrows join, in order. Each leg ``a -> b`` gives its shaft
    ``a b`` and the strokes ``b, b - head * (d +- spread * n)``, with ``d`` the leg's unit
    direction and ``n`` a unit normal to it (in the horizontal plane where there is one).
    A leg of length zero gives its (empty) shaft only. Returns (3 (P - 1), 2, 3) float32.
    """
    segs = []
    for a, b in zip(path[:-1], path[1:]):
        segs.append((a, b))
        d = b - a
        ln = float(np.linalg.norm(d))
        if ln == 0.0:
            segs += [(b, b), (b, b)]
            continue
        d = d / ln
        n = np.cross(d, (0.0, 0.0, 1.0))
        if np.linalg.norm(n) < 1e-6:  # a vertical leg
            n = np.cross(d, (1.0, 0.0, 0.0))
        n = n / np.linalg.norm(n)
        h = min(head, 0.5 * ln)
        segs += [(b, b - h * (d + spread * n)), (b, b - h * (d - spread * n))]
    return np.asarray(segs, np.float32)  # (3 (P - 1), 2, 3)


def _darker(rgb: np.ndarray, f: float = 0.6) -> tuple[int, int, int]:
    return tuple(int(v * f) for v in rgb)  # type: ignore[return-value]


def framed(img: np.ndarray, rgb: np.ndarray, px: int = FRAME_BORDER) -> np.ndarray:
    """The frame with a border in its class colour (white frames vanish on a white scene)."""
    out = np.empty((img.shape[0] + 2 * px, img.shape[1] + 2 * px, 3), np.uint8)
    out[:] = np.asarray(rgb, np.uint8)
    out[px:-px, px:-px] = img
    return out


class SceneDrawer:
    """Owns the scene handles of one client; every method redraws one layer."""

    def __init__(self, scene: viser.SceneApi, st: ViewerState) -> None:
        self.scene = scene
        self.st = st
        self.cloud: viser.PointCloudHandle | None = None
        self.proto_handles: list[viser.SceneNodeHandle] = []
        self.patch_handles: list[viser.SceneNodeHandle] = []
        self.show_frames = True
        self.show_proxies = True
        self.show_markers = True
        self.on_proto_click: Callable[[int], object] | None = None
        self.frame_handles: dict[int, viser.ImageHandle] = {}  # prototype k -> its frame
        self.camera_wxyz: tuple[float, float, float, float] | None = None  # the frames face it
        self._layout: tuple[tuple, np.ndarray] | None = None  # frame_layout's last (key, centres)

    # -- states
    def draw_states(self) -> None:
        st = self.st
        self.cloud = self.scene.add_point_cloud(
            "/states", points=st.coords, colors=st.colors(), point_size=st.point_size,
            point_shape="circle", precision="float32")

    def update_colors(self) -> None:
        if self.cloud is not None:
            self.cloud.colors = self.st.colors()

    def update_point_size(self) -> None:
        if self.cloud is not None:
            self.cloud.point_size = self.st.point_size

    # -- patches
    def draw_patches(self, visible: bool, count: int) -> None:
        for h in self.patch_handles:
            h.remove()
        self.patch_handles = []
        if not visible:
            return
        for c, (verts, faces) in self.st.patch_discs(count).items():
            self.patch_handles.append(self.scene.add_mesh_simple(
                f"/patches/class_{c}", verts, faces, color=tuple(int(v) for v in self.st.palette[c]),
                opacity=0.3, side="double", cast_shadow=False, receive_shadow=False, material=MESH_MATERIAL))

    # -- prototypes
    def draw_prototypes(self) -> None:
        for h in self.proto_handles:
            h.remove()
        self.proto_handles = []
        self.frame_handles = {}
        st = self.st
        p = st.protos
        if p is None:
            return
        pos = st.prototype_positions()
        prox = st.proxy_positions() if self.show_proxies else None
        ds = st.data.ds
        layout = self.frame_layout()
        wxyz = self.camera_wxyz or UP_WXYZ
        for k in range(len(p)):
            if not p.valid[k]:
                continue
            col = st.palette[int(p.label[k]) % len(st.palette)]
            base = f"/prototypes/{k}"
            if self.show_markers:
                m = self.scene.add_icosphere(f"{base}/marker", radius=0.045, color=tuple(int(v) for v in col),
                                             subdivisions=2, position=pos[k], material=MESH_MATERIAL)
                self._bind_click(m, k)
                self.proto_handles.append(m)
            if layout is not None:
                centres, w, h = layout
                img = framed(ds.frame(int(p.index[k])), col)
                fr = self.scene.add_image(f"{base}/frame", img, w, h, format="jpeg", wxyz=wxyz,
                                          position=centres[k])
                self._bind_click(fr, k)
                self.frame_handles[k] = fr
                self.proto_handles += [fr, self.scene.add_line_segments(
                    f"{base}/leader", np.stack([pos[k], centres[k]])[None].astype(np.float32),
                    tuple(int(v) for v in col), thickness=1.5, thickness_units="screen")]
            if prox is not None and k < len(prox[0]) and not p.is_filled[k]:  # a filled one has no proxy
                q, mm = prox[0][k], prox[1][k]
                for name, xyz, f in (("theta_q", q, 0.45), ("theta_m", mm, 0.75)):
                    hnd = self.scene.add_icosphere(f"{base}/{name}", radius=0.025, color=_darker(col, f),
                                                   subdivisions=1, position=xyz, material=MESH_MATERIAL)
                    self._bind_click(hnd, k)
                    self.proto_handles.append(hnd)
                # line segments, not viser's arrows: their standard material takes seconds to
                # compile in software WebGL (see MESH_MATERIAL)
                self.proto_handles.append(self.scene.add_line_segments(
                    f"{base}/arrows", arrow_segments(np.stack([q, mm, pos[k]])), _darker(col, 0.5),
                    thickness=2.0, thickness_units="screen"))

    def frame_layout(self, frame_side: int | None = None
                     ) -> tuple[np.ndarray, float, float] | None:
        """``(centres [P, 3], w, h)`` of the prototype frames (:mod:`.frame_layout`), or
        ``None`` when none is drawn. ``frame_side``: see :meth:`extent_points`."""
        st = self.st
        p = st.protos
        if p is None or not p.valid.any() or not self.show_frames or not st.data.ds.has_frames:
            return None
        shape = ((frame_side, frame_side) if frame_side else
                 st.data.ds.frame(int(p.index[p.valid][0])).shape)
        w, h = frame_size((shape[0] + 2 * FRAME_BORDER, shape[1] + 2 * FRAME_BORDER))
        key = (id(st.coords), p.name, tuple(p.index.tolist()), w, h)  # a layout per projection
        if self._layout is None or self._layout[0] != key:
            centres = np.zeros((len(p), 3))
            centres[p.valid] = frame_centres(st.coords, st.prototype_positions()[p.valid],
                                             half_diagonal(w, h))
            self._layout = (key, centres)
        return self._layout[1], w, h

    def face_camera(self, wxyz: tuple[float, float, float, float]) -> None:
        """Turn every frame to the camera's orientation ``wxyz`` (viser's, OpenCV)."""
        wxyz = tuple(float(v) for v in wxyz)
        if self.camera_wxyz is not None and np.allclose(wxyz, self.camera_wxyz, atol=1e-4):
            return
        self.camera_wxyz = wxyz  # type: ignore[assignment]
        for h in self.frame_handles.values():
            h.wxyz = wxyz

    def extent_points(self, frame_side: int | None = None) -> np.ndarray:
        """Everything the camera must see: states, prototype frames' corners, proxies. [n, 3].

        ``frame_side``: frames taken as squares of this side (pixels) instead of reading one
        (a square of a frame's longest side holds the frame: the fit is a little looser).
        """
        st = self.st
        parts = [st.coords.astype(np.float64)]
        p = st.protos
        if p is not None and p.valid.any():
            pos = st.prototype_positions()[p.valid]
            parts.append(pos)
            layout = self.frame_layout(frame_side)
            if layout is not None:  # a frame turns with the camera inside its ball
                a = half_diagonal(layout[1], layout[2])
                parts += [ball_box(c, a) for c in layout[0][p.valid]]
            prox = st.proxy_positions() if self.show_proxies else None
            if prox is not None:
                parts += [prox[0], prox[1]]
        return np.vstack(parts)

    def _bind_click(self, handle: viser.SceneNodeHandle, k: int) -> None:
        @handle.on_click
        async def _(_: viser.SceneNodePointerEvent) -> None:
            if self.on_proto_click is not None:
                res = self.on_proto_click(k)
                if hasattr(res, "__await__"):
                    await res  # type: ignore[misc]

    # -- selection / trajectory
    def draw_selection(self, i: int | None, nearest: int | None) -> None:
        st = self.st
        if i is None:
            for name in ("point", "outline", "nearest"):
                self.scene.remove_by_name(f"/selection/{name}")
            return
        r = selected_radius(st.point_size)
        self.scene.add_icosphere("/selection/point", radius=r, color=SELECTED_RGB, subdivisions=3,
                                 position=st.coords[i], cast_shadow=False, material=MESH_MATERIAL)
        self.scene.add_icosphere("/selection/outline", radius=1.3 * r, color=OUTLINE_RGB,
                                 subdivisions=3, side="back", position=st.coords[i],
                                 cast_shadow=False, receive_shadow=False, material=MESH_MATERIAL)
        pos = st.prototype_positions()
        if nearest is not None and 0 <= nearest < len(pos):
            self.scene.add_icosphere("/selection/nearest", radius=0.075, color=NEAREST_RGB,
                                     wireframe=True, subdivisions=1, position=pos[nearest], material=MESH_MATERIAL)
        else:
            self.scene.remove_by_name("/selection/nearest")

    def draw_box_selection(self, rows: np.ndarray) -> None:
        if len(rows) == 0:
            self.scene.remove_by_name("/selection/box")
            return
        self.scene.add_point_cloud("/selection/box", points=self.st.coords[rows],
                                   colors=BOX_RGB, point_size=self.st.point_size * 1.5,
                                   point_shape="circle", precision="float32")

    def draw_trajectory(self, rows: np.ndarray | None, current: int | None) -> None:
        if rows is None or len(rows) < 2:
            self.scene.remove_by_name("/trajectory")
            return
        p = self.st.coords[rows]
        seg = np.stack([p[:-1], p[1:]], 1)
        cols = self.st.palette[self.st.data.ds.labels[rows[:-1]]].astype(np.float32)
        faint = (0.45 * cols + 0.55 * 255).astype(np.uint8)  # whole episode: thin and light
        self.scene.add_line_segments("/trajectory/line", seg, np.repeat(faint[:, None], 2, axis=1),
                                     thickness=1.0, thickness_units="screen")
        if current is not None and current in rows:  # the steps around the current one: bold
            at = int(np.flatnonzero(rows == current)[0])
            lo, hi = max(0, at - TRAJ_WINDOW), min(len(seg), at + TRAJ_WINDOW)
            if hi > lo:
                self.scene.add_line_segments(
                    "/trajectory/window", seg[lo:hi],
                    np.repeat(cols[lo:hi, None].astype(np.uint8), 2, axis=1), thickness=3.5,
                    thickness_units="screen")
        if current is not None:
            self.scene.add_icosphere("/trajectory/current", radius=0.03, color=CURRENT_RGB,
                                     subdivisions=2, position=self.st.coords[current], material=MESH_MATERIAL)

    def draw_live(self, trail: np.ndarray) -> None:
        if len(trail) == 0:
            self.scene.remove_by_name("/live")
            return
        self.scene.add_icosphere("/live/agent", radius=0.05, color=LIVE_RGB, subdivisions=2,
                                 position=trail[-1], material=MESH_MATERIAL)
        if len(trail) >= 2:
            seg = np.stack([trail[:-1], trail[1:]], 1).astype(np.float32)
            self.scene.add_line_segments("/live/trail", seg, LIVE_RGB, thickness=3.0,
                                         thickness_units="screen")

    def drawn(self) -> list[str]:
        """Names of the scene nodes this client has now (for the marker legend)."""
        # viser internal, pinned <1.2 in pyproject.toml
        return list(self.scene._handle_from_node_name)  # noqa: SLF001

    def redraw_all(self, patches_visible: bool, patch_count: int, selected: int | None,
                   nearest: int | None, traj_rows: np.ndarray | None, states: bool = True) -> None:
        if states:
            self.draw_states()
        self.draw_patches(patches_visible, patch_count)
        self.draw_prototypes()
        self.draw_selection(selected, nearest)
        self.draw_trajectory(traj_rows, selected)
