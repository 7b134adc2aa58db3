"""Drive the viewer in headless Debian Chromium (software WebGL), for tests and screenshots."""

from __future__ import annotations

import time
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

import numpy as np

CHROMIUM = "/usr/bin/chromium"
FLAGS = ["--headless", "--no-sandbox", "--use-angle=swiftshader", "--enable-unsafe-swiftshader",
         "--disable-background-networking", "--disable-component-update", "--disable-sync",
         "--no-first-run"]
VIEWPORT = {"width": 1280, "height": 800}

SCENE_READY = ("() => window.__viserSceneTree && "
               "Object.keys(window.__viserSceneTree.getState()).includes('/states')")
CLICK_READY = "() => window.__viserPointer && window.__viserPointer.hasSceneClickFilter()"
TWO_FRAMES = "() => new Promise(r => requestAnimationFrame(() => requestAnimationFrame(() => r(true))))"


@contextmanager
def browser_page(scale: float = 1.0) -> Iterator[object]:
    """A page at :data:`VIEWPORT` CSS pixels; ``scale``: the device pixel ratio (2: a laptop's)."""
    from playwright.sync_api import sync_playwright

    with sync_playwright() as p:
        b = p.chromium.launch(executable_path=CHROMIUM, args=FLAGS)
        try:
            page = b.new_page(viewport=VIEWPORT, device_scale_factor=scale)
            yield page
        finally:
            b.close()


@contextmanager
def viewer_page(run: Path, scale: float = 1.0, start_fit: bool = True,
                **view: object) -> Iterator[tuple[object, object, object]]:
    """Serve ``run`` (``ViewConfig`` fields in ``view``), open it in a page at ``scale``, and
    yield ``(app, page, session)`` once the page's client session exists; stops the app."""
    from ppa_viewer.app.server import App, ViewConfig

    from .conftest import wait_for

    app = App(ViewConfig(run=run, port=0, **view), start_fit=start_fit)  # type: ignore[arg-type]
    try:
        with browser_page(scale) as page:
            open_viewer(page, app.url)
            wait_for(lambda: len(app.sessions) == 1, what="the browser's session")
            yield app, page, next(iter(app.sessions.values()))
    finally:
        app.stop()


def open_viewer(page, url: str, timeout_ms: int = 60_000) -> float:
    """Load the viewer and wait for the point cloud to be drawn; returns seconds taken."""
    t0 = time.perf_counter()
    page.goto(url)
    page.wait_for_function(SCENE_READY, timeout=timeout_ms)
    page.wait_for_function(CLICK_READY, timeout=timeout_ms)
    page.evaluate(TWO_FRAMES)
    return time.perf_counter() - t0


# The camera the page renders with, read from three.js (viser exposes its internals for E2E
# tests): position, orientation (xyzw), orbit target, vertical fov (degrees), aspect, canvas
# width, and the scene root's pose (viser turns three's Y-up world to its Z-up one there).
BROWSER_CAMERA = """() => {
  const m = window.__viserMutable, tree = window.__viserSceneTree;
  if (!m || !m.camera || !m.cameraControl || !tree) { return null; }
  const c = m.camera, root = tree.getState()[""] || {};
  const pose = (m.nodePoseData || {})[""] || {};
  return {position: c.position.toArray(), quaternion: c.quaternion.toArray(),
          target: m.cameraControl.getTarget(c.position.clone()).toArray(), fov: c.fov,
          aspect: c.aspect, width: m.canvas ? m.canvas.width : 0,
          root_wxyz: root.wxyz || [1, 0, 0, 0], root_position: pose.position || root.position || [0, 0, 0]};
}"""


@dataclass(frozen=True)
class BrowserCamera:
    """The page's own camera in viser's world and conventions (OpenCV: +Z forward, +Y down).

    The attributes mirror :class:`viser.CameraHandle`'s, so the projection helpers take either.
    The server's handle is not a witness of what the page shows: viser updates it at once when
    the server sets a pose, before the page has applied it.
    """

    position: np.ndarray  # [3]
    look_at: np.ndarray  # [3]
    wxyz: np.ndarray  # [4]
    fov: float  # vertical, radians
    aspect: float
    image_width: int


