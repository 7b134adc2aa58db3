"""End to end in headless Chromium: the app loads, connects, and a click shows that point's frame."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest

from .browser import (
    CHROMIUM,
    camera_settled,
    colour_fraction,
    dismiss_notifications,
    isolated_visible_point,
    panel_free_area,
    panel_image,
    read_png,
    screen_xy,
    shot_with_colours,
    viewer_page,
)
from .conftest import wait_for
from .test_view_fit import _framed, framing_report

SHOTS = Path(__file__).parent / "screenshots"
LOOK = {"point_size": 0.03, "patches": 10}  # big points, few patches: easy to see and click

pytestmark = [pytest.mark.slow,
              pytest.mark.skipif(not os.path.exists(CHROMIUM), reason=f"{CHROMIUM} is not installed "
                                 "(apt-get install chromium): no real-browser test")]


def test_click_in_browser_shows_the_points_frame(syn_run, tmp_path) -> None:
    SHOTS.mkdir(exist_ok=True)
    with viewer_page(syn_run, projection="pca", **LOOK) as (app, page, s):
        dismiss_notifications(page)
        # the page measured its panel, as this test measures it from the page's boxes
        wait_for(lambda: s.panel_free is not None, what="the page's panel measurement")
        assert s.panel_free == pytest.approx(panel_free_area(page), abs=0.003)
        # ... and the server fitted the camera into it (once the page showed the first fit)
        wait_for(lambda: s.last_fit.free == s.panel_free, what="the fit into the measured area")
        # the camera the page renders with (read from three.js) frames every drawn point
        cam = camera_settled(s, page)  # the page's camera is at the fitted pose ...
        assert _framed(s, cam), f"the page's camera leaves points out: {framing_report(s, cam)}"
        # ... and what the page reported back agrees (orientation, lens, canvas)
        srv = s.client.camera
        assert abs(float(np.dot(cam.wxyz, srv.wxyz))) == pytest.approx(1.0, abs=1e-5)
        assert (cam.fov, cam.aspect, cam.image_width) == pytest.approx((srv.fov, srv.aspect,
                                                                        srv.image_width), rel=1e-4)
        # every class colour is on screen (waits for software WebGL to draw them)
        shot_with_colours(page, SHOTS / "loaded.png", s.st.palette[:s.st.data.ds.n_classes])

        i = isolated_visible_point(s, cam)
        x, y = screen_xy(s, i, page, cam)
        page.mouse.click(x, y)
        wait_for(lambda: s.st.selected == i, what=f"the click to select state {i}")
        page.get_by_text(f"state {i}:").first.wait_for(timeout=30_000)
        page.wait_for_timeout(500)
        page.screenshot(path=str(SHOTS / "clicked.png"))
        # the panel's frame is that state's frame: the <img> shows its class colour and
        # matches the stored JPEG
        frame_el = panel_image(page, f"state {i}:")
        frame_el.screenshot(path=str(tmp_path / "frame.png"))
        shown = read_png(tmp_path / "frame.png")
        want = s.st.data.ds.frame(i)
        import cv2

        shown = cv2.resize(shown, want.shape[1::-1], interpolation=cv2.INTER_AREA)
        assert np.abs(shown.astype(int) - want.astype(int)).mean() < 25
        lab = int(s.st.data.ds.labels[i])
        assert colour_fraction(shown, s.st.palette[lab]) > 0.3
        wait_for(lambda: s.timings, what="the click timing")  # speed: benchmarks/viewer.py

        # shift-drag a box over the centre: the server selects what the box covers, and
        # the Export tab's button downloads it as CSV
        page.keyboard.down("Shift")
        page.mouse.move(300, 200)
        page.mouse.down()
        page.mouse.move(500, 400, steps=8)
        page.mouse.move(700, 600, steps=8)
        page.mouse.up()
        page.keyboard.up("Shift")
        wait_for(lambda: len(s.selection) > 0, what="a box selection from the browser")
        page.get_by_text("Export", exact=True).click()
        with page.expect_download(timeout=30_000) as dl:
            page.get_by_text("Download selection (CSV)").click()
        text = Path(dl.value.path()).read_text()
        ids = [int(r.split(",")[0]) for r in text.strip().splitlines()[1:]]
        assert text.startswith("id,class,class_name,action,episode,step") and ids == list(s.selection)
        page.screenshot(path=str(SHOTS / "selected.png"))
        page.get_by_text("Prototypes", exact=True).click()
        page.wait_for_timeout(1000)
        page.screenshot(path=str(SHOTS / "gallery.png"))
        page.get_by_text("View", exact=True).click()
        lab = page.get_by_text("UMAP neighbours", exact=True).first.bounding_box()
        assert lab is not None and lab["height"] < 24, "the slider's label wraps"


def test_umap_swaps_in_while_the_page_is_open(syn_run, tmp_path) -> None:
    """The page shows PCA with a 'UMAP fitting…' notice, then the UMAP layout, clickable."""
    import shutil

    SHOTS.mkdir(exist_ok=True)
    run = shutil.copytree(syn_run, tmp_path / "run", ignore=shutil.ignore_patterns("cache"))
    with viewer_page(run, start_fit=False, projection="umap", **LOOK) as (app, page, s):
        page.get_by_text("UMAP fitting…").first.wait_for(timeout=30_000)
        page.get_by_text("View", exact=True).click()
        page.wait_for_timeout(2000)
        page.screenshot(path=str(SHOTS / "umap_fitting.png"))
        pca = s.st.coords.copy()
        before = s.last_fit
        app.fit.start()
        page.get_by_text("UMAP ready").first.wait_for(timeout=300_000)
        assert s.st.params.method == "umap" and not np.allclose(s.st.coords, pca, atol=1e-2)
        wait_for(lambda: s.last_fit is not before, what="the camera refitted to UMAP")
        cam = camera_settled(s, page)
        assert _framed(s, cam), f"the camera was not refitted to UMAP: {framing_report(s, cam)}"
        # the new layout is drawn in every class colour
        shot_with_colours(page, SHOTS / "umap_swapped.png", s.st.palette[:s.st.data.ds.n_classes])
        dismiss_notifications(page)
        i = isolated_visible_point(s, cam)
        page.mouse.click(*screen_xy(s, i, page, cam))
        wait_for(lambda: s.st.selected == i, what=f"a click on state {i} after the swap")
        page.get_by_text("State", exact=True).first.click()  # the panel's tab (View is open)
        page.get_by_text(f"state {i}:").first.wait_for(timeout=30_000)
        # back to PCA from the View tab: the camera is refitted to the PCA layout
        page.get_by_text("View", exact=True).click()
        s.gui_method.value = "pca"
        wait_for(lambda: s.gui_nn.disabled, what="UMAP sliders greyed out under PCA")
        before = s.last_fit
        page.get_by_text("Apply projection").click()
        wait_for(lambda: s.st.params.method == "pca", what="PCA after UMAP")
        # the pose is set after the new layout is drawn: wait for it, not for a fixed time
        wait_for(lambda: s.last_fit is not before, what="the camera refitted to PCA")
        cam = camera_settled(s, page)
        assert _framed(s, cam), f"the camera was not refitted to PCA: {framing_report(s, cam)}"
        page.screenshot(path=str(SHOTS / "pca_after_umap.png"))


def test_a_hidpi_page_is_framed_beside_its_panel(syn_run) -> None:
    """At a device pixel ratio of 2 viser reports the canvas 2560 px wide for 1280 CSS px:
    a fit from that width alone would put states under the panel; the page's measurement
    of its panel keeps every point beside it."""
    from ppa_viewer.app.camera import fit_camera, free_fraction, in_view

    with viewer_page(syn_run, scale=2.0, projection="pca", **LOOK) as (app, page, s):
        wait_for(lambda: s.panel_free is not None, what="the page's panel measurement")
        free = panel_free_area(page)
        assert s.panel_free == pytest.approx(free, abs=0.003)
        wait_for(lambda: s.last_fit.free == s.panel_free, what="the fit into the measured area")
        cam = camera_settled(s, page)
        assert cam.image_width == 2560 and s.client.camera.image_width == 2560
        assert _framed(s, cam), f"states under the panel: {framing_report(s, cam)}"
        # what the width alone would have done: points under the panel
        guess = fit_camera(s.draw.extent_points(), cam.fov, cam.aspect, cam.look_at - cam.position,
                           free=free_fraction(cam.image_width))
        from .test_state import _look_at_wxyz

        wxyz = _look_at_wxyz(guess.position, guess.look_at)
        assert not in_view(s.draw.extent_points(), guess.position, wxyz, cam.fov, cam.aspect,
                           free[1], free[0]).all()


def test_a_panel_dragged_to_the_left_frames_the_data_on_the_right(syn_run) -> None:
    """viser's floating panel can be dragged by its title bar: the page measures it anew,
    and the next projection change frames the data in the free area on the right."""
    with viewer_page(syn_run, projection="pca", **LOOK) as (app, page, s):
        dismiss_notifications(page)  # the top-left WebGL notice would catch the clicks
        wait_for(lambda: s.panel_free is not None and s.panel_free[0] == 0.0,
                 what="the panel measured on the right")
        wait_for(s._warmed.is_set, timeout=10, what="the page saying it drew the states")
        title = page.get_by_text("PPA Viewer", exact=True).first.bounding_box()
        x, y = title["x"] + title["width"] / 2, title["y"] + title["height"] / 2
        page.mouse.move(x, y)
        page.mouse.down()
        page.mouse.move(x - 400, y, steps=10)
        page.mouse.move(x - 860, y, steps=10)
        page.mouse.up()
        # the page's probe reports where the panel came to rest (as this test measures it),
        # not a position it passed during the drag
        def measured_at_rest() -> bool:
            free = panel_free_area(page)
            return free[0] > 0.0 and s.panel_free == pytest.approx(free, abs=0.003)

        wait_for(measured_at_rest, what="the dragged panel measured where it rests")
        assert s.panel_free[1] == 1.0
        page.get_by_text("View", exact=True).click()
        before = s.last_fit
        page.get_by_text("Apply projection").click()
        wait_for(lambda: s.last_fit is not before, what="the refit after Apply")
        assert s.last_fit.free == s.panel_free
        cam = camera_settled(s, page)
        assert _framed(s, cam), f"states under the dragged panel: {framing_report(s, cam)}"
        page.screenshot(path=str(SHOTS / "panel_left.png"))
