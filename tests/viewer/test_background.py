"""The viewer serves at once with PCA, fits UMAP in the background and swaps it in.

Real engine throughout: the synthetic run's states, the real UMAP (core.data.umap_layout), the real disk
cache. The client-free tests drive :class:`App` and its :class:`ViewerState` without a
browser; the last ones connect a websocket client and watch its session swap layouts.
"""

from __future__ import annotations

import asyncio
import shutil
import threading
from pathlib import Path

import numpy as np
import pytest

from core.data.projection import ProjectionParams, load_or_compute
from ppa_viewer.app.server import App, ViewConfig
from ppa_viewer.app.ui import projection_status

from .conftest import WsClient, wait_for

FIT_TIMEOUT = 300.0  # the first UMAP on a machine compiles its numba kernel (seconds)


def _copy(src: Path, dst: Path) -> Path:
    shutil.copytree(src, dst, ignore=shutil.ignore_patterns("cache"))
    return dst


def _umap_cfg(run: Path, **kw) -> ViewConfig:
    return ViewConfig(run=run, port=0, projection="umap", patches=5, **kw)


def _umap_params(cfg: ViewConfig) -> ProjectionParams:
    return ProjectionParams(method="umap", n_neighbors=cfg.n_neighbors, min_dist=cfg.min_dist,
                            seed=cfg.seed)


def _assert_drawable(app: App, method: str) -> None:
    """Everything a client draws from the projection exists and is finite."""
    st = app.new_state()
    assert st.params.method == method
    n = st.data.n
    assert st.coords.shape == (n, 3) and np.isfinite(st.coords).all()
    assert st.colors().shape == (n, 3)
    discs = st.patch_discs(5)
    assert discs and all(np.isfinite(v).all() for v, _ in discs.values())
    np.testing.assert_array_equal(st.prototype_positions(), st.coords[st.protos.index])
    q, m = st.proxy_positions()
    assert q.shape == m.shape == (len(st.protos), 3) and np.isfinite(q).all()
    i = 42
    o = st.coords[i] + np.array([2.0, -2.0, 1.0])
    panel = st.click(o, st.coords[i] - o)
    assert panel is not None and panel.index == i


@pytest.fixture(scope="module")
def fitted(syn_run: Path, tmp_path_factory: pytest.TempPathFactory):
    """A run whose UMAP was fitted by the viewer in the background (once for this module)."""
    run = _copy(syn_run, tmp_path_factory.mktemp("fitted") / "run")
    lines: list[str] = []
    app = App(_umap_cfg(run), log=lines.append)
    try:
        assert app.fit is not None and app.fit.wait(FIT_TIMEOUT), "the background UMAP never ended"
        coords = app.new_state().coords.copy()
    finally:
        app.stop()
    return run, app, coords, lines


def test_pca_is_drawable_before_umap_finishes(fresh_run: Path) -> None:
    app = App(_umap_cfg(fresh_run), start_fit=False)  # the fit is held back: "not finished yet"
    try:
        fit = app.fit
        assert fit is not None and not fit.started and not fit.done
        assert app.params.method == "pca" and fit.params == _umap_params(app.cfg)
        _assert_drawable(app, "pca")
        want = load_or_compute(app.data.ds.latents, ProjectionParams(method="pca"), "z", None)
        np.testing.assert_allclose(app.new_state().coords, want.coords, atol=1e-5)
        assert not list((fresh_run / "cache").glob("projection-*umap*.npz"))
        assert "waiting" in fit.status()
    finally:
        app.stop()


@pytest.mark.slow  # the module fixture fits a real UMAP
def test_background_fit_swaps_in_the_seeded_umap(fitted) -> None:
    run, app, coords, lines = fitted
    fit = app.fit
    assert fit.ok and fit.error is None and fit.seconds is not None and fit.seconds > 0
    assert app.params == fit.params and app.params.method == "umap"
    # the same seed and parameters, fitted directly without the viewer: the same coordinates
    direct = load_or_compute(app.data.ds.latents, fit.params, "z", None)
    np.testing.assert_allclose(coords, direct.coords, atol=1e-4)
    _assert_drawable(app, "umap")
    assert any("fitting in the background" in ln for ln in lines)
    assert any("UMAP ready in" in ln for ln in lines)
    assert len(list((run / "cache").glob("projection-z-umap-*.npz"))) == 1
    assert "ready" in fit.status()


@pytest.mark.slow  # the module fixture fits a real UMAP
def test_cached_umap_is_used_at_once_on_the_next_start(fitted) -> None:
    run, _, coords, _ = fitted
    app = App(_umap_cfg(run), start_fit=False)
    try:
        assert app.fit is None and app.params.method == "umap"  # nothing to fit, no PCA detour
        proj = app.store.get("z", app.params)
        assert proj.cached
        np.testing.assert_array_equal(proj.coords, coords)
        _assert_drawable(app, "umap")
    finally:
        app.stop()


def test_failing_umap_leaves_pca_up_and_reports_the_error(fresh_run: Path) -> None:
    lines: list[str] = []
    # min_dist above UMAP's spread (1.0): the layout refuses to fit
    app = App(_umap_cfg(fresh_run, min_dist=1.5), start_fit=False, log=lines.append)
    try:
        ws = WsClient(app.url)
        wait_for(lambda: len(app.sessions) == 1, what="the client session")
        s = next(iter(app.sessions.values()))
        notes: list[tuple[str, str]] = []
        s.client.add_notification = lambda title, body, **kw: notes.append((title, body))  # type: ignore[method-assign]
        app.fit.start()
        assert app.fit.wait(FIT_TIMEOUT)
        assert not app.fit.ok and "min_dist" in app.fit.error
        wait_for(lambda: notes, what="the failure notification")
        assert notes[0][0] == "UMAP failed" and "min_dist" in notes[0][1]
        wait_for(lambda: "failed" in s.gui_proj_status.content, what="the status line")
        assert any("UMAP failed after" in ln and "PCA stays" in ln for ln in lines)
        assert app.params.method == "pca" and s.st.params.method == "pca"
        _assert_drawable(app, "pca")
        np.testing.assert_allclose(np.asarray(s.draw.cloud.points), s.st.coords, atol=1e-6)
        assert not list((fresh_run / "cache").glob("projection-*umap*.npz"))
        ws.close()
    finally:
        app.stop()


