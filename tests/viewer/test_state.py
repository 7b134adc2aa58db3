"""Viewer logic without a browser or server: picking, filtering, panel, geometry, CSV."""

from __future__ import annotations

import csv
import io
import re

import numpy as np
import pytest

from core.data.projection import ProjectionParams
from ppa_viewer.app.data import GREY, load_run
from ppa_viewer.app.explain import LatentScorer, PWNetScorer
from ppa_viewer.app.state import (
    ProjectionStore,
    ViewerState,
    episode_rows,
    pick_point,
    point_colors,
    project_to_screen,
    rect_select,
)
from ppa_viewer.app.table import selection_csv


@pytest.fixture()
def st(syn_run) -> ViewerState:
    data = load_run(syn_run)
    return ViewerState(data, ProjectionStore(data), params=ProjectionParams(method="pca"))


def _look_at_wxyz(pos: np.ndarray, target: np.ndarray) -> np.ndarray:
    """OpenCV camera (+Z forward, +Y down) at ``pos`` looking at ``target``, world up +Z."""
    f = target - pos
    f /= np.linalg.norm(f)
    r = np.cross(f, [0, 0, 1.0])
    r /= np.linalg.norm(r)
    d = np.cross(f, r)
    R = np.stack([r, d, f], 1)  # columns: camera x, y, z in world
    w = np.sqrt(max(1e-12, 1 + np.trace(R))) / 2
    return np.array([w, (R[2, 1] - R[1, 2]) / (4 * w), (R[0, 2] - R[2, 0]) / (4 * w),
                     (R[1, 0] - R[0, 1]) / (4 * w)])


def test_pick_point_hits_the_point_on_the_ray() -> None:
    rng = np.random.default_rng(0)
    P = rng.normal(size=(1000, 3))
    o = np.array([5.0, 0, 0])
    for i in (0, 17, 999):
        assert pick_point(P, o, P[i] - o, max_angle=0.01) == i
    assert pick_point(P, o, np.array([1.0, 0, 0])) is None  # pointing away: nothing in front
    assert pick_point(P, o, np.array([-1.0, 5.0, 5.0])) is None  # into empty space


def test_click_at_known_point_fills_panel(st: ViewerState) -> None:
    ds = st.data.ds
    i = 123
    o = st.coords[i] + np.array([3.0, -2.0, 1.0])
    panel = st.click(o, st.coords[i] - o)
    assert panel is not None and panel.index == i and st.selected == i
    assert panel.class_name == ds.class_names[ds.labels[i]]
    assert panel.episode == ds.episode[i] and panel.step == ds.step[i]
    assert f"**State {i}**" in panel.markdown and panel.bb_action.startswith(str(int(ds.actions[i, 0])))
    e = panel.expl
    assert e is not None and e.sims.shape == (len(st.protos),)
    assert e.nearest == int(np.nanargmax(e.sims)) and "◀ nearest" in panel.markdown
    # discrete W' is the identity: each prototype's contribution goes to its own class only
    for j, c in enumerate(st.protos.label):
        assert np.count_nonzero(e.contributions[j]) <= 1 and e.contributions[j][c] == pytest.approx(e.sims[j])


def test_class_filter_greys_exactly_that_class(st: ViewerState) -> None:
    labels = st.data.ds.labels
    base = st.colors()
    st.set_class_visible(1, False)
    cols = st.colors()
    assert (cols[labels == 1] == GREY).all()
    np.testing.assert_array_equal(cols[labels != 1], base[labels != 1])
    assert len(cols) == len(labels)  # greyed, not hidden
    st.set_class_visible(1, True)
    np.testing.assert_array_equal(st.colors(), base)
    assert (point_colors(labels, {0, 2}, st.palette)[labels != 1] == GREY).all()


def test_rect_select_matches_screen_projection(st: ViewerState) -> None:
    pos = np.array([2.0, -2.0, 1.5])
    wxyz = _look_at_wxyz(pos, np.zeros(3))
    uv, front = project_to_screen(np.zeros((1, 3)), pos, wxyz, 1.0, 1.6)
    np.testing.assert_allclose(uv[0], [0.5, 0.5], atol=1e-9)  # the look-at point is centred
    rows = rect_select(st.coords, pos, wxyz, 1.0, 1.6, (0.4, 0.4), (0.6, 0.6))
    uv, _ = project_to_screen(st.coords, pos, wxyz, 1.0, 1.6)
    inside = np.flatnonzero(((uv >= 0.4) & (uv <= 0.6)).all(1))
    np.testing.assert_array_equal(rows, inside)
    assert 0 < len(rows) < len(st.coords)
    # everything when the box is the whole screen (all points are in front)
    assert len(rect_select(st.coords, pos, wxyz, 1.0, 1.6, (-9, -9), (9, 9))) == len(st.coords)


