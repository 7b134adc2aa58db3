"""The prototype-set artifact: one document per source, in every eval JSON, read by the viewer."""

from __future__ import annotations

import json

import numpy as np
import pytest

from core.bench.evaluation import EvaluateConfig, evaluate
from core.data.dataset import dataset_sha256, load_dataset
from core.data.split import split_rows
from core.errors import PPAError
from core.pwnet import PWNetConfig, PWNetRunConfig, load_task, run_pwnet, select_prototypes
from core.pwnet.config import SOURCES
from core.pwnet.prototype_set import (
    SCHEMA,
    prototype_set,
    rank_within_class,
    read_prototype_rows,
    write_prototype_set,
)
from ppa_viewer.app.data import load_run
from ppa_viewer.app.state import prototype_names
from tests.pwnet.test_pwnet_fill import _write_ppa

FAST = PWNetConfig(epochs=1)


def _naive_rank(labels):
    return [sum(1 for q in range(p) if labels[q] == labels[p]) for p in range(len(labels))]


@pytest.mark.parametrize("labels", [[], [0], [1, 1, 1], [0, 1, 0, 2, 1, 0], list(np.random.default_rng(3).integers(0, 4, 50))])
def test_rank_within_class_matches_the_naive_count(labels):
    assert rank_within_class(np.asarray(labels, np.int64)).tolist() == _naive_rank(list(labels))


@pytest.fixture
def cp_ppa(cp_run):
    """The CartPole run with a ppa prototype file (first training row of each class)."""
    task = load_task(cp_run, 0.2)
    ds = task.ds
    rows = [int(task.train_rows[ds.labels[task.train_rows] == c][0]) for c in range(task.n_classes)]
    _write_ppa(cp_run, ds, rows)
    return cp_run


@pytest.mark.parametrize("source", SOURCES)
def test_every_source_writes_the_same_document(cp_ppa, source):
    task = load_task(cp_ppa, 0.2)
    if source == "human":  # a person's picks: one training state of each class
        from core.pwnet.sources.human import save_curated

        lab = task.ds.labels[task.train_rows]
        save_curated(task, [int(task.train_rows[np.flatnonzero(lab == c)[0]])
                            for c in np.unique(lab)], "test")
    protos = select_prototypes(source, task, per_class=2, seed=3, pwnet=FAST)
    doc = json.loads(json.dumps(prototype_set(task, protos, per_class=2, seed=3)))
    assert doc["schema"] == SCHEMA and doc["schema_version"] == 1 and doc["source"] == source
    assert [r["index"] for r in doc["prototypes"]] == protos.indices.tolist()
    assert [r["class"] for r in doc["prototypes"]] == protos.labels.tolist()
    ds = task.ds
    for r in doc["prototypes"]:
        assert (r["episode"], r["step"]) == (int(ds.episode[r["index"]]), int(ds.step[r["index"]]))
        assert r["class_name"] == ds.class_names[r["class"]] and r["filled"] is False
    train, held = split_rows(ds, 0.2)
    assert doc["split"]["holdout"] == 0.2
    assert (doc["split"]["train_rows"], doc["split"]["held_rows"]) == (len(train), len(held))
    assert doc["split"]["held_episodes"] == np.unique(ds.episode[held]).tolist()
    assert not set(doc["split"]["held_episodes"]) & {r["episode"] for r in doc["prototypes"]}
    assert doc["dataset"]["sha256"] == dataset_sha256(ds.path) and doc["dataset"]["rows"] == len(ds)
    assert doc["classes"]["names"] == list(ds.class_names)
    assert doc["source_config"] == {**doc["source_config"], "per_class": 2, "seed": 3,
                                    "fill_missing": "heuristic", "projection": protos.projection}
    prov = doc["provenance"]
    assert {"code", "packages", "machine", "kernels", "threads"} <= set(prov)
    assert prov["kernels"]["device"] == "cpu" and prov["packages"]["torch"]


def test_filled_prototypes_are_marked(box_task):
    from tests.pwnet.test_pwnet_fill import _without_class

    gone = box_task.n_classes - 1
    task = _without_class(box_task, gone)
    protos = select_prototypes("random", task, seed=0, pwnet=FAST, fill="heuristic")
    doc = prototype_set(task, protos)
    filled = [r for r in doc["prototypes"] if r["filled"]]
    assert [r["class"] for r in filled] == [gone]
    assert doc["prototypes"][-1] is filled[0]  # appended after the source's own
    assert doc["classes"]["filled"] == [task.ds.class_names[gone]] and doc["classes"]["missing"] == []
    assert doc["dataset"]["sha256"] is None  # an in-memory dataset has no folder to hash
    none = prototype_set(task, select_prototypes("random", task, seed=0, pwnet=FAST, fill="none"))
    assert not any(r["filled"] for r in none["prototypes"])
    assert none["classes"]["missing"] == [task.ds.class_names[gone]]


def test_round_trip_and_legacy_list(tmp_path, cp_ppa):
    task = load_task(cp_ppa, 0.2)
    doc = prototype_set(task, select_prototypes("heuristic", task))
    write_prototype_set(tmp_path / "p.json", doc)
    assert read_prototype_rows(tmp_path / "p.json") == json.loads(json.dumps(doc["prototypes"]))
    (tmp_path / "old.json").write_text(json.dumps(doc["prototypes"]))
    assert read_prototype_rows(tmp_path / "old.json") == read_prototype_rows(tmp_path / "p.json")
    assert not list(tmp_path.glob("*.tmp*"))


