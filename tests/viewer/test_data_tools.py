"""Looking at the data, through viser's websocket protocol: colour by, go to, clear selection,
the CSV's columns, the marker legend, the exported page's title and legends."""

from __future__ import annotations

import csv
import io

import numpy as np
import pytest

from ppa_viewer.app.colouring import COLOURINGS, ramp
from ppa_viewer.app.data import GREY
from ppa_viewer.app.jump import resolve_jump
from ppa_viewer.app.legend import MARKERS, marker_kind, marker_legend_html

from .conftest import wait_for


def _session(app):
    return next(iter(app.sessions.values()))


def _click(ws, s, i: int) -> None:
    o = s.st.coords[i] + np.array([2.0, 2.0, 2.0])
    ws.click(o, s.st.coords[i] - o)
    wait_for(lambda: s.st.selected == i and f"**State {i}**" in s.gui_panel.content,
             what=f"state {i}'s panel")


def test_colour_by_time_recolours_the_states_with_a_colour_bar(served) -> None:
    app, ws = served
    s = _session(app)
    ds = s.st.data.ds
    ws.set(s.colour.gui_by, COLOURINGS["time"])
    wait_for(lambda: s.colour.current is not None and "colour:" in s.gui_legend.content,
             what="the time colouring and its colour bar")
    naive = np.array([ds.step[i] / (ds.step[ds.episode == ds.episode[i]].max() + 1) for i in range(len(ds))])
    np.testing.assert_array_equal(s.colour.current.values, naive)
    np.testing.assert_array_equal(np.asarray(s.draw.cloud.colors), ramp(naive, naive.min(), naive.max()))
    assert "time in episode" in s.gui_legend.content and "linear-gradient" in s.gui_legend.content
    # a greyed class stays grey under a colouring
    ws.set(s.gui_classes[1], False)
    wait_for(lambda: (np.asarray(s.draw.cloud.colors)[ds.labels == 1] == GREY).all(), what="class 1 grey")
    assert not (np.asarray(s.draw.cloud.colors)[ds.labels != 1] == GREY).all(1).any()
    ws.set(s.gui_classes[1], True)
    # similarity to the prototype a click picks
    ws.set(s.colour.gui_by, COLOURINGS["similarity"])
    wait_for(lambda: s.colour.current is not None and s.colour.current.key == "similarity",
             what="the similarity colouring")
    import asyncio

    asyncio.run_coroutine_threadsafe(s.select_prototype(2), app.server.get_event_loop()).result(10)
    names = s.live_names()
    wait_for(lambda: s.colour.current.title == f"similarity to {names[2]}", what="prototype 2 picked")
    sc = s.st.scorer()
    naive = np.array([sc.explain(ds.latents[i]).sims[2] for i in range(len(ds))])
    np.testing.assert_allclose(s.colour.current.values, naive, rtol=1e-9)
    ws.set(s.colour.gui_by, "class")
    wait_for(lambda: s.colour.current is None and "colour:" not in s.gui_legend.content, what="class colours")
    np.testing.assert_array_equal(np.asarray(s.draw.cloud.colors), s.st.palette[ds.labels])


def test_go_to_a_state_or_a_prototype(served) -> None:
    app, ws = served
    s = _session(app)
    ws.set(s.gui_jump, "123")
    wait_for(lambda: s.st.selected == 123 and "**State 123**" in s.gui_panel.content, what="state 123")
    ws.set(s.gui_jump, "p1")
    k1 = int(s.st.protos.index[1])
    wait_for(lambda: s.st.selected == k1, what="prototype p1's state")
    name = s.live_names()[0]
    ws.set(s.gui_jump, name.upper())
    wait_for(lambda: s.st.selected == int(s.st.protos.index[0]), what=f"prototype {name}'s state")


def test_go_to_says_what_it_cannot_find() -> None:
    rows, valid = np.array([5, 9, 0]), np.array([True, True, False])
    names = ["left#0", "right#0", "noop#0"]
    assert resolve_jump(" 17 ", 100, names, rows, valid) == 17
    assert resolve_jump("Right#0", 100, names, rows, valid) == 9
    assert resolve_jump("p0", 100, names, rows, valid) == 5
    for text, msg in [("100", "go to: no state 100: this run has states 0..99"),
                      ("-1", "go to: no state -1: this run has states 0..99"),
                      ("", "go to: type a state id or a prototype name"),
                      ("up#0", "go to: 'up#0' is neither a state id (0..99) nor a prototype "
                               "(left#0, right#0, noop#0)"),
                      ("noop#0", "go to: prototype noop#0 has no state (its class was never seen)")]:
        with pytest.raises(ValueError) as e:
            resolve_jump(text, 100, names, rows, valid)
        assert str(e.value) == msg


def _box_select(ws, s) -> None:
    from .test_state import _look_at_wxyz

    pos = np.array([2.0, -2.0, 1.5])
    ws.camera(pos, _look_at_wxyz(pos, np.zeros(3)), 1.0)
    wait_for(lambda: s.client.camera._state.update_timestamp != 0.0, what="camera state")
    ws.rect((0.3, 0.3), (0.7, 0.7))
    wait_for(lambda: len(s.selection) > 0, what="a box selection")