def test_selection_csv(st: ViewerState) -> None:
    ds = st.data.ds
    rows = np.array([3, 50, 201])
    table = list(csv.DictReader(io.StringIO(selection_csv(ds, rows).decode())))
    assert [int(r["id"]) for r in table] == [3, 50, 201]
    for r, i in zip(table, rows, strict=True):
        assert int(r["class"]) == ds.labels[i] and int(r["episode"]) == ds.episode[i]
        assert int(r["step"]) == ds.step[i] and int(r["action"]) == int(ds.actions[i, 0])


def test_episode_rows_in_step_order(st: ViewerState) -> None:
    ds = st.data.ds
    rows = episode_rows(ds, 2)
    assert (ds.episode[rows] == 2).all() and (np.diff(ds.step[rows]) > 0).all()


def test_prototypes_proxies_and_patches_geometry(st: ViewerState) -> None:
    pos = st.prototype_positions()
    np.testing.assert_array_equal(pos, st.coords[st.protos.index])
    q, m = st.proxy_positions()
    assert q.shape == m.shape == (len(st.data.proxies.theta_q), 3) and np.isfinite(q).all()
    lo, hi = st.coords.min(0), st.coords.max(0)
    discs = st.patch_discs(10)
    assert sum(len(f) for _, f in discs.values()) == 10 * 24
    for verts, faces in discs.values():
        assert faces.max() < len(verts)
        span = hi - lo
        assert ((verts >= lo - span) & (verts <= hi + span)).all()
    st.space = "embedding"
    assert st.coords.shape == (len(st.data.ds), 3)
    assert st.proxy_positions()[0].shape == q.shape
    assert sum(len(f) for _, f in st.patch_discs(3).values()) == 3 * 24


def test_prototype_sets_switch(st: ViewerState) -> None:
    assert set(st.data.prototype_sets) == {"ppa", "kmeans"}
    st.source = "kmeans"
    assert isinstance(st.scorer(), LatentScorer) and st.proxy_positions() is None  # no proxies
    np.testing.assert_array_equal(st.prototype_positions(), st.coords[st.data.prototype_sets["kmeans"].index])


def test_bare_run_degrades(bare_run) -> None:
    data = load_run(bare_run)
    st = ViewerState(data, ProjectionStore(data, use_disk_cache=False), params=ProjectionParams(method="pca"))
    assert data.spaces == ["z"] and st.protos is None and st.proxy_positions() is None
    assert st.patch_discs(5) == {}
    p = st.panel(0)
    assert p.expl is None and "run discovery" in p.markdown
    assert any("no prototypes" in n for n in data.notes)


def test_real_pwnet_scorer(tmp_path, syn_run) -> None:
    """A PW-Net saved by core.pwnet is used for its set; sims/contributions/action come from it."""
    import shutil

    from ppa_viewer.app.synthetic import write_pwnet

    run = tmp_path / "run"
    shutil.copytree(syn_run, run)
    net = write_pwnet(run)
    data = load_run(run)
    ds = data.ds
    st = ViewerState(data, ProjectionStore(data), params=ProjectionParams(method="pca"))
    sc = st.scorer()
    assert isinstance(sc, PWNetScorer)
    e = sc.explain(ds.latents[5])
    np.testing.assert_allclose(e.sims, net.similarities(ds.latents[5:6])[0], rtol=1e-5)
    assert e.action_class == int(net.predict(ds.latents[5:6])[0])
    assert "PW-Net trained" in st.panel(5).markdown


def test_continuous_actions_panel_and_csv(tmp_path) -> None:
    """Box actions: canonical W' rows, per-control contributions, vector actions in CSV."""
    from ppa_viewer.app.synthetic import write_standin_discovery, write_synthetic_dataset

    write_synthetic_dataset(tmp_path, n=280, d=8, box_dim=2)
    write_standin_discovery(tmp_path, n_patches=4)
    data = load_run(tmp_path)
    ds = data.ds
    assert ds.discretizer.kind == "box" and ds.n_classes == 4
    st = ViewerState(data, ProjectionStore(data), params=ProjectionParams(method="pca"))
    p = st.panel(9)
    assert p.bb_action.startswith("[") and re.search(r"on\sa[01]\s", p.markdown + " ")  # control names
    canon = ds.discretizer.canonical_actions(2)
    for j, c in enumerate(st.protos.label):  # prototype j pushes its class's control, with its sign
        np.testing.assert_allclose(p.expl.contributions[j], p.expl.sims[j] * canon[c])
    head = selection_csv(ds, np.array([0, 1])).decode().splitlines()[0]
    assert head == "id,class,class_name,action_0,action_1,episode,step"