def _rot(wxyz) -> np.ndarray:
    w, x, y, z = np.asarray(wxyz, np.float64) / np.linalg.norm(wxyz)
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
                     [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
                     [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]])


def _wxyz(R: np.ndarray) -> np.ndarray:
    w = np.sqrt(max(1e-12, 1 + np.trace(R))) / 2
    return np.array([w, (R[2, 1] - R[1, 2]) / (4 * w), (R[0, 2] - R[2, 0]) / (4 * w),
                     (R[1, 0] - R[0, 1]) / (4 * w)])


def browser_camera(page) -> BrowserCamera | None:
    """The camera the page renders with now (``None`` before viser's scene is up)."""
    c = page.evaluate(BROWSER_CAMERA)
    if c is None:
        return None
    R_root, t_root = _rot(c["root_wxyz"]), np.asarray(c["root_position"], np.float64)
    qx, qy, qz, qw = c["quaternion"]
    R_cam = R_root.T @ _rot((qw, qx, qy, qz)) @ np.diag([1.0, -1.0, -1.0])  # three -> OpenCV camera
    return BrowserCamera(position=R_root.T @ (np.asarray(c["position"]) - t_root),
                         look_at=R_root.T @ np.asarray(c["target"]),  # as viser reports it
                         wxyz=_wxyz(R_cam), fov=float(np.deg2rad(c["fov"])), aspect=float(c["aspect"]),
                         image_width=int(c["width"]))


def camera_settled(session, page, timeout: float = 30.0) -> BrowserCamera:
    """Wait until the page's own camera is at the pose the server last fitted, and holds it.

    Returns that camera. Polls three.js (not the server's handle, which holds the fitted pose
    from the moment it is sent); "holds" is 5 samples 100 ms apart that agree.
    """
    t0, last, still, cam = time.monotonic(), None, 0, None
    while time.monotonic() - t0 < timeout:
        fit = session.last_fit
        cam = browser_camera(page)
        if cam is not None:
            pose = np.r_[cam.position, cam.look_at]
            near = fit is None or np.allclose(pose, np.r_[fit.position, fit.look_at], atol=1e-3)
            still = still + 1 if near and last is not None and np.allclose(pose, last, atol=1e-6) else 0
            if still >= 5:
                return cam
            last = pose
        time.sleep(0.1)
    raise AssertionError(f"the page's camera {cam} never settled at the fit {session.last_fit}")


def panel_free_area(page) -> tuple[float, float]:
    """The canvas-width interval beside viser's GUI panel, measured here from the page's boxes
    (not by the app's probe): the wider side of the panel, as shares of the canvas width."""
    from ppa_viewer.app.panel_probe import PANEL_MARK

    c = page.locator("canvas").last.bounding_box()
    p = page.locator(f"#{PANEL_MARK}").locator(
        "xpath=ancestor::div[contains(concat(' ', @class, ' '), ' mantine-Paper-root ')][1]").bounding_box()
    a = max(0.0, (p["x"] - c["x"]) / c["width"])
    b = min(1.0, (p["x"] + p["width"] - c["x"]) / c["width"])
    return (0.0, a) if a >= 1.0 - b else (b, 1.0)


def dismiss_notifications(page) -> None:
    """Hide viser's 'software WebGL' notice (and other toasts) so screenshots show the scene."""
    page.add_style_tag(content=".mantine-Notifications-root { display: none !important; }")


def screen_xy(session, i: int, page, cam=None) -> tuple[float, float]:
    """Pixel position of state ``i`` in the page, from the page's own camera (or ``cam``)."""
    from ppa_viewer.app.state import project_to_screen

    cam = cam or browser_camera(page)
    uv, front = project_to_screen(session.st.coords[i:i + 1], cam.position, cam.wxyz, cam.fov, cam.aspect)
    assert front[0]
    box = page.locator("canvas").first.bounding_box()
    return box["x"] + uv[0, 0] * box["width"], box["y"] + uv[0, 1] * box["height"]


