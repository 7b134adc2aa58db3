"""A UMAP fit's progress figure and its cancel, for the start's fit and for a re-projection.

Real engine throughout (the synthetic run's states, the real UMAP of
``core.data.umap_layout``, the real disk cache) and a websocket client, so the GUI's cancel
button and Apply button run their real callbacks. A fit is held at its first SGD epoch by a
gate in its progress callback where a test must act while it runs (a fit of 400 states
otherwise ends in well under a second); a cancel opens the gate, and the fit must then stop
at its next report (the next epoch).
"""

from __future__ import annotations

import threading
import time
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from core.data.projection import ProjectionParams, load_or_compute
from ppa_viewer.app.background import BackgroundFit
from ppa_viewer.app.server import App, ViewConfig

from .conftest import WsClient, wait_for
from .test_background import FIT_TIMEOUT, _umap_cfg

CANCEL_BOUND_S = 5.0  # a cancelled fit ends within this (one SGD epoch of 400 states: ~ms)


def _gate(fit: BackgroundFit) -> tuple[threading.Event, threading.Event, list[tuple[float, str]]]:
    """Hold ``fit`` at its first SGD epoch until ``release`` is set (a cancel sets it too);
    ``reached`` is set when it is held; every report is recorded."""
    reached, release = threading.Event(), threading.Event()
    seen: list[tuple[float, str]] = []
    report, cancel = fit._progress, fit.cancel

    def held(fraction: float, stage: str) -> None:
        seen.append((fraction, stage))
        report(fraction, stage)  # raises once cancelled: the fit's own path
        if stage == "layout" and not release.is_set():
            reached.set()
            release.wait(FIT_TIMEOUT)

    def cancel_and_release() -> None:
        cancel()
        release.set()

    fit._progress = held  # type: ignore[method-assign]
    fit.cancel = cancel_and_release  # type: ignore[method-assign]
    return reached, release, seen


def _gate_every_fit(monkeypatch: pytest.MonkeyPatch) -> list:
    """Gate (:func:`_gate`) every :class:`BackgroundFit` started from now on (until the test
    ends); returns the list their gates are appended to."""
    gates: list = []
    start = BackgroundFit.start

    def gated_start(fit: BackgroundFit) -> BackgroundFit:
        gates.append(_gate(fit))
        return start(fit)

    monkeypatch.setattr(BackgroundFit, "start", gated_start)
    return gates


def _session(app: App):
    wait_for(lambda: len(app.sessions) == 1, what="the client session")
    return next(iter(app.sessions.values()))


def test_fit_reports_its_fraction_in_the_notification_and_reaches_one(fresh_run: Path) -> None:
    app = App(_umap_cfg(fresh_run, cache=False), start_fit=False)
    ws = WsClient(app.url)
    try:
        s = _session(app)
        fit = app.fit
        reached, release, seen = _gate(fit)
        fit.start()
        assert reached.wait(FIT_TIMEOUT)
        assert 0.2 <= fit.fraction < 0.3 and fit.stage == "layout"  # neighbours, graph, init done
        assert s.gui_cancel_fit.visible
        assert f"{100 * fit.fraction:.0f} % done" in s._fit_note_body()
        assert f"fitting in the background… {100 * fit.fraction:.0f} %" in fit.status()
        release.set()
        assert fit.wait(FIT_TIMEOUT) and fit.ok and fit.fraction == 1.0
        fr = [f for f, _ in seen]
        assert fr == sorted(fr) and fr[-1] == 1.0 and len(fr) > 200  # one report per epoch at least
        wait_for(lambda: s.st.params.method == "umap", what="the swap")
        wait_for(lambda: not s.gui_cancel_fit.visible, what="the cancel button hidden")
    finally:
        ws.close()
        app.stop()


