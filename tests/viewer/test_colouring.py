"""Colourings and batched explanations against naive, row-by-row computations from their
definitions (disagreement = PW-Net class != black-box class, return = the episode's summed
reward, time = step / episode length, similarity = explain(z).sims[k])."""

from __future__ import annotations

import shutil
from dataclasses import replace

import numpy as np
import pytest

from core.data.projection import ProjectionParams
from ppa_viewer.app.batch import explain_batch, similarities
from ppa_viewer.app.colouring import VIRIDIS, compute_colouring, ramp
from ppa_viewer.app.data import load_run
from ppa_viewer.app.explain import LatentScorer, PWNetScorer
from ppa_viewer.app.legend import colour_bar_html
from ppa_viewer.app.state import ProjectionStore, ViewerState


def _state(run) -> ViewerState:
    data = load_run(run)
    return ViewerState(data, ProjectionStore(data), params=ProjectionParams(method="pca"))


@pytest.fixture(scope="module")
def pwnet_run(tmp_path_factory, syn_run):
    """The synthetic run with a PW-Net taught that class 2's states act as class 0 (so that it
    disagrees with the black box there)."""
    from ppa_viewer.app.synthetic import write_pwnet

    run = tmp_path_factory.mktemp("pw") / "run"
    shutil.copytree(syn_run, run)
    labels = load_run(run).ds.labels
    write_pwnet(run, epochs=3, labels=np.where(labels == 2, 0, labels))
    return run


@pytest.fixture(scope="module")
def box_run(tmp_path_factory):
    from ppa_viewer.app.synthetic import write_standin_discovery, write_synthetic_dataset

    run = tmp_path_factory.mktemp("box")
    write_synthetic_dataset(run, n=280, d=8, box_dim=2, episode_len=40)
    write_standin_discovery(run, n_patches=4)
    return run


@pytest.mark.parametrize("which", ["latent", "pwnet", "box"])
def test_batched_explanations_equal_explain_row_by_row(which, syn_run, pwnet_run, box_run) -> None:
    st = _state({"latent": syn_run, "pwnet": pwnet_run, "box": box_run}[which])
    sc = st.scorer()
    assert isinstance(sc, PWNetScorer if which == "pwnet" else LatentScorer)
    ds = st.data.ds
    rows = np.arange(0, len(ds), 7)
    b = explain_batch(sc, ds.latents[rows])
    # numpy's stand-in sums in the same order either way; torch's float32 batch matmul differs
    # from a one-row one in the last bits
    tol = {"rtol": 1e-5, "atol": 1e-6} if which == "pwnet" else {"rtol": 1e-12, "atol": 0.0}
    for r, i in enumerate(rows):
        e = sc.explain(ds.latents[i])
        np.testing.assert_allclose(b.sims[r], e.sims, equal_nan=True, **tol)
        np.testing.assert_allclose(b.contributions[r], e.contributions, **tol)
        assert b.classes[r] == e.action_class
    np.testing.assert_array_equal(similarities(sc, ds.latents[rows]), b.sims)


@pytest.mark.parametrize("which", ["stand-in", "pwnet"])
def test_disagreement_is_pwnet_class_against_the_black_box(which, syn_run, pwnet_run) -> None:
    st = _state(pwnet_run if which == "pwnet" else syn_run)
    ds, sc = st.data.ds, st.scorer()
    c = compute_colouring("disagreement", ds, sc)
    naive = np.array([float(sc.explain(ds.latents[i]).action_class != ds.labels[i]) for i in range(len(ds))])
    np.testing.assert_array_equal(c.values, naive)
    assert 0 < naive.sum() < len(ds), f"the {which} should disagree somewhere, not everywhere"
    assert f"{int(naive.sum()):,} of {len(ds):,} differ" in c.title
    rgb = {tuple(int(v) for v in x) for x in c.colours[naive == 1]}
    assert rgb == {c.categories[1][0]} and c.categories[1][1] == "PW-Net differs"
    assert "PW-Net differs" in colour_bar_html(c) and "agree" in colour_bar_html(c)