def isolated_visible_point(session, cam, margin: float = 0.15) -> int:
    """A state near the screen centre whose nearest on-screen neighbour is far (an unambiguous click).

    ``cam``: the camera the page shows (:func:`browser_camera`) or a viser camera handle.
    """
    from ppa_viewer.app.state import project_to_screen

    uv, front = project_to_screen(session.st.coords, cam.position, cam.wxyz, cam.fov, cam.aspect)
    ok = front & (np.abs(uv - 0.5) < 0.5 - margin).all(1) & (uv[:, 0] < 0.62)  # left of the panel
    # not under a clickable prototype marker or proxy (a click there selects the prototype)
    nodes = [session.st.prototype_positions()]
    prox = session.st.proxy_positions()
    if prox is not None:
        nodes += list(prox)
    nuv, _ = project_to_screen(np.vstack(nodes), cam.position, cam.wxyz, cam.fov, cam.aspect)
    if len(nuv):
        ok &= np.linalg.norm(uv[:, None] - nuv[None], axis=2).min(1) > 0.05
    # nor under a prototype's frame (clickable too): outside the screen disc of its ball
    layout = session.draw.frame_layout()
    if layout is not None:
        from ppa_viewer.app.frame_layout import half_diagonal

        centres = layout[0][session.st.protos.valid]
        fuv, _ = project_to_screen(centres, cam.position, cam.wxyz, cam.fov, cam.aspect)
        depth = np.linalg.norm(centres - np.asarray(cam.position), axis=1)
        r = half_diagonal(layout[1], layout[2]) / (depth * 2 * np.tan(cam.fov / 2))  # of the height
        ok &= (np.linalg.norm(uv[:, None] - fuv[None], axis=2) > r[None] * 1.2 + 0.02).all(1)
    cand = np.flatnonzero(ok)
    d = np.linalg.norm(uv[cand, None] - uv[None, cand], axis=2) + np.eye(len(cand)) * 9
    return int(cand[np.argmax(d.min(1))])


def colour_fraction(png: np.ndarray, rgb, tol: int = 40) -> float:
    """Fraction of pixels within ``tol`` of ``rgb`` (per channel)."""
    return float((np.abs(png[..., :3].astype(int) - np.asarray(rgb)[None, None]) <= tol).all(-1).mean())


def shot_with_colours(page, path: Path, colours, timeout: float = 30.0,
                      width: int | None = 860, min_fraction: float = 1e-4) -> np.ndarray:
    """Screenshot to ``path`` once every colour in ``colours`` is drawn (left of ``width``).

    Software WebGL under load draws the first frames late (and the environment lighting
    settles after them), so a screenshot taken after a fixed wait may predate the points:
    take one until each colour covers ``min_fraction`` of the area, and fail with the
    fractions seen when that never happens.
    """
    t0, fr = time.monotonic(), []
    while True:
        page.screenshot(path=str(path))
        img = read_png(path)
        fr = [colour_fraction(img[:, :width], c) for c in colours]
        if img.std() > 10 and min(fr) > min_fraction:
            return img
        if time.monotonic() - t0 > timeout:
            raise AssertionError(f"after {timeout:.0f} s the screenshot {path.name} still lacks a "
                                 f"colour: fractions {[f'{f:.1e}' for f in fr]} (std {img.std():.1f})")
        page.wait_for_timeout(500)


def read_png(path: Path) -> np.ndarray:
    import cv2

    return cv2.cvtColor(cv2.imread(str(path), cv2.IMREAD_COLOR), cv2.COLOR_BGR2RGB)


def panel_image(page, label_prefix: str):
    """The GUI <img> just below the text ``label_prefix`` (a viser image element's label)."""
    lb = page.get_by_text(label_prefix).first.bounding_box()
    best, best_dy = None, 1e9
    for im in page.locator("img").all():
        bb = im.bounding_box()
        if bb and bb["y"] >= lb["y"] and abs(bb["x"] - lb["x"]) < 40 and bb["y"] - lb["y"] < best_dy:
            best, best_dy = im, bb["y"] - lb["y"]
    assert best is not None, f"no image under {label_prefix!r}"
    return best