def test_cancel_button_stops_the_fit_promptly_and_the_view_keeps_pca(fresh_run: Path) -> None:
    lines: list[str] = []
    app = App(_umap_cfg(fresh_run), start_fit=False, log=lines.append)
    ws = WsClient(app.url)
    try:
        s = _session(app)
        notes: list[tuple[str, str]] = []
        s.client.add_notification = lambda title, body, **kw: notes.append((title, body))  # type: ignore[method-assign]
        pca = s.st.coords.copy()
        fit = app.fit
        reached, _, _ = _gate(fit)
        fit.start()
        assert reached.wait(FIT_TIMEOUT)
        t0 = time.monotonic()
        ws.set(s.gui_cancel_fit, True)  # the GUI's button
        assert fit.wait(CANCEL_BOUND_S), "the cancelled fit did not end in time"
        assert time.monotonic() - t0 < CANCEL_BOUND_S
        assert fit.cancelled and not fit.ok and fit.result is None and fit.fraction < 0.3
        assert "cancelled after" in fit.status()
        wait_for(lambda: notes, what="the cancel notification")
        assert notes[0][0] == "UMAP cancelled" and "PCA stays" in notes[0][1]
        assert any("UMAP cancelled after" in ln and "PCA stays" in ln for ln in lines)
        assert app.params.method == "pca" and s.st.params.method == "pca"
        np.testing.assert_array_equal(np.asarray(s.draw.cloud.points), pca)
        assert not list((fresh_run / "cache").glob("projection-*umap*.npz"))  # nothing cached
        wait_for(lambda: not s.gui_cancel_fit.visible, what="the cancel button hidden")
    finally:
        ws.close()
        app.stop()


@pytest.mark.parametrize("cancel", [False, True])
def test_reprojection_fits_in_the_background_with_progress_and_cancel(fresh_run: Path, cancel: bool,
                                                                     monkeypatch) -> None:
    app = App(ViewConfig(run=fresh_run, port=0, projection="pca", patches=5), start_fit=False)
    ws = WsClient(app.url)
    try:
        s = _session(app)
        assert app.fit is None and s.st.params.method == "pca" and not s.gui_cancel_fit.visible
        gates = _gate_every_fit(monkeypatch)
        ws.set(s.gui_method, "umap")
        ws.set(s.gui_nn, 9)
        wait_for(lambda: (s.gui_method.value, s.gui_nn.value) == ("umap", 9), what="the GUI values")
        ws.set(s.gui_apply, True)
        wait_for(lambda: gates and gates[0][0].is_set(), timeout=FIT_TIMEOUT, what="the held fit")
        fit = s.fit
        want = ProjectionParams(method="umap", n_neighbors=9, min_dist=app.cfg.min_dist, seed=app.cfg.seed)
        assert fit is not None and fit.params == want and not fit.done
        assert s.st.params.method == "pca" and s.gui_cancel_fit.visible  # PCA meanwhile
        wait_for(lambda: "UMAP fitting in the background… 2" in s.gui_proj_status.content,
                 what="the status line's progress (2x %: held in the layout's first epoch)")
        if cancel:
            ws.set(s.gui_cancel_fit, True)
            assert fit.wait(CANCEL_BOUND_S) and fit.cancelled
            wait_for(lambda: not s.gui_cancel_fit.visible, what="the cancel button hidden")
            assert s.st.params.method == "pca"
            assert not list((fresh_run / "cache").glob("projection-*umap*.npz"))
        else:
            gates[0][1].set()
            wait_for(lambda: s.st.params == want, timeout=FIT_TIMEOUT, what="the swap")
            direct = load_or_compute(app.data.ds.latents, want, "z", None)
            np.testing.assert_allclose(s.st.coords, direct.coords, atol=1e-6)  # seeded: the same
            assert len(list((fresh_run / "cache").glob("projection-z-umap-*.npz"))) == 1
    finally:
        ws.close()
        app.stop()