def test_csv_has_the_views_coordinates_outputs_similarities_contributions(served) -> None:
    app, ws = served
    s = _session(app)
    ds = s.st.data.ds
    _box_select(ws, s)
    rows = list(csv.DictReader(io.StringIO(s.export.csv().decode())))
    names = s.live_names()
    P, n_out = len(names), ds.outputs.shape[1]
    head = list(rows[0])
    assert head[:9] == ["id", "class", "class_name", "action", "episode", "step", "x", "y", "z"]
    assert head[9:9 + n_out] == [f"out_{j}" for j in range(n_out)] and head[9 + n_out] == "pwnet_class"
    assert head[10 + n_out:10 + n_out + P] == [f"sim_{n}" for n in names]
    assert len(head) == 10 + n_out + P + P * n_out and not any(h.startswith("z_") for h in head)
    points = np.asarray(s.draw.cloud.points)  # what the scene shows
    sc = s.st.scorer()
    assert [int(r["id"]) for r in rows] == list(s.selection)
    for r in rows:
        i = int(r["id"])
        assert [float(r[c]) for c in "xyz"] == list(points[i])  # exact: written with repr
        assert [float(r[f"out_{j}"]) for j in range(n_out)] == list(ds.outputs[i])
        e = sc.explain(ds.latents[i])
        assert int(r["pwnet_class"]) == e.action_class
        assert [float(r[f"sim_{n}"]) for n in names] == pytest.approx(list(e.sims), rel=1e-12)
        got = [float(r[f"contrib_{n}_{o}"]) for n in names for o in range(n_out)]
        assert got == pytest.approx(list(e.contributions.ravel()), rel=1e-12, abs=1e-15)
    ws.set(s.export.gui_latents, True)
    wait_for(lambda: s.export.gui_latents.value, what="the latents box")
    rows = list(csv.DictReader(io.StringIO(s.export.csv().decode())))
    d = ds.latents.shape[1]
    assert [float(rows[0][f"z_{j}"]) for j in range(d)] == list(ds.latents[int(rows[0]["id"])])


def test_clear_selection_empties_it_and_its_scene_nodes(served) -> None:
    app, ws = served
    s = _session(app)
    names = s.client.scene._handle_from_node_name
    _click(ws, s, 40)
    _box_select(ws, s)
    wait_for(lambda: {"/selection/point", "/selection/box", "/trajectory/line"} <= set(names),
             what="the selection's nodes")
    wait_for(lambda: "clicked state" in s.gui_markers.content and "box selection" in s.gui_markers.content,
             what="their legend entries")  # the legend follows the nodes in the same callback
    ws.set(s.export.gui_clear, True)
    wait_for(lambda: len(s.selection) == 0 and s.st.selected is None, what="the selection cleared")
    left = lambda: [n for n in names if n.startswith(("/selection", "/trajectory"))]  # noqa: E731
    wait_for(lambda: not left(), timeout=5, what=f"the selection's nodes gone: {left()}")
    assert s.export.gui_sel.content == "_no selection_" and "Click a state" in s.gui_panel.content
    wait_for(lambda: "clicked state" not in s.gui_markers.content
             and "box selection" not in s.gui_markers.content, what="their legend entries gone")
    assert s.step_target(+1) is None


def test_every_marker_drawn_has_a_legend_entry(served) -> None:
    app, ws = served
    s = _session(app)
    _click(ws, s, 60)
    _box_select(ws, s)
    names = s.client.scene._handle_from_node_name
    wait_for(lambda: "/selection/box" in names and "/selection/nearest" in names, what="all markers")
    s.draw.draw_live(s.st.coords[:5])  # what live mode draws
    s.refresh_markers()
    drawn = s.draw.drawn()
    kinds = {marker_kind(n) for n in drawn} - {None}
    assert "?" not in kinds, [n for n in drawn if marker_kind(n) == "?"]
    assert kinds == {"selected", "nearest", "box", "trajectory", "current", "prototype", "frame", "leader",
                     "theta_q", "theta_m", "arrows", "patches", "live"}
    wait_for(lambda: all(MARKERS[k][2] in s.gui_markers.content for k in kinds), what="the legend")
    assert marker_legend_html([]) == "" and marker_kind("/wholly/new/thing") == "?"


def test_exported_page_has_title_class_names_and_legend(served) -> None:
    app, ws = served
    s = _session(app)
    ds = s.st.data.ds
    _click(ws, s, 30)
    page = s.export.html()
    title = f"PPA Viewer · {ds.env_id} · {len(ds):,} states · z PCA"
    assert f"<title>{title}</title>" in page and "<title>Viser</title>" not in page
    legend = page[page.index('<div id="ppa-legend"'):page.rindex("</body>")]
    assert title in legend
    assert all(f"</span> {n}</span>" in legend for n in ds.class_names)
    assert all(MARKERS[k][2] in legend for k in ("selected", "prototype", "patches", "arrows"))
    assert "window.__VISER_EMBED_DATA__" in page