def test_box_contributions_name_the_control() -> None:
    """A continuous action's contribution says which control it drives ("on gas", not "a[1]")."""
    from ppa_viewer.app.explain import Explanation
    from ppa_viewer.app.state import Panel, panel_markdown

    e = Explanation(sims=np.array([0.5, 0.2]), contributions=np.array([[0.0, 0.5, 0.0],
                                                                       [-0.2, 0.0, 0.0]]),
                    output=np.array([-0.2, 0.5, 0.0]), action_class=0, nearest=0, source="test")
    p = Panel(index=3, class_name="gas", label=0, episode=0, step=3, reward=0.0,
              bb_action="[0, 0.5, 0]", bb_output=np.zeros(3), expl=e,
              proto_names=["gas#0", "left#0"])
    md = panel_markdown(p, ["gas", "brake", "left", "right"], discrete=False,
                        controls=("steer", "gas", "brake"))
    assert "+0.50\u00a0on\u00a0gas" in md  # no-break spaces: the column never wraps
    md = md.replace("\u00a0", " ")
    assert "+0.50 on gas" in md and "-0.20 on steer" in md and "a[" not in md


def test_stand_in_scorer_is_pwnets_identity_module(st: ViewerState) -> None:
    """The numpy stand-in computes what PW-Net's ``identity`` module does (float32 distances)."""
    import torch

    from core.pwnet.model import OutputSpec, PWNetModule

    st.source = "kmeans"
    sc = st.scorer()
    assert isinstance(sc, LatentScorer)
    module = PWNetModule(torch.as_tensor(sc.zp), OutputSpec("discrete", sc.W), projection="identity").eval()
    for i in (0, 57, 399):
        z = st.data.ds.latents[i]
        with torch.inference_mode():
            want = module.similarities(torch.as_tensor(z)[None])[0].numpy()
        np.testing.assert_allclose(sc.explain(z).sims, want, rtol=1e-5, atol=1e-5)


def test_the_viewer_starts_and_explains_without_torch(syn_run) -> None:
    """Serving a run without a trained PW-Net imports no torch (about 180 MB and seconds of the
    first frame at 100k states, issue #31): load, project, pick, panel, patches, proxies."""
    import subprocess
    import sys

    code = f"""
import sys
import numpy as np
from core.data.projection import ProjectionParams
from ppa_viewer.app.server import App, ViewConfig
from ppa_viewer.app.data import load_run
from ppa_viewer.app.state import ProjectionStore, ViewerState
data = load_run({str(syn_run)!r})
st = ViewerState(data, ProjectionStore(data, use_disk_cache=False), params=ProjectionParams(method="pca"))
assert st.panel(3).expl is not None and st.patch_discs(5) and st.proxy_positions() is not None
bad = sorted(m for m in ("torch", "numba", "umap", "sklearn") if m in sys.modules)
print(",".join(bad) or "clean")
"""
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "clean"


def _arrow_segments_naive(path, head=0.03, spread=0.5):
    """Each leg a -> b: the shaft, then two strokes from b back along the leg, spread either
    side in the plane spanned by the leg and a normal to it, written leg by leg."""
    out = []
    for i in range(len(path) - 1):
        a, b = np.asarray(path[i], float), np.asarray(path[i + 1], float)
        out.append([a, b])
        length = np.sqrt(((b - a) ** 2).sum())
        if length == 0:
            out += [[b, b], [b, b]]
            continue
        d = (b - a) / length
        n = np.array([d[1], -d[0], 0.0])  # d x z
        if np.sqrt((n ** 2).sum()) < 1e-6:
            n = np.array([0.0, d[2], -d[1]])  # d x x
        n = n / np.sqrt((n ** 2).sum())
        h = min(head, length / 2)
        out += [[b, b - h * d - h * spread * n], [b, b - h * d + h * spread * n]]
    return np.array(out)


@pytest.mark.parametrize("path", [
    np.random.default_rng(0).normal(size=(3, 3)),
    np.array([[0, 0, 0], [0, 0, 1.0], [0, 0, 1.0]]),  # a vertical leg, then a zero-length one
    np.array([[0, 0, 0], [0.01, 0, 0]]),  # shorter than twice the head
])
def test_arrow_segments_agree_with_naive(path) -> None:
    from ppa_viewer.app.scene import arrow_segments

    got = arrow_segments(path)
    want = _arrow_segments_naive(path)
    assert got.shape == (3 * (len(path) - 1), 2, 3) and got.dtype == np.float32
    for leg in range(len(path) - 1):  # the two strokes in either order
        g, w = got[3 * leg:3 * leg + 3], want[3 * leg:3 * leg + 3]
        np.testing.assert_allclose(g[0], w[0], atol=1e-6)
        assert (np.allclose(g[1:], w[1:], atol=1e-6) or np.allclose(g[1:], w[[2, 1]], atol=1e-6))
