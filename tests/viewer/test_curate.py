"""Human curation through the viewer's controls: browse, mark (K per class, the run's recorded
K), see the set, save it (who, atomically, off the event loop), train ``ppa pwnet`` on it."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from core.errors import PPAError
from core.rundir import RunDir
from core.types import RunSettings
from ppa_viewer.app.curate import Curation, typical_order
from ppa_viewer.app.data import load_run

from .conftest import serving, wait_for

REPO = Path(__file__).resolve().parents[2]
K = 2


def curation_run(src: Path, dest: Path, k: int = K) -> Path:
    """A copy of the run ``src`` with K = ``k`` recorded in RUN/settings.json (holdout 0.2)."""
    from core.data.dataset import load_dataset
    from core.data.split import split_rows

    run = shutil.copytree(src, dest, ignore=shutil.ignore_patterns("cache"))
    ds = load_dataset(run)
    RunDir(run).record(RunSettings(0.2, k), "test", np.unique(ds.episode[split_rows(ds, 0.2)[1]]))
    return run


def naive_typical(ds, c: int) -> list[int]:
    """Class c's training rows (every 5th episode held out), nearest their mean first."""
    eps = sorted(set(ds.episode.tolist()))
    held = set(eps[4::5]) or {eps[-1]}
    rows = [i for i in range(len(ds)) if ds.labels[i] == c and ds.episode[i] not in held]
    mu = np.mean([ds.latents[i].astype(np.float64) for i in rows], axis=0)
    dist = {i: float(np.sqrt(((ds.latents[i].astype(np.float64) - mu) ** 2).sum())) for i in rows}
    return sorted(rows, key=lambda i: (dist[i], i))


def test_typical_order_and_browse_match_the_naive_twin(syn_run, tmp_path) -> None:
    run = curation_run(syn_run, tmp_path / "run")
    cur = Curation(load_run(run))
    ds = cur.data.ds
    assert cur.k == K
    for c in range(ds.n_classes):
        want = naive_typical(ds, c)
        assert cur.class_rows(c).tolist() == want
        assert cur.browse(c, None, 0) == want[0]
        assert cur.browse(c, want[0], +1) == want[1] and cur.browse(c, want[0], -1) == want[-1]
        other = int(np.flatnonzero(ds.labels != c)[0])
        assert cur.browse(c, other, +1) == want[0]  # from a state of another class: the first
    assert typical_order(ds.latents, np.zeros(0, np.int64)).tolist() == []


def test_marking_rules_have_clear_errors(syn_run, tmp_path) -> None:
    run = curation_run(syn_run, tmp_path / "run")
    cur = Curation(load_run(run))
    ds = cur.data.ds
    a, b, c = naive_typical(ds, 0)[:3]
    held = int(np.flatnonzero(ds.episode == 4)[0])
    with pytest.raises(PPAError, match=rf"^state {held} \(episode 4\) is held out: prototypes are "
                                       rf"training states; browse '{ds.class_names[ds.labels[held]]}'"):
        cur.mark(held)
    assert cur.mark(a) == 0 and cur.mark(b) == 0
    with pytest.raises(PPAError, match=rf"^state {a} is marked already as a 'action 0' prototype$"):
        cur.mark(a)
    with pytest.raises(PPAError, match=rf"^'action 0' has its K = 2 prototypes already \(states {a}, "
                                       rf"{b}\): unmark one first$"):
        cur.mark(c)
    with pytest.raises(PPAError, match=r"^state 400 is outside the dataset \(400 states\)$"):
        cur.mark(400)
    assert cur.unmark(b) and not cur.unmark(b)
    assert cur.incomplete() == ["'action 0' has 1 of its K = 2 prototypes: browse it and mark 1 more",
                                "'action 1' has 0 of its K = 2 prototypes: browse it and mark 2 more",
                                "'action 2' has 0 of its K = 2 prototypes: browse it and mark 2 more"]
    with pytest.raises(PPAError, match="^a curated set needs the curator's name"):
        cur.save("  ")
    with pytest.raises(PPAError, match="^'action 0' has 1 of its K = 2 prototypes"):
        cur.save("Ada")
    assert not (run / "pwnet" / "human").exists()  # nothing half-written


