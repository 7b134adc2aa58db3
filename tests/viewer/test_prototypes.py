"""Prototypes in the scene and the panel: frames clear of the cloud and facing the camera,
a click on a frame / marker / gallery picture selecting that prototype, its trust figures."""

from __future__ import annotations

import asyncio
import json
import shutil
import time
from pathlib import Path

import numpy as np
import pytest
from viser import _messages

from ppa_viewer.app.frame_layout import FRAME_GAP, ball_box, frame_centres, half_diagonal
from ppa_viewer.app.gallery import parse_pick, picture_html
from ppa_viewer.app.prototype_panel import not_measured

from .conftest import serving, wait_for

# trust records in the layout core.bench.prototype_trust.trust_records writes
TRUST = [{"seeds": 5, "seeds_agreeing": 4, "seed_support": 0.8, "same_state_seeds": 2,
          "radius": 0.2, "rho_z": 0.61, "typicality": 0.9375, "coverage": 0.71, "purity": 0.985},
         {"seeds": 5, "seeds_agreeing": 1, "seed_support": 0.2, "same_state_seeds": 0,
          "radius": 0.2, "rho_z": 0.61, "typicality": 0.125, "coverage": 0.33, "purity": 0.5},
         {"seeds": 5, "seeds_agreeing": 5, "seed_support": 1.0, "same_state_seeds": 5,
          "radius": 0.2, "rho_z": 0.61, "typicality": 1.0, "coverage": None, "purity": None}]


def trusted_run(syn_run: Path, dest: Path) -> Path:
    """A copy of the synthetic run whose ppa prototypes carry trust records (kmeans' do not)."""
    return add_trust(shutil.copytree(syn_run, dest, ignore=shutil.ignore_patterns("cache")))


def add_trust(run: Path) -> Path:
    """Write :data:`TRUST` into the records of ``run``'s discovery/prototypes.json."""
    path = run / "discovery" / "prototypes.json"
    recs = json.loads(path.read_text())
    for r, t in zip(recs, TRUST, strict=True):
        r["trust"] = t
    path.write_text(json.dumps(recs))
    return run


@pytest.fixture()
def trusted(syn_run, tmp_path):
    with serving(trusted_run(syn_run, tmp_path / "run")) as served:
        yield served


# ------------------------------------------------------------------ layout (naive twin)

def naive_centres(S, X, a, gap=FRAME_GAP, max_steps=400):
    """frame_layout's rule, written from its docstring: a loop over every state."""
    m = [sum(p[d] for p in S) / len(S) for d in range(3)]
    out = []
    for x in X:
        d = [x[j] - m[j] for j in range(3)]
        r = sum(v * v for v in d) ** 0.5
        u = [v / r for v in d] if r > 1e-9 else [0.0, 0.0, 1.0]
        for j in range(max_steps):
            c = [m[q] + u[q] * (r + a + j * a / 2) for q in range(3)]
            ok = all(sum((s[q] - c[q]) ** 2 for q in range(3)) ** 0.5 >= a + gap for s in S)
            ok = ok and all(sum((o[q] - c[q]) ** 2 for q in range(3)) ** 0.5 >= 2 * a + gap for o in out)
            if ok:
                break
        out.append(c)
    return np.array(out)