def shown(page, text: str, timeout_ms: int = 30_000) -> None:
    """Wait until an element showing ``text`` is visible (viser keeps hidden copies of some)."""
    page.get_by_text(text).filter(visible=True).first.wait_for(timeout=timeout_ms)


def gui_input(page, handle):
    """The <input> of a viser GUI input (its label points at the input's uuid)."""
    uuid = handle._impl.uuid
    return page.locator(f'label[for="{uuid}"]').locator(
        "xpath=ancestor::*[.//input][1]").locator("input").first


def scene_pixel(page, xyz: np.ndarray, cam) -> tuple[float, float]:
    """Pixel position in the page of the scene point ``xyz`` seen by ``cam``."""
    from ppa_viewer.app.state import project_to_screen

    uv, front = project_to_screen(np.asarray(xyz, np.float64)[None], cam.position, cam.wxyz,
                                  cam.fov, cam.aspect)
    assert front[0]
    box = page.locator("canvas").first.bounding_box()
    return box["x"] + uv[0, 0] * box["width"], box["y"] + uv[0, 1] * box["height"]


def clear_frame(s, cam) -> int:
    """The prototype whose frame centre is nearest the camera (nothing drawn in front of it)."""
    ks = sorted(s.draw.frame_handles)
    d = [np.linalg.norm(np.asarray(s.draw.frame_handles[k].position) - cam.position) for k in ks]
    return ks[int(np.argmin(d))]


def shoot_docs(run: Path, out: Path, port: int = 0, prefix: str = "viewer") -> list[Path]:
    """Screenshots of a real run for the docs: load, click, greyed class, embedding, gallery, export."""
    from ppa_viewer.app.export import client_scene_html
    from ppa_viewer.app.server import App, ViewConfig

    out.mkdir(parents=True, exist_ok=True)
    shots: list[Path] = []
    app = App(ViewConfig(run=run, port=port, point_size=0.025, patches=40))
    try:
        with browser_page() as page:
            open_viewer(page, app.url)
            t0 = time.monotonic()
            while not app.sessions and time.monotonic() - t0 < 10:
                time.sleep(0.05)
            s = next(iter(app.sessions.values()))
            dismiss_notifications(page)
            page.wait_for_timeout(3000)  # lighting/environment settle after the first frame

            def snap(name: str) -> None:
                page.wait_for_timeout(700)
                shots.append(out / name.replace("viewer", prefix, 1))
                page.screenshot(path=str(shots[-1]))

            snap("viewer_loaded.png")
            i = isolated_visible_point(s, browser_camera(page))
            page.mouse.click(*screen_xy(s, i, page))
            page.get_by_text(f"state {i}:").first.wait_for(timeout=10_000)
            snap("viewer_click.png")
            page.get_by_text("View", exact=True).click()
            page.get_by_text(s.st.data.ds.class_names[0], exact=True).last.click()
            snap("viewer_greyed.png")
            page.get_by_text(s.st.data.ds.class_names[0], exact=True).last.click()
            page.get_by_text("Prototypes", exact=True).click()
            snap("viewer_gallery.png")
            if "embedding" in s.st.data.spaces:
                page.get_by_text("View", exact=True).click()
                s.gui_space.value = "embedding"
                page.get_by_text("Apply projection").click()
                t0 = time.monotonic()
                while s.st.space != "embedding" and time.monotonic() - t0 < 120:
                    time.sleep(0.1)
                snap("viewer_embedding.png")
            html = out / "viewer_export.html"
            html.write_text(client_scene_html(app.server, s.client, s.redraw))
            page.goto(html.as_uri())
            dismiss_notifications(page)
            page.wait_for_timeout(6000)
            shots.append(out / f"{prefix}_export_html.png")
            page.screenshot(path=str(shots[-1]))
            html.unlink()
    finally:
        app.stop()
    return shots


if __name__ == "__main__":
    import sys

    for p in shoot_docs(Path(sys.argv[1]), Path(sys.argv[2]), prefix=(sys.argv[3:] or ["viewer"])[0]):
        print(p)