def test_a_subsampled_view_refuses_curation(syn_run) -> None:
    data = load_run(syn_run, subsample=100)  # 100 drawn, plus every prototype and patch anchor
    with pytest.raises(PPAError, match=rf"^the viewer shows {len(data.ds)} of the run's 400 states "
                                       rf"\(--subsample\): curate on the whole run"):
        Curation(data)


def _wait_status(s, text: str) -> None:
    wait_for(lambda: text in s.curate.gui_status.content, what=f"the status {text!r} "
             f"(it says {s.curate.gui_status.content!r})")


def test_a_set_curated_with_the_controls_is_saved_and_trained(cp_master, tmp_path) -> None:
    """On a small real CartPole run (the shipped policy: ``ppa pwnet`` loads it)."""
    run = curation_run(cp_master, tmp_path / "run")
    with serving(run) as (_, ws, s):
        cp, ds = s.curate, s.st.data.ds
        picks = []
        for c, name in enumerate(ds.class_names):
            want = naive_typical(ds, c)
            ws.set(cp.gui_class, name)
            wait_for(lambda n=name: cp.gui_class.value == n, what=f"class {name}")
            ws.set(cp.gui_browse, "most typical")
            wait_for(lambda w=want: s.st.selected == w[0], what=f"{name}'s most typical state")
            wait_for(lambda w=want, n=name: f"selected: **state {w[0]}**, {n} (training state)"
                     in cp.gui_selected.content, what="the Curate tab's line on the state")
            ws.set(cp.gui_mark, True)
            _wait_status(s, f"marked state {want[0]} as a '{name}' prototype")
            wait_for(lambda: cp.gui_selected.content.endswith("(training state, **marked**)"),
                     what="the state shown as marked")
            if c == 0:  # the same state again: refused, with the reason (and saving too early)
                ws.set(cp.gui_mark, True)
                _wait_status(s, f"**Not marked:** state {want[0]} is marked already")
                ws.set(cp.gui_who, "")
                ws.set(cp.gui_save, True)
                _wait_status(s, "**Not saved:** a curated set needs the curator's name")
                ws.set(cp.gui_who, "Ada")
                wait_for(lambda: cp.gui_who.value == "Ada", what="the name")
                ws.set(cp.gui_save, True)
                _wait_status(s, f"**Not saved:** '{name}' has 1 of its K = 2 prototypes")
            ws.set(cp.gui_browse, "next ▶")
            wait_for(lambda w=want: s.st.selected == w[1], what=f"{name}'s next state")
            ws.set(cp.gui_mark, True)
            _wait_status(s, f"marked state {want[1]} as a '{name}' prototype")
            picks += want[:2]
        assert f"| {ds.class_names[1]} | {picks[2]}, {picks[3]} (2/2) |" in cp.gui_marked.content
        names = s.client.scene._handle_from_node_name
        for i in picks:  # the marked states are ringed in the scene
            np.testing.assert_allclose(names[f"/curation/marked/{i}"].position, s.st.coords[i], atol=1e-6)
        ws.set(cp.gui_save, True)
        _wait_status(s, "Saved 4 prototypes by Ada to")
        assert f"`ppa pwnet {run} --prototypes human`" in cp.gui_status.content
        # the saved set is offered at once, and shows the picks
        assert "human" in s.gui_source.options
        assert s.st.data.prototype_sets["human"].index.tolist() == picks
        ws.set(s.gui_source, "human")
        wait_for(lambda: s.st.source == "human" and len(s._gallery_items) == 4, what="the human set")
        np.testing.assert_allclose(names["/prototypes/3/marker"].position, s.st.coords[picks[3]], atol=1e-6)
    path = run / "pwnet" / "human" / "prototypes.json"
    doc = json.loads(path.read_text())
    assert doc["curation"]["curator"] == "Ada" and doc["curation"]["picked"] == 4
    assert [r["index"] for r in doc["prototypes"]] == picks
    assert [r["class"] for r in doc["prototypes"]] == [0, 0, 1, 1]
    assert not list(path.parent.glob("*.tmp*"))  # written atomically: no temp file left
    proc = subprocess.run([sys.executable, "-m", "ppa_viewer.cli", "pwnet", str(run), "--prototypes",
                           "human", "--epochs", "1"], capture_output=True, text=True, cwd=REPO)
    assert proc.returncode == 0, proc.stderr[-2000:]
    net = json.loads((run / "pwnet" / "human" / "pwnet.json").read_text())
    assert (run / "pwnet" / "human" / "model.pt").exists() and net["n_prototypes"] == 4
    assert net["meta"]["indices"] == picks and net["meta"]["meta"]["curation"]["curator"] == "Ada"
    trained = json.loads(path.read_text())
    assert [r["index"] for r in trained["prototypes"] if not r.get("filled")] == picks
    from core.pwnet.sources.human import curation_of

    assert curation_of(path)["curator"] == "Ada"  # kept where ppa pwnet puts it