@pytest.mark.parametrize("text, message", [
    ("{not json", "cannot read a prototype set"),
    ('{"schema": "ppa-eval", "prototypes": []}', "expected a ppa-prototype-set document"),
    ('{"rows": []}', "expected a ppa-prototype-set document"),
    ('[{"class": 0}]', "expected prototype records with 'index' and 'class', found list"),
    ('"x"', "expected prototype records with 'index' and 'class', found str"),
])
def test_unreadable_sets_are_refused_by_name(tmp_path, text, message):
    path = tmp_path / "prototypes.json"
    path.write_text(text)
    with pytest.raises(PPAError, match=message) as e:
        read_prototype_rows(path)
    assert str(path) in str(e.value)


def test_every_training_of_an_eval_embeds_its_set(cp_ppa):
    res = evaluate(EvaluateConfig(run=cp_ppa, method="random", trainings=2, episodes=1, epochs=1,
                                  progress=False))
    stored = json.loads((cp_ppa / "eval" / "random.json").read_text())
    sets = [t["prototype_set"] for t in stored["trainings"]]
    assert [s["source_config"]["seed"] for s in sets] == [0, 1]
    for t, s in zip(stored["trainings"], sets, strict=True):
        assert [r["index"] for r in s["prototypes"]] == [r["index"] for r in t["prototypes"]]
        assert s["provenance"] == stored["provenance"]
    assert res["trainings"][0]["prototype_set"]["schema"] == SCHEMA


def test_viewer_shows_the_filled_prototypes_of_the_ppa_pwnet(cp_ppa):
    """Discovery grounded only class 0; the PW-Net's ppa set fills class 1: the viewer shows both."""
    ds = load_dataset(cp_ppa)
    disc = json.loads((cp_ppa / "discovery" / "prototypes.json").read_text())
    disc[1]["index"] = -1  # discovery could not ground class 1
    (cp_ppa / "discovery" / "prototypes.json").write_text(json.dumps(disc))
    run_pwnet(PWNetRunConfig(run=cp_ppa, prototypes="ppa", epochs=1))
    written = read_prototype_rows(cp_ppa / "pwnet" / "ppa" / "prototypes.json")
    assert [r["filled"] for r in written] == [False, True]
    data = load_run(cp_ppa)
    p = data.prototype_sets["ppa"]
    # the filled prototype takes the ungrounded entry's place (and rank)
    assert p.index.tolist() == [disc[0]["index"], written[1]["index"]]
    assert p.is_filled.tolist() == [False, True]
    assert prototype_names(data, p)[1] == f"{ds.class_names[1]}#0 (filled)"
    from ppa_viewer.app.explain import load_scorer

    sc = load_scorer(cp_ppa, ds, p)
    e = sc.explain(ds.latents[0])
    assert np.isfinite(e.sims).all()  # every shown prototype is one the PW-Net decides with
    np.testing.assert_allclose(e.contributions.sum(0), e.output, rtol=1e-4, atol=1e-5)  # the shown parts add up


def test_a_filled_class_without_an_entry_is_appended():
    from ppa_viewer.app.data import PrototypeSet

    base = PrototypeSet("ppa", np.array([5, -1]), np.array([0, 1]), np.array([0, 0]))
    out = base.with_filled([{"class": 1, "index": 9}, {"class": 2, "index": 7}, {"class": 0, "index": 3}])
    assert out.index.tolist() == [5, 9, 7, 3] and out.label.tolist() == [0, 1, 2, 0]
    assert out.k.tolist() == [0, 0, 0, 1] and out.is_filled.tolist() == [False, True, True, True]
    assert base.with_filled([]) is base


def test_viewer_ignores_a_pwnet_trained_on_another_discovery(cp_ppa):
    run_pwnet(PWNetRunConfig(run=cp_ppa, prototypes="ppa", epochs=1))
    disc = json.loads((cp_ppa / "discovery" / "prototypes.json").read_text())
    disc[0]["index"] = disc[0]["index"] + 1
    (cp_ppa / "discovery" / "prototypes.json").write_text(json.dumps(disc))
    data = load_run(cp_ppa)
    assert not data.prototype_sets["ppa"].is_filled.any()
    assert any("trained on other prototypes than discovery" in n for n in data.notes)


def test_shown_contributions_add_up_on_continuous_actions(box_task):
    """Box actions: the panel's output is W'ᵀ sim before squashing, the sum of the contributions."""
    from core.pwnet.run import train_pwnet
    from ppa_viewer.app.data import PrototypeSet
    from ppa_viewer.app.explain import PWNetScorer

    net, protos = train_pwnet(box_task, "heuristic", config=FAST)
    shown = PrototypeSet("heuristic", protos.indices, protos.labels, np.zeros(len(protos.indices), np.int64))
    sc = PWNetScorer(box_task.ds, shown, net, protos.indices, "heuristic")
    for i in (0, 7, 300):
        e = sc.explain(box_task.ds.latents[i])
        np.testing.assert_allclose(e.contributions.sum(0), e.output, rtol=1e-5, atol=1e-6)
        act = net.output(box_task.ds.latents[i:i + 1])[0]
        np.testing.assert_allclose(e.action, act, rtol=1e-5, atol=1e-6)
        assert np.all(act >= box_task.low - 1e-6) and np.all(act <= box_task.high + 1e-6)
