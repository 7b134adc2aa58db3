"""End to end in headless Chromium: the app loads, connects, and a click shows that point's frame."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest

from ppa_viewer.app.server import App, ViewConfig

from .browser import (
    CHROMIUM,
    browser_page,
    camera_settled,
    colour_fraction,
    dismiss_notifications,
    isolated_visible_point,
    open_viewer,
    panel_image,
    read_png,
    screen_xy,
)
from .conftest import wait_for
from .test_view_fit import _framed

SHOTS = Path(__file__).parent / "screenshots"

pytestmark = [pytest.mark.slow,
              pytest.mark.skipif(not os.path.exists(CHROMIUM), reason=f"{CHROMIUM} is not installed "
                                 "(apt-get install chromium): no real-browser test")]


def test_click_in_browser_shows_the_points_frame(syn_run, tmp_path) -> None:
    SHOTS.mkdir(exist_ok=True)
    app = App(ViewConfig(run=syn_run, port=0, projection="pca", point_size=0.03, patches=10))
    try:
        with browser_page() as page:
            open_viewer(page, app.url)
            wait_for(lambda: len(app.sessions) == 1, what="the browser's session")
            s = next(iter(app.sessions.values()))
            dismiss_notifications(page)
            page.wait_for_timeout(3000)  # the environment lighting settles after the first frame
            # the camera the browser reports back (its real pose) frames every drawn point
            camera_settled(s)  # the pose the browser reports back is the fitted one ...
            assert _framed(s), "the browser's camera leaves points out"  # ... and frames it all
            page.screenshot(path=str(SHOTS / "loaded.png"))
            img = read_png(SHOTS / "loaded.png")
            assert img.std() > 10, "blank screenshot"
            for c in range(s.st.data.ds.n_classes):  # every class colour is on screen
                assert colour_fraction(img[:, :860], s.st.palette[c]) > 1e-4, f"class {c} colour missing"

            i = isolated_visible_point(s)
            x, y = screen_xy(s, i, page)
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
    finally:
        app.stop()


def test_umap_swaps_in_while_the_page_is_open(syn_run, tmp_path) -> None:
    """The page shows PCA with a 'UMAP fitting…' notice, then the UMAP layout, clickable."""
    import shutil

    SHOTS.mkdir(exist_ok=True)
    run = shutil.copytree(syn_run, tmp_path / "run", ignore=shutil.ignore_patterns("cache"))
    app = App(ViewConfig(run=run, port=0, projection="umap", point_size=0.03, patches=10),
              start_fit=False)
    try:
        with browser_page() as page:
            open_viewer(page, app.url)
            wait_for(lambda: len(app.sessions) == 1, what="the browser's session")
            s = next(iter(app.sessions.values()))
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
            page.wait_for_timeout(1500)
            camera_settled(s)
            assert _framed(s), "the camera was not refitted to the UMAP layout"
            page.screenshot(path=str(SHOTS / "umap_swapped.png"))
            img = read_png(SHOTS / "umap_swapped.png")
            for c in range(s.st.data.ds.n_classes):  # the new layout is drawn in every class colour
                assert colour_fraction(img[:, :860], s.st.palette[c]) > 1e-4, f"class {c} colour missing"
            dismiss_notifications(page)
            i = isolated_visible_point(s)
            page.mouse.click(*screen_xy(s, i, page))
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
            page.wait_for_timeout(1500)
            camera_settled(s)
            assert _framed(s), "the camera was not refitted to PCA"
            page.screenshot(path=str(SHOTS / "pca_after_umap.png"))
    finally:
        app.stop()
