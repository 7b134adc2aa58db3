"""Every GUI and scene callback, driven through viser's websocket protocol (no browser)."""

from __future__ import annotations

import csv
import io

import numpy as np

from ppa_viewer.app.data import GREY
from ppa_viewer.app.export import client_scene_html
from ppa_viewer.app.state import project_to_screen

from .conftest import wait_for
from .test_state import _look_at_wxyz


def _session(app):
    return next(iter(app.sessions.values()))


def test_session_builds_scene_tree(served) -> None:
    app, _ = served
    s = _session(app)
    names = set(s.client.scene._handle_from_node_name)
    assert "/states" in names
    assert {"/prototypes/0/marker", "/prototypes/0/frame", "/prototypes/0/theta_q",
            "/prototypes/0/theta_m", "/prototypes/0/arrows"} <= names
    assert any(n.startswith("/patches/class_") for n in names)
    assert s.draw.cloud is not None and len(s.draw.cloud.points) == s.st.data.n
    assert len(s._gallery_items) == len(s.st.protos)


def test_scene_uses_no_slow_compiling_material(served) -> None:
    """No mesh with three.js's standard material, no viser arrows (standard material too): each
    costs the page seconds of shader compile in software WebGL before its first frame (#31)."""
    app, _ = served
    s = _session(app)
    kinds = {}
    for name, h in s.client.scene._handle_from_node_name.items():
        props = getattr(h._impl, "props", None)
        kinds[name] = (type(h).__name__, getattr(props, "material", None))
    assert not [n for n, (t, _) in kinds.items() if t == "ArrowsHandle"]
    meshes = {n: m for n, (t, m) in kinds.items() if t in ("MeshHandle", "IcosphereHandle")}
    assert meshes and set(meshes.values()) == {"toon3"}, meshes


def test_click_message_fills_panel_with_that_state(served) -> None:
    app, ws = served
    s = _session(app)
    ds = s.st.data.ds
    i = 77
    o = s.st.coords[i] + np.array([2.0, 2.0, 2.0])
    ws.click(o, s.st.coords[i] - o)
    wait_for(lambda: s.st.selected == i, what="the click to select state 77")
    wait_for(lambda: f"**State {i}**" in s.gui_panel.content, what="the panel")
    assert s.gui_frame.label == f"state {i}: {ds.class_names[ds.labels[i]]}"
    np.testing.assert_array_equal(s.gui_frame.image, ds.frame(i))
    assert ds.class_names[ds.labels[i]] in s.gui_panel.content
    names = s.client.scene._handle_from_node_name
    # the panel text is set before the scene is drawn (same callback, other thread): wait for both
    wait_for(lambda: "/selection/point" in names and "/trajectory/line" in names,
             what="the selection marker and its trajectory")
    wait_for(lambda: s.timings, what="the click timing")
    assert s.timings and s.timings[-1] > 0  # the click was timed; speed is benchmarks/viewer.py's job
    # clicking into empty space leaves the selection alone
    ws.click(o, -(s.st.coords[i] - o))
    ws.click(o, s.st.coords[i + 1] - o)
    wait_for(lambda: s.st.selected == i + 1, what="the second click")


def test_class_checkbox_greys_points(served) -> None:
    app, ws = served
    s = _session(app)
    labels = s.st.data.ds.labels
    ws.set(s.gui_classes[2], False)
    wait_for(lambda: "opacity:0.35" in s.gui_legend.content, what="class 2 greyed (legend is updated last)")
    cols = np.asarray(s.draw.cloud.colors)
    assert (cols[labels == 2] == GREY).all() and not (cols[labels != 2] == GREY).all(1).any()
    ws.set(s.gui_classes[2], True)
    wait_for(lambda: "opacity" not in s.gui_legend.content, what="class 2 back")
    assert not s.st.greyed


def test_point_size_patches_and_prototype_toggles(served) -> None:
    app, ws = served
    s = _session(app)
    ws.set(s.gui_size, 0.05)
    wait_for(lambda: s.draw.cloud.point_size == 0.05, what="point size")
    ws.set(s.gui_patch_count, 12)
    wait_for(lambda: sum(len(h.faces) for h in s.draw.patch_handles) == 12 * 24, what="12 patches")
    ws.set(s.gui_patches, False)
    wait_for(lambda: not s.draw.patch_handles, what="patches hidden")
    ws.set(s.gui_show_frames, False)
    names = s.client.scene._handle_from_node_name
    wait_for(lambda: "/prototypes/0/frame" not in names and "/prototypes/0/marker" in names,
             what="frames off, markers kept")


def test_prototype_set_dropdown(served) -> None:
    app, ws = served
    s = _session(app)
    ws.set(s.gui_source, "kmeans")
    km = s.st.data.prototype_sets["kmeans"]
    names = s.client.scene._handle_from_node_name

    def redrawn() -> bool:  # st.source is set before the redraw, so wait for the scene itself
        marker = names.get("/prototypes/0/marker")
        return (s.st.source == "kmeans" and marker is not None and "/prototypes/0/theta_q" not in names
                and np.allclose(marker.position, s.st.coords[km.index[0]], atol=1e-6))

    wait_for(redrawn, what="the k-means markers, without proxies")
    wait_for(lambda: len(s._gallery_items) == len(km.index), what="the gallery of k-means prototypes")