@pytest.mark.slow  # fits a real UMAP
def test_connected_client_swaps_to_umap_and_keeps_working(fresh_run: Path) -> None:
    app = App(_umap_cfg(fresh_run, cache=False), start_fit=False)
    ws = WsClient(app.url)
    try:
        wait_for(lambda: len(app.sessions) == 1, what="the client session")
        s = next(iter(app.sessions.values()))
        assert s.st.params.method == "pca" and s._fit_note is not None
        assert "UMAP" in s.gui_proj_status.content
        pca = s.st.coords.copy()
        i = 77  # select a state and box-select some rows under PCA
        o = pca[i] + 2.0
        ws.click(o, pca[i] - o)
        wait_for(lambda: s.st.selected == i, what="the click under PCA")
        rows = np.arange(10, 30)
        s.selection = rows
        app.fit.start()
        wait_for(lambda: s.st.params.method == "umap", timeout=FIT_TIMEOUT, what="the swap")
        names = s.client.scene._handle_from_node_name
        umap = s.st.coords

        def swapped() -> bool:
            box = names.get("/selection/box")
            return (s.gui_method.value == "umap" and box is not None
                    and np.allclose(np.asarray(box.points), umap[rows], atol=1e-6)
                    and np.allclose(np.asarray(s.draw.cloud.points), umap, atol=1e-6))

        wait_for(swapped, what="points and box selection at their UMAP places")
        assert not np.allclose(umap, pca, atol=1e-2)
        # the swap's last step (after the redraw and the camera fit) writes the status line
        wait_for(lambda: s._fit_note is None and "UMAP" in s.gui_proj_status.content
                 and "fitting" not in s.gui_proj_status.content, what="the status line after the swap")
        np.testing.assert_allclose(names["/selection/point"].position, umap[i], atol=1e-6)
        p = s.st.protos
        np.testing.assert_allclose(names["/prototypes/0/marker"].position, umap[p.index[0]], atol=1e-6)
        q, _ = s.st.proxy_positions()
        np.testing.assert_allclose(names["/prototypes/0/theta_q"].position, q[0], atol=1e-6)
        assert any(n.startswith("/patches/class_") for n in names)
        # a click at a state's UMAP place selects it
        j = 123
        o = umap[j] + np.array([2.0, -2.0, 1.0])
        ws.click(o, umap[j] - o)
        wait_for(lambda: s.st.selected == j and f"**State {j}**" in s.gui_panel.content,
                 what="a click after the swap")
        # a client connecting now starts with UMAP directly
        ws2 = WsClient(app.url)
        wait_for(lambda: len(app.sessions) == 2, what="the second session")
        s2 = [x for x in app.sessions.values() if x is not s][0]
        assert s2.st.params.method == "umap" and s2._fit_note is None
        np.testing.assert_allclose(np.asarray(s2.draw.cloud.points), umap, atol=1e-6)
        ws2.close()
    finally:
        ws.close()
        app.stop()


def test_a_late_progress_tick_does_not_overwrite_the_final_status_line(fresh_run: Path) -> None:
    """The race seen under load, replayed in one fixed order: a progress tick reads the status
    ("UMAP waiting to start"), the fit ends and the adopt writes its final line, then the
    tick's write lands. The final line must stay. A hook in the fit's own ``status`` holds the
    tick between its read and its write (the fit is real: a UMAP that fails at once)."""
    app = App(_umap_cfg(fresh_run, min_dist=1.5), start_fit=False)
    ws = WsClient(app.url)
    try:
        wait_for(lambda: len(app.sessions) == 1, what="the client session")
        s = next(iter(app.sessions.values()))
        fit = app.fit
        status = fit.status
        held: list[str] = []

        def status_then_the_fit_ends() -> str:
            line = status()
            if held:  # once: the adopt's own reading goes through
                return line
            held.append(threading.current_thread().name)
            fit.start()
            assert fit.wait(FIT_TIMEOUT)
            try:
                asyncio.get_running_loop()
            except RuntimeError:  # off the event loop: the adopt runs meanwhile, let it finish
                wait_for(lambda: "failed" in s.gui_proj_status.content, what="the adopt's line")
            return line  # read before the fit ended

        fit.status = status_then_the_fit_ends  # type: ignore[method-assign]
        wait_for(lambda: fit.done, timeout=FIT_TIMEOUT, what="a tick (each second) and the fit")
        ticker = [t for t in threading.enumerate() if t.name == "ppa-fit-progress"]
        for t in ticker:
            t.join(10.0)
        wait_for(lambda: s._fit_note is None, what="the adopt")
        asyncio.run_coroutine_threadsafe(asyncio.sleep(0), app.server.get_event_loop()).result(10.0)
        assert held  # the hook ran (in the tick's thread before the fix, on the loop after)
        assert "failed" in s.gui_proj_status.content and "waiting" not in s.gui_proj_status.content
        assert s.gui_proj_status.content == projection_status(s.st, fit)
    finally:
        ws.close()
        app.stop()
