"""In headless Chromium: a continuous colouring with its colour bar, CartPole's PCA framed
without huge near spheres, and the Live tab on one row, playing and stopping CartPole."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest

from .browser import (
    CHROMIUM,
    camera_settled,
    dismiss_notifications,
    shot_with_colours,
    viewer_page,
)
from .conftest import wait_for
from .test_view_fit import _framed, framing_report

SHOTS = Path(__file__).parent / "screenshots"
POLICY = Path(__file__).resolve().parents[2] / "assets" / "policies" / "CartPole-v1"

pytestmark = [pytest.mark.slow,
              pytest.mark.skipif(not os.path.exists(CHROMIUM), reason=f"{CHROMIUM} is not installed "
                                 "(apt-get install chromium): no real-browser test")]


@pytest.fixture(scope="module")
def cartpole_run(tmp_path_factory) -> Path:
    if not POLICY.exists():
        pytest.skip("the shipped CartPole policy is missing")
    from core.data.dataset import CollectConfig, collect_run
    from ppa_viewer.app.synthetic import write_standin_discovery

    run = tmp_path_factory.mktemp("cartpole")
    collect_run(CollectConfig(policy=POLICY, out=run, steps=1200, n_envs=4, progress=False))
    write_standin_discovery(run, n_patches=64)
    return run


def test_time_colouring_with_its_colour_bar(syn_run) -> None:
    from ppa_viewer.app.colouring import COLOURINGS, VIRIDIS

    SHOTS.mkdir(exist_ok=True)
    with viewer_page(syn_run, projection="pca", point_size=0.03, patches=5) as (app, page, s):
        dismiss_notifications(page)
        page.get_by_text("View", exact=True).click()
        s.colour.gui_by.value = COLOURINGS["time"]
        page.get_by_text("time in episode (step / length)").first.wait_for(timeout=30_000)
        # the bar's ends: the range of step / length (0 .. 49/50 in the synthetic run)
        page.get_by_text("0.98", exact=True).first.wait_for(timeout=10_000)
        # the states are drawn in the ramp's dark and bright ends
        shot_with_colours(page, SHOTS / "colour_time.png", [VIRIDIS[0], VIRIDIS[-1]])


def test_exported_page_opens_with_its_title_and_legend(syn_run, tmp_path) -> None:
    from .browser import browser_page

    SHOTS.mkdir(exist_ok=True)
    with viewer_page(syn_run, projection="pca", point_size=0.03, patches=5) as (app, page, s):
        s.colour.gui_by.value = "time in episode"
        wait_for(lambda: s.colour.current is not None, what="the time colouring")
        html = tmp_path / "scene.html"
        html.write_text(s.export.html())
        title = f"PPA Viewer · Synthetic-v0 · {s.st.data.n} states · z PCA"
    with browser_page() as page:  # from disk, no server
        page.goto(html.as_uri())
        dismiss_notifications(page)
        assert page.title() == title
        page.get_by_text(title).first.wait_for(timeout=30_000)
        for text in ("action 0", "action 2", "time in episode (step / length)", "local patch (PCA plane)"):
            assert page.get_by_text(text).first.is_visible()
        page.wait_for_function("() => window.__viserSceneTree && Object.keys("
                               "window.__viserSceneTree.getState()).includes('/states')", timeout=60_000)
        page.wait_for_timeout(3000)
        page.screenshot(path=str(SHOTS / "export_html.png"))


def test_cartpole_pca_is_framed_without_huge_near_states(cartpole_run) -> None:
    from ppa_viewer.app.camera import DEPTH_RATIO

    with viewer_page(cartpole_run, projection="pca", patches=64) as (app, page, s):
        dismiss_notifications(page)
        wait_for(lambda: s.panel_free is not None, what="the page's panel measurement")
        wait_for(lambda: s.last_fit.free == s.panel_free, what="the fit into the measured area")
        cam = camera_settled(s, page)
        assert _framed(s, cam), f"the page's camera leaves points out: {framing_report(s, cam)}"
        f = (cam.look_at - cam.position) / np.linalg.norm(cam.look_at - cam.position)
        depth = (s.draw.extent_points() - cam.position) @ f
        assert depth.max() / depth.min() <= DEPTH_RATIO * 1.01  # near states not drawn huge
        page.wait_for_timeout(2000)
        shot_with_colours(page, SHOTS / "cartpole_pca.png", s.st.palette[:s.st.data.ds.n_classes])


def test_live_tab_on_one_row_plays_and_stops(cartpole_run) -> None:
    with viewer_page(cartpole_run, projection="pca", patches=10, policy=POLICY) as (app, page, s):
        dismiss_notifications(page)
        tabs = [page.get_by_role("tab", name=n).first.bounding_box()
                for n in ("State", "View", "Prototypes", "Export", "Live")]
        assert len({round(b["y"]) for b in tabs}) == 1, f"the tabs wrap: {[b['y'] for b in tabs]}"
        page.get_by_role("tab", name="Live").first.click()
        s.live.fps = 8.0
        page.get_by_text("Play episode").click()
        page.get_by_text("black box acts:").first.wait_for(timeout=60_000)
        wait_for(lambda: len(s.live.trail) >= 12, timeout=60, what="a dozen live steps")
        page.get_by_text("live agent and its trail").first.wait_for(timeout=10_000)  # its legend entry
        page.wait_for_timeout(800)
        page.screenshot(path=str(SHOTS / "live.png"))
        page.get_by_text("Stop", exact=True).click()
        page.get_by_text("stopped by the user").first.wait_for(timeout=30_000)
        assert s.live.reason == "user"