def test_prototype_marker_click_selects_its_state(served) -> None:
    app, _ = served
    s = _session(app)
    import asyncio

    asyncio.run_coroutine_threadsafe(s.select_prototype(1), app.server.get_event_loop()).result(5)
    assert s.st.selected == int(s.st.protos.index[1])
    assert s.nearest is not None


def test_step_buttons_walk_the_episode(served) -> None:
    app, ws = served
    s = _session(app)
    ds = s.st.data.ds
    i = 10
    o = s.st.coords[i] + 2.0
    ws.click(o, s.st.coords[i] - o)
    wait_for(lambda: s.st.selected == i, what="selection")
    step_group = s.gui_step
    ws.set(step_group, "▶ forward")
    wait_for(lambda: s.st.selected == i + 1, what="one step forward")
    assert ds.step[s.st.selected] == ds.step[i] + 1 and ds.episode[s.st.selected] == ds.episode[i]
    ws.set(step_group, "◀ back")
    wait_for(lambda: s.st.selected == i, what="one step back")


def test_a_step_pressed_while_the_panel_loads_is_not_lost(served) -> None:
    """The selection is set at once, its trajectory only when its panel arrives (the first
    explanation loads the PW-Net): a step pressed in between moves from the selected state."""
    app, ws = served
    s = _session(app)
    ds = s.st.data.ds
    i = 20
    s.st.selected, s.traj_rows = i, None  # what show_state_async leaves while it fetches
    ws.set(s.gui_step, "▶ forward")
    wait_for(lambda: s.st.selected == i + 1, what="the step from a state still loading")
    assert ds.episode[i + 1] == ds.episode[i] and ds.step[i + 1] == ds.step[i] + 1
    last = int(np.flatnonzero(ds.episode == ds.episode[i])[-1])
    s.st.selected = last
    assert s.step_target(+1) is None and s.step_target(-1) == last - 1  # the episode's end


def test_rect_select_then_csv_and_html_export(served) -> None:
    app, ws = served
    s = _session(app)
    pos = np.array([2.0, -2.0, 1.5])
    wxyz = _look_at_wxyz(pos, np.zeros(3))
    ws.camera(pos, wxyz, 1.0)
    wait_for(lambda: s.client.camera._state.update_timestamp != 0.0, what="camera state")
    ws.rect((0.3, 0.3), (0.7, 0.7))
    wait_for(lambda: len(s.selection) > 0, what="a box selection")
    uv, _ = project_to_screen(s.st.coords, pos, wxyz, 1.0, 1280 / 800)
    want = np.flatnonzero(((uv >= 0.3) & (uv <= 0.7)).all(1))
    np.testing.assert_array_equal(s.selection, want)
    assert f"**{len(want):,}** states selected" in s.export.gui_sel.content
    rows = list(csv.DictReader(io.StringIO(s.export.csv().decode())))
    assert [int(r["id"]) for r in rows] == list(want)
    html = client_scene_html(app.server, s.client, s.redraw)
    assert "window.__VISER_EMBED_DATA__" in html and len(html) > 830_000  # client ~819 kB + scene
    assert not s.client._websock_connection._record_handles  # the recorder is unregistered


def test_apply_projection_switches_space(served) -> None:
    app, ws = served
    s = _session(app)
    ws.set(s.gui_space, "embedding")
    wait_for(lambda: s.gui_space.value == "embedding", what="dropdown")
    apply = s.gui_apply
    before = np.asarray(s.draw.cloud.points).copy()
    ws.set(apply, True)
    wait_for(lambda: s.st.space == "embedding", what="embedding space")
    wait_for(lambda: not np.array_equal(np.asarray(s.draw.cloud.points), before), what="new points")


def test_binds_localhost_and_refuses_share_tunnels(served) -> None:
    app, _ = served
    assert app.server.get_host() == "127.0.0.1"
    assert app.server.request_share_url() is None  # a crafted ShareUrlRequest opens nothing
    assert app.server._share_tunnel is None


def test_download_and_export_buttons_send_files(served) -> None:
    app, ws = served
    s = _session(app)
    sent: list[tuple[str, bytes]] = []
    s.client.send_file_download = lambda name, content, **kw: sent.append((name, content))  # type: ignore[method-assign]
    notes: list[str] = []
    s.client.add_notification = lambda title, *a, **kw: notes.append(title)  # type: ignore[method-assign]
    ws.set(s.export.gui_download, True)  # nothing selected yet: a notification, no file
    wait_for(lambda: notes == ["Nothing selected"], what="the nothing-selected notice")
    assert not sent
    s.selection = np.array([4, 5, 6])
    ws.set(s.export.gui_download, True)
    wait_for(lambda: len(sent) == 1, what="the CSV download")
    assert sent[0][0] == "selection.csv" and sent[0][1].decode().splitlines()[1].startswith("4,")
    ws.set(s.export.gui_export, True)
    wait_for(lambda: len(sent) == 2, timeout=30, what="the HTML export")
    assert sent[1][0] == "ppa_scene.html" and b"__VISER_EMBED_DATA__" in sent[1][1]