@pytest.mark.slow  # a real headless Chromium
@pytest.mark.skipif(not Path("/usr/bin/chromium").exists(), reason="needs Debian's chromium")
def test_the_page_shows_the_fraction_and_its_cancel_button_stops_the_fit(fresh_run: Path) -> None:
    """In a real page: the notification counts the percentage, the View tab's cancel button
    (clicked with the mouse) stops the fit, and the page says so; PCA stays."""
    from .browser import viewer_page
    from .test_browser import LOOK, SHOTS

    SHOTS.mkdir(exist_ok=True)
    with viewer_page(fresh_run, start_fit=False, projection="umap", **LOOK) as (app, page, s):
        fit = app.fit
        reached, _, _ = _gate(fit)
        fit.start()
        assert reached.wait(FIT_TIMEOUT)
        page.get_by_text("% done").first.wait_for(timeout=30_000)  # a tick each second
        page.get_by_text("View", exact=True).click()
        button = page.get_by_text("Cancel UMAP fit")
        button.wait_for(timeout=30_000)
        page.wait_for_timeout(1500)
        page.screenshot(path=str(SHOTS / "umap_fit_progress.png"))
        pca = s.st.coords.copy()
        button.click()
        assert fit.wait(CANCEL_BOUND_S) and fit.cancelled
        page.get_by_text("UMAP cancelled").first.wait_for(timeout=30_000)
        page.wait_for_timeout(1000)
        page.screenshot(path=str(SHOTS / "umap_fit_cancelled.png"))
        assert s.st.params.method == "pca"
        np.testing.assert_array_equal(np.asarray(s.draw.cloud.points), pca)
        assert not button.is_visible()


def test_a_superseded_reprojection_is_cancelled_and_never_swapped_in(fresh_run: Path,
                                                                    monkeypatch) -> None:
    """Apply UMAP (held at its first epoch), then Apply UMAP with 9 neighbours: the first fit
    is cancelled, and its end neither swaps it in, nor says so, nor hides the second fit's
    cancel button; the second is swapped in when it ends."""
    app = App(ViewConfig(run=fresh_run, port=0, projection="pca", patches=5), start_fit=False)
    ws = WsClient(app.url)
    try:
        s = _session(app)
        notes: list[str] = []

        def note(title: str, *a, **kw) -> SimpleNamespace:
            notes.append(title)
            return SimpleNamespace(remove=lambda: None, body="")

        s.client.add_notification = note  # type: ignore[method-assign]
        gates = _gate_every_fit(monkeypatch)
        ws.set(s.gui_method, "umap")
        wait_for(lambda: s.gui_method.value == "umap", what="the GUI value")
        ws.set(s.gui_apply, True)
        wait_for(lambda: len(gates) == 1 and gates[0][0].is_set(), timeout=FIT_TIMEOUT,
                 what="the first held fit")
        first = s.fit
        ws.set(s.gui_nn, 9)
        wait_for(lambda: s.gui_nn.value == 9, what="the GUI value")
        ws.set(s.gui_apply, True)
        assert first.wait(CANCEL_BOUND_S) and first.cancelled  # superseded: cancelled
        wait_for(lambda: len(gates) == 2 and gates[1][0].is_set(), timeout=FIT_TIMEOUT,
                 what="the second held fit")
        second = s.fit
        assert second is not first and second.params.n_neighbors == 9
        time.sleep(0.5)  # the first fit's on_done callback has run on the event loop by now
        assert s.gui_cancel_fit.visible and s.st.params.method == "pca"
        assert "UMAP cancelled" not in notes and "UMAP ready" not in notes
        gates[1][1].set()
        wait_for(lambda: s.st.params == second.params, timeout=FIT_TIMEOUT, what="the second swap")
        wait_for(lambda: "UMAP ready" in notes, what="the ready notification")
        assert notes.count("UMAP ready") == 1 and not s.gui_cancel_fit.visible
    finally:
        ws.close()
        app.stop()
