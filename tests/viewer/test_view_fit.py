"""Issue #17's viewer items: the view fits the data, readiness is said, no duplicate choices.

Client-free where possible: the camera checks read the per-client session's viser camera
(what the server set for that client) and project every drawn point with it; the real
browser checks are in test_browser.py.
"""

from __future__ import annotations

import json
import shutil
import time
from pathlib import Path

import numpy as np
import pytest

from core.data.projection import ProjectionParams
from ppa_viewer.app.camera import fit_camera, free_fraction, in_view
from ppa_viewer.app.data import load_run, merge_identical
from ppa_viewer.app.hints import LABEL_MAX, overlap_note
from ppa_viewer.app.scene import SELECTED_MIN_RADIUS, SELECTED_RGB
from ppa_viewer.app.server import App, ViewConfig
from ppa_viewer.app.state import PATCH_MAX_FRACTION, ProjectionStore, ViewerState

from .conftest import WsClient, wait_for
from .test_state import _look_at_wxyz


def _session(app: App):
    return next(iter(app.sessions.values()))


def _framed(s, cam=None) -> bool:
    """Every drawn point (states, frame corners, proxies) is in this client's view, left of
    the panel. ``cam``: the camera to check (default the server's handle of the client's)."""
    cam = cam or s.client.camera
    u0, u1 = s.free_area()
    ok = in_view(s.draw.extent_points(), cam.position, cam.wxyz, cam.fov, cam.aspect, u1, u0)
    return bool(ok.all())


def framing_report(s, cam=None) -> str:
    """Why :func:`_framed` failed: the camera against the last fit, and the points it misses."""
    from ppa_viewer.app.state import project_to_screen

    cam, fit = cam or s.client.camera, s.last_fit
    pts = s.draw.extent_points()
    u0, u1 = s.free_area()
    ok = in_view(pts, cam.position, cam.wxyz, cam.fov, cam.aspect, u1, u0)
    uv, _ = project_to_screen(pts[~ok], cam.position, cam.wxyz, cam.fov, cam.aspect)
    want = None if fit is None else _look_at_wxyz(fit.position, fit.look_at)
    return (f"{(~ok).sum()} of {len(pts)} points out (uv {np.round(uv[:4], 3).tolist()}); "
            f"camera pos {np.round(cam.position, 4)} look_at {np.round(cam.look_at, 4)} wxyz "
            f"{np.round(cam.wxyz, 4)} fov {cam.fov:.4f} aspect "
            f"{cam.aspect:.4f} width {cam.image_width}; free {(u0, u1)}; fit {fit} (wxyz for it {want})")


# ------------------------------------------------------------------ camera
@pytest.mark.parametrize("seed", range(6))
@pytest.mark.parametrize("side", ["guess", "left", "right", "middle"])
def test_fit_camera_puts_every_point_in_the_frustum_and_is_tight(seed: int, side: str) -> None:
    """Every point lands in the free interval (beside a panel on the right, on the left after
    a drag, or the middle third) and the data spans it or the canvas' height."""
    rng = np.random.default_rng(seed)
    pts = rng.normal(size=(500, 3)) * rng.uniform(0.5, 2.0, 3) + rng.normal(0, 2, 3)
    pts[0] = pts.mean(0) + 4.0 * pts.std(0)  # an outlier must be in view too
    fov, aspect = rng.uniform(0.6, 1.4), rng.uniform(0.8, 2.2)
    direction = rng.normal(size=3)
    direction[2] = -abs(direction[2]) * 0.5  # looking somewhat down, as users do
    free = {"guess": free_fraction(int(aspect * 800)), "left": (0.0, 0.62), "right": (0.35, 1.0),
            "middle": (1 / 3, 2 / 3)}[side]
    fit = fit_camera(pts, fov, aspect, direction, free=free)
    u0, u1 = (0.0, free) if side == "guess" else free
    assert fit.free == pytest.approx((u0, u1))
    wxyz = _look_at_wxyz(fit.position, fit.look_at)
    assert in_view(pts, fit.position, wxyz, fov, aspect, u_max=u1, u_min=u0).all()
    # tight: the points span the free area's width or the canvas' height, up to the margin
    from ppa_viewer.app.camera import DEPTH_RATIO, MARGIN
    from ppa_viewer.app.state import project_to_screen

    uv, _ = project_to_screen(pts, fit.position, wxyz, fov, aspect)
    span = max((uv[:, 0].max() - uv[:, 0].min()) / (u1 - u0), uv[:, 1].max() - uv[:, 1].min())
    # ... unless the camera backed off so that near points are not drawn huge: then the
    # depth ratio binds (farthest depth = DEPTH_RATIO x nearest), and the data is smaller
    depth = (pts - fit.position) @ ((fit.look_at - fit.position) / np.linalg.norm(fit.look_at - fit.position))
    assert depth.max() / depth.min() <= DEPTH_RATIO + 1e-9
    if depth.max() / depth.min() < DEPTH_RATIO - 1e-6:
        assert span > 0.95 / MARGIN, f"the data fills only {span:.0%} of the free area"
    # centred in it, across and up-down
    assert (uv[:, 0].max() + uv[:, 0].min()) / 2 == pytest.approx((u0 + u1) / 2, abs=1e-6)
    assert (uv[:, 1].max() + uv[:, 1].min()) / 2 == pytest.approx(0.5, abs=1e-6)


