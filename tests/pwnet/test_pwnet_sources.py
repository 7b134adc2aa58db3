"""Prototype sources: what each one picks, and the refusals of the ppa source."""

from __future__ import annotations

import json

import numpy as np
import pytest
from sklearn.cluster import KMeans

from core.errors import PPAError
from core.pwnet import load_task, select_prototypes


def _write_protos(run, records, config=None):
    d = run / "discovery"
    d.mkdir(parents=True, exist_ok=True)
    (d / "prototypes.json").write_text(json.dumps(records))
    if config is not None:
        (d / "config.json").write_text(json.dumps(config))


def _records(ds, rows):
    return [{"class": int(ds.labels[i]), "class_name": ds.class_names[int(ds.labels[i])], "k": 0,
             "index": int(i), "episode": int(ds.episode[i]), "step": int(ds.step[i])} for i in rows]


def test_heuristic_discrete_is_class_mean_nearest_sample(cp_run):
    task = load_task(cp_run)
    p = select_prototypes("heuristic", task)
    ds = task.ds
    assert list(p.labels) == [0, 1]
    for i, c in zip(p.indices, p.labels, strict=True):
        rows = task.train_rows[ds.labels[task.train_rows] == c]
        mean = ds.latents[rows].astype(np.float64).mean(0)
        brute = rows[np.argmin(((ds.latents[rows] - mean) ** 2).sum(1))]
        assert i == brute and ds.labels[i] == c
    assert set(p.indices) <= set(task.train_rows)


def test_heuristic_box_is_nearest_to_canonical_action(box_task):
    p = select_prototypes("heuristic", box_task, per_class=2)
    ds = box_task.ds
    canon = ds.discretizer.canonical_actions(2)
    assert list(p.labels) == [0, 0, 1, 1, 2, 2]
    for i, c in zip(p.indices, p.labels, strict=True):
        d = ((ds.actions[box_task.train_rows] - canon[c]) ** 2).sum(1)
        assert ((ds.actions[i] - canon[c]) ** 2).sum() <= np.sort(d)[1] + 1e-12


def test_random_is_seeded_and_class_true(cp_run):
    task = load_task(cp_run)
    a = select_prototypes("random", task, per_class=3, seed=5)
    b = select_prototypes("random", task, per_class=3, seed=5)
    c = select_prototypes("random", task, per_class=3, seed=6)
    np.testing.assert_array_equal(a.indices, b.indices)
    assert not np.array_equal(a.indices, c.indices)
    np.testing.assert_array_equal(task.ds.labels[a.indices], a.labels)


def _nearest_row(Z, rows, centre) -> int:
    """The row of ``rows`` whose latent is nearest to ``centre`` (brute force, float64)."""
    return int(rows[np.argmin(((Z[rows].astype(np.float64) - centre) ** 2).sum(1))])


def test_kmeans_discrete_and_box(cp_run, box_task):
    task = load_task(cp_run)
    p = select_prototypes("kmeans", task)
    assert p.projection == "identity" and not p.train_head and list(p.labels) == [0, 1]
    Z, rows = task.ds.latents, task.train_rows
    for i, c in zip(p.indices, p.labels, strict=True):
        # one centre per class: the class mean, snapped to the nearest training latent of any class
        mean = Z[rows[task.ds.labels[rows] == c]].astype(np.float64).mean(0)
        assert i == _nearest_row(Z, rows, mean)
    q = select_prototypes("kmeans", box_task, per_class=2)
    assert q.projection == "identity" and q.train_head and len(q.indices) == 6
    Z, rows = box_task.ds.latents, box_task.train_rows
    centres = KMeans(6, n_init=10, random_state=0).fit(Z[rows]).cluster_centers_
    assert list(q.indices) == [_nearest_row(Z, rows, c) for c in centres]
    assert len(set(q.indices)) == 6  # six distinct states
    np.testing.assert_array_equal(box_task.ds.labels[q.indices], q.labels)


def test_learned_snaps_to_own_class(cp_run):
    task = load_task(cp_run)
    p = select_prototypes("learned", task, per_class=2, seed=1)
    assert p.model is not None and p.model.module_.projection == "shared"
    np.testing.assert_array_equal(task.ds.labels[p.indices], p.labels)
    np.testing.assert_array_equal(p.model.prototypes_, task.ds.latents[p.indices])
    assert p.model.module_.proto_h is None  # snapped: no free prototype vectors remain


