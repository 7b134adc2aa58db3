"""A run too big to draw is refused before loading, with the way on; --subsample shows a part.

Client-free: the refusal and the subsample are checked on the loaded data and the CLI's exit
code, without a browser (issue #31: 1M states).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from core.data.projection import ProjectionParams
from core.errors import PPAError
from ppa_viewer.app.data import load_run, subsample_rows
from ppa_viewer.app.server import App, ViewConfig
from ppa_viewer.app.state import ProjectionStore, ViewerState
from ppa_viewer.cli import main as ppa_main


def test_a_run_over_the_limit_is_refused_with_the_way_on(syn_run: Path) -> None:
    with pytest.raises(PPAError) as e:
        load_run(syn_run, max_states=100)
    msg = str(e.value)
    assert "\n" not in msg and "400 states" in msg
    assert "--subsample 100" in msg and "--max-states 400" in msg
    with pytest.raises(PPAError, match="--max-states 100"):  # before a server is started
        App(ViewConfig(run=syn_run, port=0, projection="pca", max_states=100))
    assert load_run(syn_run, max_states=400).n == 400  # at the limit: drawn whole


def test_the_cli_says_it_in_one_line_and_exits_2(syn_run: Path, capsys) -> None:
    assert ppa_main(["view", str(syn_run), "--max-states", "100"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and err.startswith("ppa view: error:") and "--subsample" in err


def test_subsample_keeps_every_prototype_and_renumbers(syn_run: Path) -> None:
    full = load_run(syn_run)
    data = load_run(syn_run, max_states=100, subsample=100, seed=3)
    rows = subsample_rows(full, 100, seed=3)
    assert data.n == len(rows) and 100 <= data.n <= 100 + 2 * 3 + len(full.patches)
    np.testing.assert_array_equal(data.ds.latents, full.ds.latents[rows])
    np.testing.assert_array_equal(data.embedding, full.embedding[rows])
    np.testing.assert_array_equal(data.ds.episode, full.ds.episode[rows])
    for j in (0, 17, data.n - 1):  # frame j is row rows[j]'s
        assert data.ds.frame_jpeg(j) == full.ds.frame_jpeg(int(rows[j]))
    for name, p in data.prototype_sets.items():  # the same states, renumbered
        q = full.prototype_sets[name]
        np.testing.assert_array_equal(rows[p.index[p.valid]], q.index[q.valid])
    np.testing.assert_array_equal(rows[data.patches.anchors], full.patches.anchors)
    kept = data.patches.members >= 0
    np.testing.assert_array_equal(rows[data.patches.members[kept]], full.patches.members[kept])
    assert any("random" in n and "400" in n for n in data.notes)
    np.testing.assert_array_equal(load_run(syn_run, subsample=100, seed=3).ds.latents, data.ds.latents)

    st = ViewerState(data, ProjectionStore(data, use_disk_cache=False), params=ProjectionParams(method="pca"))
    p = st.panel(5)  # a state of the sample, explained against the kept prototypes
    assert p.expl is not None and p.episode == int(full.ds.episode[rows[5]])
    assert st.patch_discs(5) and st.proxy_positions() is not None
    assert len(st.coords) == data.n