def test_data_deep_along_the_view_is_not_drawn_huge_in_front() -> None:
    """CartPole's PCA seen along its length: the closest camera sits at the nearest states
    (drawn many times larger than the far ones); the fit backs off to DEPTH_RATIO."""
    from ppa_viewer.app.camera import DEPTH_RATIO
    from ppa_viewer.app.state import project_to_screen

    rng = np.random.default_rng(0)
    direction = np.array([-1.35, 1.35, -0.95])
    u = direction / np.linalg.norm(direction)
    pts = rng.uniform(-3, 3, (800, 1)) * u + rng.normal(0, 0.15, (800, 3))  # a long thin cloud

    def ratio(fit) -> float:
        f = (fit.look_at - fit.position) / np.linalg.norm(fit.look_at - fit.position)
        d = (pts - fit.position) @ f
        return float(d.max() / d.min())

    closest = fit_camera(pts, 1.0, 1.6, direction, free=(0.0, 0.66), depth_ratio=1e9)
    fit = fit_camera(pts, 1.0, 1.6, direction, free=(0.0, 0.66))
    assert ratio(closest) > 5 * DEPTH_RATIO  # what the fit did before (20x here)
    assert ratio(fit) == pytest.approx(DEPTH_RATIO)
    wxyz = _look_at_wxyz(fit.position, fit.look_at)
    assert in_view(pts, fit.position, wxyz, 1.0, 1.6, u_max=0.66).all()
    uv, _ = project_to_screen(pts, fit.position, wxyz, 1.0, 1.6)  # centred, though backed off
    assert (uv[:, 0].max() + uv[:, 0].min()) / 2 == pytest.approx(0.33, abs=1e-6)
    assert (uv[:, 1].max() + uv[:, 1].min()) / 2 == pytest.approx(0.5, abs=1e-6)


def test_camera_is_fitted_on_load_and_after_a_projection_change(served) -> None:
    app, ws = served
    s = _session(app)
    # the fixture's client said it looks from (1.9, -1.9, 1.3) at the origin: the server refit it
    assert not np.allclose(s.client.camera.position, (1.9, -1.9, 1.3))
    assert _framed(s), "points outside the view on load"
    cam = s.client.camera
    uv_x = free_fraction(cam.image_width)
    assert uv_x < 0.75  # the panel's share is left out at 1280 px
    # switch to the embedding space: a new layout, framed again (keeping the view direction)
    before = np.asarray(cam.look_at - cam.position)
    ws.set(s.gui_space, "embedding")
    wait_for(lambda: s.gui_space.value == "embedding", what="dropdown")
    ws.set(s.gui_apply, True)
    wait_for(lambda: s.st.space == "embedding", what="embedding space")
    wait_for(lambda: _framed(s), what="the camera refitted to the embedding layout")
    after = np.asarray(cam.look_at - cam.position)
    np.testing.assert_allclose(after / np.linalg.norm(after), before / np.linalg.norm(before),
                               atol=1e-6)
    # and the server's initial camera ("Reset View") frames the data too
    assert not np.allclose(app.server.initial_camera.position, (1.35, -1.35, 0.95))


