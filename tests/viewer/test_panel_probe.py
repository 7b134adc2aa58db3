"""The page's measurement of the GUI panel (panel_probe) replaces the width guess in the fit.

Client-free: :class:`WsClient` sends what the page's probe sends (a GuiUpdateMessage to the
hidden text input); the real page is in test_browser.py.
"""

from __future__ import annotations

import json

import numpy as np
import pytest

from ppa_viewer.app.camera import free_fraction
from ppa_viewer.app.panel_probe import PANEL_MARK, parse_drawn, parse_free, probe_js

from .conftest import wait_for
from .test_state import _look_at_wxyz
from .test_view_fit import _framed, _session


def test_parse_free_reads_what_the_probe_sends() -> None:
    assert parse_free(json.dumps({"u0": 0.0, "u1": 0.664})) == (0.0, 0.664)
    assert parse_free(json.dumps({"u0": 0.3, "u1": 1.0})) == (0.3, 1.0)  # the panel dragged left


def test_parse_free_uses_the_whole_canvas_beside_a_panel_that_leaves_almost_nothing() -> None:
    assert parse_free(json.dumps({"u0": 0.0, "u1": 0.05})) == (0.0, 1.0)


@pytest.mark.parametrize("text", ["", "nonsense", "[0, 1]", '"0.5"', '{"u0": 0}', '{"u1": 0.5}',
                                  '{"u0": 0.7, "u1": 0.3}', '{"u0": -0.1, "u1": 0.5}',
                                  '{"u0": 0, "u1": 1.5}', '{"u0": NaN, "u1": 0.5}',
                                  '{"u0": "a", "u1": 0.5}'])
def test_parse_free_ignores_anything_else(text: str) -> None:
    assert parse_free(text) is None


def test_parse_drawn_is_true_only_for_a_page_that_says_so() -> None:
    assert parse_drawn(json.dumps({"u0": 0.0, "u1": 0.6, "drawn": True}))
    for text in ["", "nonsense", "[1]", '"drawn"', '{"u0": 0, "u1": 1}', '{"drawn": false}',
                 '{"drawn": 1}', '{"drawn": "true"}']:
        assert not parse_drawn(text), text


def test_the_pw_net_is_warmed_when_the_page_has_drawn_not_before(served) -> None:
    """The PW-Net's torch import waits for the page's first frame (#31): a probe report
    without ``drawn`` leaves it alone, the one with it starts the load."""
    app, ws = served
    s = _session(app)
    assert not s._warmed.is_set()  # the timer (20 s) has not fired either
    ws.set(s._gui_probe, json.dumps({"u0": 0.0, "u1": 0.5, "drawn": False}))
    wait_for(lambda: s.panel_free == (0.0, 0.5), what="the first report")
    assert not s._warmed.is_set()
    ws.set(s._gui_probe, json.dumps({"u0": 0.0, "u1": 0.5, "drawn": True}))
    wait_for(s._warmed.is_set, what="the warm-up once drawn")
    wait_for(lambda: s.st.protos is None or s.st.protos.source in s.st._scorers,
             what="the PW-Net loaded")


def test_probe_js_names_its_input_and_the_panel_mark() -> None:
    js = probe_js("abc123")
    assert '"abc123"' in js and f'"{PANEL_MARK}"' in js and "%(" not in js


def test_a_measured_panel_refits_a_camera_still_at_its_fit(served) -> None:
    app, ws = served
    s = _session(app)
    wait_for(lambda: s.last_fit is not None, what="the fit on load")
    assert s.last_fit.free == pytest.approx((0.0, free_fraction(1280)))  # the guess, until measured
    ws.set(s._gui_probe, json.dumps({"u0": 0.0, "u1": 0.5}))
    wait_for(lambda: s.last_fit.free == (0.0, 0.5), what="the refit to the measured area")
    assert s.panel_free == (0.0, 0.5) and s.free_area() == (0.0, 0.5)
    assert _framed(s)
    cam = s.client.camera
    np.testing.assert_allclose(np.r_[cam.position, cam.look_at], np.r_[s.last_fit.position,
                                                                         s.last_fit.look_at])
    # the same measurement again changes nothing
    fit = s.last_fit
    ws.set(s._gui_probe, json.dumps({"u0": 0.0, "u1": 0.501}))
    wait_for(lambda: s._gui_probe.value.endswith("0.501}"), what="the second report")
    assert s.last_fit is fit


def test_a_camera_the_user_moved_is_not_refitted_by_a_measurement(served) -> None:
    app, ws = served
    s = _session(app)
    wait_for(lambda: s.last_fit is not None, what="the fit on load")
    fit, pos = s.last_fit, np.array([3.0, -2.5, 2.0])
    ws.camera(pos, _look_at_wxyz(pos, np.zeros(3)), 1.0)
    wait_for(lambda: np.allclose(s.client.camera.position, pos), what="the user's camera")
    ws.set(s._gui_probe, json.dumps({"u0": 0.4, "u1": 1.0}))
    wait_for(lambda: s.panel_free == (0.4, 1.0), what="the measurement")
    assert s.last_fit is fit and np.allclose(s.client.camera.position, pos)
    # the next projection change fits into the measured area
    ws.set(s.gui_space, "embedding")
    wait_for(lambda: s.gui_space.value == "embedding", what="dropdown")
    ws.set(s.gui_apply, True)
    wait_for(lambda: s.last_fit is not fit, what="the refit after the projection change")
    assert s.last_fit.free == (0.4, 1.0) and _framed(s)


def test_a_measurement_that_crosses_the_pages_old_pose_refits_once_the_fit_is_shown(served) -> None:
    """The page's first camera reports can predate the fit (messages cross): a measurement
    arriving then waits, and the refit runs when the page reports the fitted pose."""
    app, ws = served
    s = _session(app)
    wait_for(lambda: s.last_fit is not None, what="the fit on load")
    fit, old = s.last_fit, np.array([1.9, -1.9, 1.3])
    ws.camera(old, _look_at_wxyz(old, np.zeros(3)), 1.0)  # a report sent before the fit arrived
    wait_for(lambda: np.allclose(s.client.camera.position, old), what="the page's old pose")
    ws.set(s._gui_probe, json.dumps({"u0": 0.0, "u1": 0.55}))
    wait_for(lambda: s.panel_free == (0.0, 0.55), what="the measurement")
    assert s.last_fit is fit  # not yet: the page has not shown the fit
    ws.camera(fit.position, _look_at_wxyz(fit.position, fit.look_at), 1.0,  # now it has
              look_at=fit.look_at)
    wait_for(lambda: s.last_fit is not fit, what="the refit once the page shows the fit")
    assert s.last_fit.free == (0.0, 0.55) and _framed(s)
