"""Drive the viewer in headless Debian Chromium (software WebGL), for tests and screenshots."""

from __future__ import annotations

import time
from collections.abc import Iterator
from contextlib import contextmanager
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
def browser_page() -> Iterator[object]:
    from playwright.sync_api import sync_playwright

    with sync_playwright() as p:
        b = p.chromium.launch(executable_path=CHROMIUM, args=FLAGS)
        try:
            page = b.new_page(viewport=VIEWPORT)
            yield page
        finally:
            b.close()


def open_viewer(page, url: str, timeout_ms: int = 60_000) -> float:
    """Load the viewer and wait for the point cloud to be drawn; returns seconds taken."""
    t0 = time.perf_counter()
    page.goto(url)
    page.wait_for_function(SCENE_READY, timeout=timeout_ms)
    page.wait_for_function(CLICK_READY, timeout=timeout_ms)
    page.evaluate(TWO_FRAMES)
    return time.perf_counter() - t0


def camera_settled(session, timeout: float = 15.0) -> None:
    """Wait until the browser reports the camera pose the server last fitted, and holds it."""
    fit = session.last_fit
    cam = session.client.camera
    t0, last, still = time.monotonic(), None, 0
    while time.monotonic() - t0 < timeout:
        pose = np.r_[cam.position, cam.look_at]
        near = fit is None or np.allclose(pose, np.r_[fit.position, fit.look_at], atol=1e-3)
        still = still + 1 if last is not None and np.allclose(pose, last) and near else 0
        if still >= 5:
            return
        last = pose
        time.sleep(0.1)
    raise AssertionError(f"the browser's camera {cam.position} never settled at the fit {fit}")


def dismiss_notifications(page) -> None:
    """Hide viser's 'software WebGL' notice (and other toasts) so screenshots show the scene."""
    page.add_style_tag(content=".mantine-Notifications-root { display: none !important; }")


def screen_xy(session, i: int, page) -> tuple[float, float]:
    """Pixel position of state ``i`` in the page, from the client's camera as the server sees it."""
    from ppa_viewer.app.state import project_to_screen

    cam = session.client.camera
    uv, front = project_to_screen(session.st.coords[i:i + 1], cam.position, cam.wxyz, cam.fov, cam.aspect)
    assert front[0]
    box = page.locator("canvas").first.bounding_box()
    return box["x"] + uv[0, 0] * box["width"], box["y"] + uv[0, 1] * box["height"]


def isolated_visible_point(session, margin: float = 0.15) -> int:
    """A state near the screen centre whose nearest on-screen neighbour is far (an unambiguous click)."""
    from ppa_viewer.app.state import project_to_screen

    cam = session.client.camera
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
    cand = np.flatnonzero(ok)
    d = np.linalg.norm(uv[cand, None] - uv[None, cand], axis=2) + np.eye(len(cand)) * 9
    return int(cand[np.argmax(d.min(1))])


def colour_fraction(png: np.ndarray, rgb, tol: int = 40) -> float:
    """Fraction of pixels within ``tol`` of ``rgb`` (per channel)."""
    return float((np.abs(png[..., :3].astype(int) - np.asarray(rgb)[None, None]) <= tol).all(-1).mean())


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
            i = isolated_visible_point(s)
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