def test_every_client_gets_its_own_fit(served) -> None:
    """A second client with another canvas and fov is framed for its own camera."""
    app, _ = served
    other = WsClient(app.url)
    try:
        other.camera((3.0, 1.0, 1.0), (1.0, 0.0, 0.0, 0.0), 0.7, width=900, height=900)
        wait_for(lambda: len(app.sessions) == 2, what="the second session")
        s2 = [s for s in app.sessions.values() if s.client.camera.fov == pytest.approx(0.7)]
        assert s2 and _framed(s2[0])
    finally:
        other.close()


# ------------------------------------------------------------------ patches
def test_patch_discs_are_bounded_by_the_clouds_scale(syn_run: Path) -> None:
    data = load_run(syn_run)
    rng = np.random.default_rng(1)
    pt = data.patches
    members = rng.choice(data.n, tuple(pt.members.shape))  # members spread over the whole cloud
    pt.members[:] = members
    n_patches = len(pt)
    st = ViewerState(data, ProjectionStore(data), params=ProjectionParams(method="pca"))
    cap = PATCH_MAX_FRACTION * st.cloud_radius()
    spread = np.sqrt(((st.coords[members[0]] - st.coords[members[0]].mean(0)) ** 2)
                     .sum(1).mean())
    assert 2 * spread > cap  # the members' own spread would have allowed a far bigger disc
    discs = st.patch_discs(n_patches)
    assert sum(len(f) for _, f in discs.values()) == n_patches * 24
    for verts, _ in discs.values():
        v = verts.reshape(-1, 25, 3)  # [patch, centre + 24 ring vertices, 3]
        radius = np.linalg.norm(v[:, 1:] - v[:, :1], axis=2).max()
        assert radius <= cap + 1e-5, f"a patch {radius:.2f} wide in a cloud of radius 1"


def test_patch_discs_of_close_states_show_past_their_points(syn_run: Path) -> None:
    """A patch whose states sit on top of each other in the scene was capped at twice their
    spread: smaller than the points over it (CartPole: most of 64 patches). It is drawn at
    least PATCH_MIN_FRACTION of the cloud wide, its shape kept."""
    from ppa_viewer.app.state import PATCH_MIN_FRACTION

    data = load_run(syn_run)
    pt = data.patches
    pt.members[:] = pt.anchors[:, None]  # every member is the anchor: spread 0, cap 0.01
    st = ViewerState(data, ProjectionStore(data), params=ProjectionParams(method="pca"))
    floor = PATCH_MIN_FRACTION * st.cloud_radius()
    assert floor > 0.01 and floor > 2 * st.point_size
    for verts, _ in st.patch_discs(len(pt)).values():
        v = verts.reshape(-1, 25, 3)
        r = np.linalg.norm(v[:, 1:] - v[:, :1], axis=2)
        assert np.allclose(r.max(1), floor, rtol=1e-4)  # scaled up from 0.01 to the floor
        assert (r.min(1) > 0).all()


# ------------------------------------------------------------------ prototype sets
def _with_heuristic_twin(syn_run: Path, dst: Path) -> Path:
    run = shutil.copytree(syn_run, dst, ignore=shutil.ignore_patterns("cache"))
    km = json.loads((run / "pwnet" / "kmeans" / "prototypes.json").read_text())
    (run / "pwnet" / "heuristic").mkdir()
    (run / "pwnet" / "heuristic" / "prototypes.json").write_text(json.dumps(km[::-1]))
    return run


def test_identical_prototype_sets_are_offered_once(syn_run: Path, tmp_path: Path) -> None:
    run = _with_heuristic_twin(syn_run, tmp_path / "run")
    data = load_run(run)
    assert list(data.prototype_sets) == ["ppa", "heuristic = kmeans"]
    assert data.set_key("kmeans") == data.set_key("heuristic") == "heuristic = kmeans"
    assert "heuristic and kmeans ground the very same states" in overlap_note(data.prototype_sets)
    app = App(ViewConfig(run=run, port=0, projection="pca", patches=5, source="kmeans"))
    client = WsClient(app.url)
    try:
        wait_for(lambda: len(app.sessions) == 1, what="the client session")
        s = _session(app)
        opts = list(s.gui_source.options)
        assert opts == ["ppa", "heuristic = kmeans"] and s.gui_source.value == "heuristic = kmeans"
        groups = [sorted(p.index.tolist()) for p in data.prototype_sets.values()]
        assert len(groups) == len({tuple(g) for g in groups}), "two entries with the same states"
        assert s.st.protos.source == "heuristic" and s.st.proxy_positions() is None
    finally:
        client.close()
        app.stop()