def test_frame_centres_match_the_naive_rule_and_clear_the_cloud() -> None:
    rng = np.random.default_rng(3)
    S = rng.normal(0, 1, (300, 3))
    X = S[[5, 17, 17, 200, 42]]  # a repeated prototype must still get its own place
    a = half_diagonal(0.36, 0.36)
    got = frame_centres(S, X, a)
    np.testing.assert_allclose(got, naive_centres(S.tolist(), X.tolist(), a), atol=1e-12)
    d_states = np.linalg.norm(got[:, None] - S[None], axis=2).min(1)
    assert (d_states >= a + FRAME_GAP - 1e-12).all()
    d_frames = np.linalg.norm(got[:, None] - got[None], axis=2) + np.eye(len(got)) * 99
    assert d_frames.min() >= 2 * a + FRAME_GAP - 1e-12
    # each frame lies on the ray from the cloud's mean through its prototype, beyond it
    u = (X - S.mean(0)) / np.linalg.norm(X - S.mean(0), axis=1, keepdims=True)
    v = got - S.mean(0)
    np.testing.assert_allclose(np.cross(u, v), 0, atol=1e-9)
    assert ((v * u).sum(1) > np.linalg.norm(X - S.mean(0), axis=1)).all()
    box = ball_box(got[0], a)
    assert box.shape == (8, 3) and np.allclose(box.min(0), got[0] - a) and np.allclose(box.max(0), got[0] + a)


def _frames_clear(s) -> None:
    names = s.client.scene._handle_from_node_name
    p = s.st.protos
    for k in np.flatnonzero(p.valid):
        fr = names[f"/prototypes/{k}/frame"]
        a = half_diagonal(fr.render_width, fr.render_height)
        d = np.linalg.norm(s.st.coords - np.asarray(fr.position), axis=1).min()
        assert d >= a + FRAME_GAP - 1e-6, f"frame {k} overlaps a state ({d:.3f} < {a:.3f})"
        assert f"/prototypes/{k}/leader" in names
    # the camera fit sees every frame's ball
    ext = s.draw.extent_points()
    for k in np.flatnonzero(p.valid):
        c = np.asarray(names[f"/prototypes/{k}/frame"].position)
        assert (ext.min(0) <= c - a + 1e-6).all() and (ext.max(0) >= c + a - 1e-6).all()


def test_frames_are_clear_of_the_cloud_in_the_scene(served) -> None:
    app, ws = served
    s = next(iter(app.sessions.values()))
    _frames_clear(s)
    # another layout (the embedding space): the frames move out of the new cloud
    before = np.asarray(s.client.scene._handle_from_node_name["/prototypes/0/frame"].position).copy()
    fit0 = s.last_fit
    ws.set(s.gui_space, "embedding")
    wait_for(lambda: s.gui_space.value == "embedding", what="the space chosen")
    ws.set(s.gui_apply, True)
    # Apply redraws, then fits the camera: a new fit means the frames are drawn
    wait_for(lambda: s.st.space == "embedding" and s.last_fit is not fit0, what="the new layout")
    assert not np.allclose(s.client.scene._handle_from_node_name["/prototypes/0/frame"].position, before)
    _frames_clear(s)


def test_frames_turn_to_face_the_camera(served) -> None:
    """A camera message from the client turns every frame to the camera's orientation: the
    image's local axes (+X right, +Y down, seen from -Z) are then the camera's."""
    app, ws = served
    s = next(iter(app.sessions.values()))
    names = s.client.scene._handle_from_node_name
    frames = [names[f"/prototypes/{k}/frame"] for k in np.flatnonzero(s.st.protos.valid)]
    for wxyz in ((0.9238795, 0.3826834, 0.0, 0.0), (0.5, -0.5, 0.5, 0.5)):
        ws.camera((1.0, -2.0, 0.5), wxyz, 1.0)
        wait_for(lambda w=wxyz: all(np.allclose(f.wxyz, w, atol=1e-6) for f in frames),
                 what=f"the frames turned to {wxyz}")
    # a redraw (another set) keeps facing the camera
    s.gui_source.value = "kmeans"
    wait_for(lambda: s.st.source == "kmeans" and "/prototypes/0/theta_q" not in names,
             what="the k-means prototypes")
    # (while the set is redrawn the frame's node is briefly gone: wait for it, not fail)
    wait_for(lambda: (f := names.get("/prototypes/0/frame")) is not None
             and np.allclose(f.wxyz, (0.5, -0.5, 0.5, 0.5), atol=1e-6),
             what="the new frames facing the camera")


# ------------------------------------------------------------------ selection + trust