def test_ppa_source_reads_discovery(cp_run):
    task = load_task(cp_run)
    ds = task.ds
    rows = [int(np.flatnonzero(ds.labels == c)[3]) for c in (0, 1)]
    _write_protos(cp_run, _records(ds, rows) + [{"class": 1, "class_name": "push right", "k": 1,
                                                  "index": -1, "episode": None, "step": None}],
                  {"n_features_in": 64, "n_classes": 2})
    p = select_prototypes("ppa", task)
    assert list(p.indices) == rows and list(p.labels) == [0, 1]


def test_ppa_source_without_discovery_is_refused(cp_run):
    with pytest.raises(PPAError, match="no discovery artifacts.*ppa discover"):
        select_prototypes("ppa", load_task(cp_run))


def test_ppa_prototypes_from_another_env_are_refused(cp_run):
    task = load_task(cp_run)
    ds = task.ds
    rec = _records(ds, [10, 700])
    bad_step = [dict(rec[0], step=rec[0]["step"] + 3), rec[1]]
    _write_protos(cp_run, bad_step)
    with pytest.raises(PPAError, match="another env or dataset"):
        select_prototypes("ppa", task)
    _write_protos(cp_run, [dict(rec[0], class_name="left"), rec[1]])
    with pytest.raises(PPAError, match="from another env"):
        select_prototypes("ppa", task)
    _write_protos(cp_run, [dict(rec[0], index=10**6), rec[1]])
    with pytest.raises(PPAError, match="out of range"):
        select_prototypes("ppa", task)
    _write_protos(cp_run, rec, {"n_features_in": 256, "n_classes": 4})
    with pytest.raises(PPAError, match="256-d latents with 4 classes.*another env"):
        select_prototypes("ppa", task)
    _write_protos(cp_run, {"env_id": "LunarLander-v3", "prototypes": rec})
    with pytest.raises(PPAError, match="discovered on LunarLander-v3.*CartPole-v1"):
        select_prototypes("ppa", task)


def test_unknown_source_and_bad_per_class(cp_run):
    task = load_task(cp_run)
    with pytest.raises(PPAError, match="unknown prototype source 'medoid'"):
        select_prototypes("medoid", task)
    with pytest.raises(PPAError, match="per-class"):
        select_prototypes("random", task, per_class=0)


def test_ppa_box_fills_classes_without_prototype_with_heuristic_ones(box_task, tmp_path):
    """A continuous class with no discovered prototype still gets its row of W' (the heuristic one)."""
    from core.pwnet.sources import heuristic, ppa
    from core.pwnet.task import Task

    t = box_task
    task = Task(t.ds, tmp_path, t.train_rows, t.held_rows, t.low, t.high)
    ds = task.ds
    present = sorted(set(ds.labels.tolist()))
    c0 = present[0]
    row = int(np.flatnonzero(ds.labels == c0)[0])
    entries = [{"class": c, "class_name": ds.class_names[c], "index": -1} for c in range(ds.n_classes)]
    entries[c0] = {"class": c0, "class_name": ds.class_names[c0], "index": row,
                   "episode": int(ds.episode[row]), "step": int(ds.step[row])}
    (tmp_path / "discovery").mkdir()
    (tmp_path / "discovery" / "prototypes.json").write_text(json.dumps(entries))
    assert list(ppa.select(task).labels) == [c0]  # the source itself fills nothing
    protos = select_prototypes("ppa", task, fill="heuristic")
    assert sorted(protos.labels.tolist()) == list(range(ds.n_classes))
    assert int(protos.indices[list(protos.labels).index(c0)]) == row  # the discovered one is kept
    heur = heuristic.select(task)
    for c in range(ds.n_classes):
        if c == c0:
            continue
        mine = int(protos.indices[list(protos.labels).index(c)])
        theirs = int(heur.indices[list(heur.labels).index(c)])
        assert mine == theirs
    assert protos.meta["filled_classes"] == [ds.class_names[c] for c in range(ds.n_classes) if c != c0]


def test_ppa_discrete_does_not_fill(cp_run):
    from core.discovery.run import DiscoverConfig, discover_run

    discover_run(DiscoverConfig(run=cp_run, epochs=1, progress=False))
    protos = select_prototypes("ppa", load_task(cp_run), fill="heuristic")
    assert protos.meta["filled_classes"] == [] and protos.meta["missing_classes"] == []