def _mark_most_typical_and_save(ws, s, curator: str) -> None:
    """Through the Curate tab: mark each class's most typical state, then press save."""
    cp = s.curate
    for c, name in enumerate(s.st.data.ds.class_names):
        ws.set(cp.gui_class, name)
        wait_for(lambda n=name: cp.gui_class.value == n, what=f"class {name}")
        ws.set(cp.gui_browse, "most typical")
        wait_for(lambda c=c: s.st.selected == int(cp.cur.class_rows(c)[0]), what="its state")
        ws.set(cp.gui_mark, True)
        _wait_status(s, "marked state")
    ws.set(cp.gui_who, curator)
    wait_for(lambda: cp.gui_who.value == curator, what="the name")
    ws.set(cp.gui_save, True)


def test_a_saved_set_reaches_every_client(syn_run, tmp_path) -> None:
    """A set curated by one client is offered to a second client already connected."""
    from .conftest import WsClient

    run = curation_run(syn_run, tmp_path / "run", k=1)
    with serving(run) as (app, ws, s):
        other_ws = WsClient(app.url)
        try:
            wait_for(lambda: len(app.sessions) == 2, what="the second client")
            other = next(x for x in app.sessions.values() if x is not s)
            assert "human" not in other.gui_source.options
            _mark_most_typical_and_save(ws, s, "Lin")
            _wait_status(s, "Saved 3 prototypes by Lin")
            wait_for(lambda: "human" in other.gui_source.options, what="the set in the other client")
            assert "human" in s.gui_source.options
            other_ws.set(other.gui_source, "human")
            wait_for(lambda: other.st.source == "human" and len(other._gallery_items) == 3,
                     what="the other client showing the human set")
        finally:
            other_ws.close()


def test_saving_does_not_block_the_event_loop(syn_run, tmp_path, monkeypatch) -> None:
    """While the set is written (here held back until the test lets it go), clicks are served."""
    import threading

    run = curation_run(syn_run, tmp_path / "run", k=1)
    release, started = threading.Event(), threading.Event()
    real = Curation.save

    def slow_save(self, curator):
        started.set()
        assert release.wait(30), "never released"
        return real(self, curator)

    monkeypatch.setattr(Curation, "save", slow_save)
    with serving(run) as (_, ws, s):
        cp = s.curate
        _mark_most_typical_and_save(ws, s, "Lin")
        assert started.wait(10)
        wait_for(lambda: cp.gui_save.disabled, what="the save button greyed out while saving")
        i = 77
        o = s.st.coords[i] + 2.0
        ws.click(o, s.st.coords[i] - o)
        wait_for(lambda: s.st.selected == i and f"**State {i}**" in s.gui_panel.content,
                 what="a click served while the set is being saved")
        # the Curate tab shows the state clicked: its frame, and that it may be marked
        wait_for(lambda: cp.gui_frame.label == f"state {i}: {s.st.data.ds.class_names[s.st.data.ds.labels[i]]}",
                 what="the Curate tab's frame")
        np.testing.assert_array_equal(cp.gui_frame.image, s.st.data.ds.frame(i))
        held = int(np.flatnonzero(s.st.data.ds.episode == 4)[0])
        o = s.st.coords[held] + 2.0
        time.sleep(0.35)
        ws.click(o, s.st.coords[held] - o)
        wait_for(lambda: "(held out: not a prototype)" in cp.gui_selected.content and
                 f"**state {held}**" in cp.gui_selected.content, what="a held-out state's line")
        assert not (run / "pwnet" / "human").exists()
        release.set()
        _wait_status(s, "Saved 3 prototypes by Lin")
        assert not cp.gui_save.disabled