def _panel_has(s, *texts: str) -> bool:
    return all(t in s.gui_panel.content for t in texts)


def test_a_frame_click_selects_its_prototype_with_trust(trusted) -> None:
    app, ws, s = trusted
    p, ds = s.st.protos, s.st.data.ds
    k = 1
    # the frame's own click message, as the page sends it for a click on the image
    ws.send(_messages.SceneNodeClickMessage(f"/prototypes/{k}/frame", None, (0.0, 0.0, 5.0),
                                            (0.0, 0.0, -1.0), (0.5, 0.5), None,
                                            s.client.scene._owner_id))
    cname = ds.class_names[int(p.label[k])]
    wait_for(lambda: _panel_has(s, f"Prototype of {cname}"), what="the prototype's panel")
    assert s.st.selected == int(p.index[k]) and s.proto_selected == k
    assert s.gui_frame.label == f"prototype of {cname}: state {int(p.index[k])}"
    t = TRUST[k]
    assert _panel_has(s, f"| seed support | {t['seed_support']:.2f} — {t['seeds_agreeing']} of "
                         f"{t['seeds']} seeds", f"| typicality | {t['typicality']:.2f}",
                      f"| coverage | {t['coverage']:.2f}", f"| purity | {t['purity']:.2f}")
    assert f"**State {int(p.index[k])}**" in s.gui_panel.content  # the state's explanation follows
    # a prototype whose coverage was not measurable says so, not 0
    loop = app.server.get_event_loop()
    asyncio.run_coroutine_threadsafe(s.select_prototype(2), loop).result(10)
    assert _panel_has(s, "| coverage | not measurable — ", "| purity | not measurable — ",
                      "| typicality | 1.00")
    # a plain state click leaves prototype mode
    i = next(i for i in range(77, len(ds)) if i not in set(p.index.tolist()))
    time.sleep(0.35)  # a scene click right after a node click is taken as that node's
    o = s.st.coords[i] + np.array([2.0, 2.0, 2.0])
    ws.click(o, s.st.coords[i] - o)
    wait_for(lambda: s.st.selected == i and f"**State {i}**" in s.gui_panel.content,
             what="the plain state")
    assert "Prototype of" not in s.gui_panel.content and s.proto_selected is None


def test_a_gallery_pick_selects_that_prototype_and_unmeasured_sets_say_so(trusted) -> None:
    app, ws, s = trusted
    p, ds = s.st.protos, s.st.data.ds
    ws.set(s._gui_pick, "0:1")
    cname = ds.class_names[int(p.label[0])]
    wait_for(lambda: _panel_has(s, f"Prototype of {cname}", "| seed support | 0.80"),
             what="the gallery pick's panel")
    assert s.st.selected == int(p.index[0])
    # the same picture again (a new count) and a foreign value
    ws.set(s._gui_pick, "garbage")
    ws.set(s._gui_pick, "0:2")
    # the kmeans set has no trust records: the panel names the command
    s.gui_source.value = "kmeans"
    wait_for(lambda: s.st.source == "kmeans", what="the k-means set")
    km = s.st.protos
    ws.set(s._gui_pick, "1:3")
    wait_for(lambda: s.st.selected == int(km.index[1]) and "Prototype of" in s.gui_panel.content,
             what="the k-means prototype")
    assert not_measured(s.st.data.run_dir) in s.gui_panel.content
    assert f"run `ppa trust {s.st.data.run_dir}`" in s.gui_panel.content


def test_gallery_pictures_and_picks() -> None:
    img = np.zeros((8, 8, 3), np.uint8)
    html = picture_html(img, 3, "action 0#0 <b>")
    assert 'data-ppa-proto="3"' in html and "&lt;b&gt;" in html and "data:image/jpeg;base64," in html
    assert parse_pick("3:1") == 3 and parse_pick("12:40") == 12
    assert parse_pick("") is None and parse_pick("x:1") is None and parse_pick("3") is None
    assert parse_pick("-1:2") is None