def test_return_and_time_colourings_follow_their_definitions(syn_run) -> None:
    st = _state(syn_run)
    rng = np.random.default_rng(3)
    # rewards that differ between episodes (the synthetic run gives 1 per step), and an
    # episode cut short, as a dataset's last one is
    keep = np.flatnonzero(~((st.data.ds.episode == 2) & (st.data.ds.step >= 30)))
    ds = replace(st.data.ds, rewards=rng.normal(0, 1, len(st.data.ds)).astype(np.float32))
    ds = replace(ds, **{k: getattr(ds, k)[keep] for k in ("latents", "outputs", "actions", "labels",
                                                           "rewards", "dones", "episode", "step")})
    ret = compute_colouring("return", ds)
    tim = compute_colouring("time", ds)
    for i in range(len(ds)):
        same = [j for j in range(len(ds)) if ds.episode[j] == ds.episode[i]]
        assert ret.values[i] == pytest.approx(sum(float(ds.rewards[j]) for j in same), abs=1e-9)
        length = max(int(ds.step[j]) for j in same) + 1
        assert tim.values[i] == ds.step[i] / length
    assert (ret.lo, ret.hi) == (ret.values.min(), ret.values.max()) and ret.lo < ret.hi
    assert tim.values[ds.episode == 2].max() == 29 / 30  # the cut episode: its recorded length
    np.testing.assert_array_equal(ret.colours, ramp(ret.values, ret.lo, ret.hi))
    bar = colour_bar_html(tim)
    assert "time in episode" in bar and "linear-gradient" in bar and f"{tim.hi:.3g}" in bar
    flat = compute_colouring("return", replace(ds, rewards=np.ones(len(ds), np.float32)))
    assert flat.lo != flat.hi  # 1 per step, the cut episode is shorter: returns 30 and 50
    one = compute_colouring("return", replace(ds, episode=np.zeros(len(ds), np.int32)))
    assert one.lo == one.hi and "every state: " in colour_bar_html(one)
    assert "linear-gradient" not in colour_bar_html(one)


def test_similarity_colouring_is_that_prototypes_similarity(syn_run) -> None:
    st = _state(syn_run)
    ds, sc = st.data.ds, st.scorer()
    k = 2
    c = compute_colouring("similarity", ds, sc, k, "p2")
    naive = np.array([sc.explain(ds.latents[i]).sims[k] for i in range(len(ds))])
    np.testing.assert_allclose(c.values, naive, rtol=1e-9)
    assert int(np.argmax(c.values)) == int(st.protos.index[k])  # the prototype itself is most similar
    assert c.title == "similarity to p2"


def test_colourings_refuse_what_they_cannot_show(bare_run, syn_run) -> None:
    ds = _state(bare_run).data.ds
    with pytest.raises(ValueError, match="^colouring by PW-Net vs black box needs prototypes: this run "
                       "has none yet$"):
        compute_colouring("disagreement", ds, None)
    st = _state(syn_run)
    with pytest.raises(ValueError, match="^colouring by similarity needs a prototype: pick one$"):
        compute_colouring("similarity", st.data.ds, st.scorer(), None)
    with pytest.raises(ValueError, match="^unknown colouring 'age': expected one of class, "):
        compute_colouring("age", st.data.ds)
    assert compute_colouring("class", st.data.ds) is None


def test_ramp_is_viridis_linearly_interpolated() -> None:
    v = np.array([0.0, 1.0, 0.5, 1 / 16, np.nan, -3.0, 7.0])
    out = ramp(v, 0.0, 1.0)
    assert tuple(out[0]) == tuple(VIRIDIS[0]) and tuple(out[1]) == tuple(VIRIDIS[-1])
    assert tuple(out[2]) == tuple(VIRIDIS[4])  # 0.5 is the middle stop of nine
    assert tuple(out[3]) == tuple(np.rint((VIRIDIS[0] + VIRIDIS[1]) / 2).astype(int))
    assert tuple(out[4]) == (150, 150, 150)
    assert tuple(out[5]) == tuple(VIRIDIS[0]) and tuple(out[6]) == tuple(VIRIDIS[-1])  # clipped
    assert (ramp(np.array([2.0, 2.0]), 2.0, 2.0) == VIRIDIS[0]).all()  # a constant: one colour