def test_merge_keeps_different_sets_apart(syn_run: Path) -> None:
    data = load_run(syn_run)
    sets, aliases = merge_identical(dict(data.prototype_sets))
    assert list(sets) == ["ppa", "kmeans"] and aliases == {"ppa": "ppa", "kmeans": "kmeans"}


# ------------------------------------------------------------------ controls
def test_umap_sliders_are_disabled_under_pca(served) -> None:
    app, ws = served
    s = _session(app)
    assert s.gui_method.value == "pca" and s.gui_nn.disabled and s.gui_md.disabled
    ws.set(s.gui_method, "umap")
    wait_for(lambda: not s.gui_nn.disabled and not s.gui_md.disabled, what="UMAP sliders on")
    ws.set(s.gui_method, "pca")
    wait_for(lambda: s.gui_nn.disabled and s.gui_md.disabled, what="UMAP sliders off again")


def test_labels_do_not_break_mid_word(served) -> None:
    """No label viser may wrap inside a word: short, and no snake_case identifiers."""
    app, _ = served
    s = _session(app)
    classes = set(s.st.data.ds.class_names)  # the data's own names are shown as they are
    labels = [h.label for h in s.client.gui._gui_input_handle_from_uuid.values()
              if not h._impl.is_button and h.label not in classes]
    assert "UMAP neighbours" in labels and labels
    for lab in labels:
        assert "_" not in lab, f"{lab!r}: an identifier, wraps at the underscore"
        assert len(lab) <= LABEL_MAX, f"{lab!r} is longer than the label column"


def test_legend_is_above_the_tabs(served) -> None:
    app, ws = served
    s = _session(app)
    assert s.gui_legend._impl.parent_container_id == "root"
    for name in s.st.data.ds.class_names:
        assert name in s.gui_legend.content


# ------------------------------------------------------------------ selection and panel
def test_selected_state_marker_is_big_bright_and_outlined(served) -> None:
    app, ws = served
    s = _session(app)
    i = 33
    o = s.st.coords[i] + np.array([2.0, 2.0, 2.0])
    ws.click(o, s.st.coords[i] - o)
    names = s.client.scene._handle_from_node_name
    wait_for(lambda: "/selection/outline" in names, what="the selection marker")
    m, rim = names["/selection/point"], names["/selection/outline"]
    np.testing.assert_allclose(m.position, s.st.coords[i], atol=1e-6)
    assert m.radius >= max(2.5 * s.st.point_size, SELECTED_MIN_RADIUS) - 1e-9
    assert tuple(m.color) == SELECTED_RGB and sum(SELECTED_RGB) / 3 > 150  # bright
    palette = {tuple(int(v) for v in c) for c in s.st.palette}
    assert tuple(m.color) not in palette  # in no class's colour
    assert rim.radius > m.radius and rim.side == "back" and max(rim.color) < 60  # dark rim


def test_panel_explains_the_similarity_scale(served) -> None:
    app, _ = served
    s = _session(app)
    md = s.st.panel(5).markdown
    assert "log((d+1)/(d+10⁻⁵))" in md and "11.5 at the prototype itself" in md


def test_a_slow_fetch_shows_a_loading_placeholder(served) -> None:
    app, ws = served
    s = _session(app)
    assert s.gui_frame.label == "frame" and s.gui_frame.image.std() > 1  # "click a state" text
    real = s.st.panel

    def slow(i: int):
        time.sleep(0.8)
        return real(i)

    s.st.panel = slow  # type: ignore[method-assign]
    i = 21
    o = s.st.coords[i] + np.array([2.0, 2.0, 2.0])
    ws.click(o, s.st.coords[i] - o)
    wait_for(lambda: s.gui_frame.label == f"state {i}: loading…", what="the loading placeholder")
    assert "Loading state" in s.gui_panel.content
    assert "/selection/point" in s.client.scene._handle_from_node_name  # marked at once
    ds = s.st.data.ds
    wait_for(lambda: s.gui_frame.label == f"state {i}: {ds.class_names[ds.labels[i]]}",
             what="the frame and panel")
    np.testing.assert_array_equal(s.gui_frame.image, ds.frame(i))
