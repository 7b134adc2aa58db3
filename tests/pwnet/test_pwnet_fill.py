"""One missing-class rule for every source, and k-means as PW-Net's own baseline (issue #16)."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from core.bench.config import AblateConfig, EvaluateConfig, QualityConfig, TrustConfig
from core.errors import PPAError
from core.pwnet import PWNetConfig, PWNetRunConfig, load_task, select_prototypes, train_pwnet
from core.pwnet.config import SOURCES
from core.pwnet.prototypes import fill_missing
from core.pwnet.sources import heuristic
from core.pwnet.task import Task
from core.rundir import DEFAULT_FILL, FILL_MISSING

FAST = PWNetConfig(epochs=1)


def _without_class(task: Task, c: int, run_dir=None) -> Task:
    """``task`` with every training row of class ``c`` dropped: the sources cannot ground it."""
    keep = task.ds.labels[task.train_rows] != c
    return Task(task.ds, run_dir or task.run_dir, task.train_rows[keep], task.held_rows,
                task.low, task.high)


def _write_ppa(run_dir, ds, rows) -> None:
    entries = [{"class": int(ds.labels[i]), "class_name": ds.class_names[int(ds.labels[i])],
                "index": int(i), "episode": int(ds.episode[i]), "step": int(ds.step[i])}
               for i in rows]
    (run_dir / "discovery").mkdir(parents=True, exist_ok=True)
    (run_dir / "discovery" / "prototypes.json").write_text(json.dumps(entries))


@pytest.fixture
def box_gap(box_task, tmp_path) -> tuple[Task, int]:
    """The synthetic Box task with its last class absent from training, and a ppa file."""
    gone = box_task.n_classes - 1
    task = _without_class(box_task, gone, tmp_path)
    ds = task.ds
    rows = [int(task.train_rows[ds.labels[task.train_rows] == c][0]) for c in range(gone)]
    _write_ppa(tmp_path, ds, rows)
    return task, gone


def test_the_default_is_the_runs_rule_else_heuristic(box_task):
    """Every command's flag defaults to "not given" (the run's recorded rule); a task that no
    run recorded a rule for (built in memory) fills with the heuristic."""
    assert DEFAULT_FILL == "heuristic" and FILL_MISSING == ("none", "heuristic")
    for cfg in (PWNetRunConfig(run="r"), EvaluateConfig(run="r"), QualityConfig(run="r"),
                AblateConfig(run="r", param="m", values=("2",)), TrustConfig(run="r")):
        assert cfg.fill_missing is None, type(cfg).__name__
    assert box_task.settings is None and box_task.fill_missing == "heuristic"
    assert select_prototypes("heuristic", box_task).meta["fill_missing"] == "heuristic"


def test_heuristic_fill_treats_every_source_alike(box_gap):
    """Every source gets a prototype for every class, the filled ones being the heuristic's."""
    task, gone = box_gap
    names = task.ds.class_names
    heur = heuristic.select(task)
    assert gone in heur.labels  # a continuous class is always reachable in action space
    for src in (s for s in SOURCES if s != "human"):  # a person's picks: tests/pwnet/test_human_curation.py
        p = select_prototypes(src, task, pwnet=FAST, fill="heuristic")
        assert sorted(set(p.labels.tolist())) == list(range(task.n_classes)), src
        assert p.meta["fill_missing"] == "heuristic" and p.meta["missing_classes"] == [], src
        assert p.meta["unseen_classes"] == [names[gone]], src
        own = select_prototypes(src, task, pwnet=FAST, fill="none")
        lacking = sorted(set(range(task.n_classes)) - set(own.labels.tolist()))
        assert p.meta["filled_classes"] == [names[c] for c in lacking], src
        if src != "heuristic":
            assert gone in lacking, src
        for c in lacking:  # the filled prototype is exactly the heuristic's
            assert p.indices[p.labels == c].tolist() == heur.indices[heur.labels == c].tolist()
        np.testing.assert_array_equal(p.indices[: len(own.indices)], own.indices)  # own ones kept
        d = p.to_dict()
        assert d["fill_missing"] == "heuristic" and d["filled_classes"] == p.meta["filled_classes"]


def test_no_fill_leaves_every_source_without_the_class(box_gap):
    task, gone = box_gap
    name = task.ds.class_names[gone]
    for src in ("ppa", "kmeans", "learned", "random"):
        p = select_prototypes(src, task, pwnet=FAST, fill="none")
        assert gone not in p.labels, src
        assert name in p.meta["missing_classes"] and p.meta["filled_classes"] == [], src
        assert p.meta["fill_missing"] == "none" and p.to_dict()["fill_missing"] == "none"
        assert not set(p.meta["missing_classes"]) & {task.ds.class_names[c] for c in p.labels}


def test_fill_is_a_no_op_on_discrete_classes_the_sources_ground(cp_run):
    task = load_task(cp_run)
    for src in ("heuristic", "kmeans", "random"):
        p = select_prototypes(src, task, fill="heuristic")
        q = select_prototypes(src, task, fill="none")
        np.testing.assert_array_equal(p.indices, q.indices)
        assert p.meta["filled_classes"] == [] and p.meta["missing_classes"] == []


def test_an_unseen_discrete_class_stays_missing_under_both_rules(cp_run):
    """The heuristic has nothing for an action the black box never takes: no rule can invent it."""
    task = _without_class(load_task(cp_run), 1)
    for fill in FILL_MISSING:
        for src in ("heuristic", "kmeans", "random"):
            p = select_prototypes(src, task, fill=fill)
            assert list(set(p.labels.tolist())) == [0]
            assert p.meta["missing_classes"] == ["push right"] and p.meta["filled_classes"] == []


def test_filled_pwnet_star_keeps_its_trained_projection(box_gap):
    task, gone = box_gap
    none = select_prototypes("learned", task, seed=3, pwnet=FAST, fill="none")
    full = select_prototypes("learned", task, seed=3, pwnet=FAST, fill="heuristic")
    a, b = none.model.module_, full.model.module_
    for name in ("w1", "b1", "w2", "b2"):
        torch.testing.assert_close(getattr(a, name), getattr(b, name))
    np.testing.assert_array_equal(full.model.prototypes_, task.ds.latents[full.indices])
    np.testing.assert_array_equal(full.model.spec_.rows, task.output_spec(full.labels).rows)
    assert len(full.indices) > len(none.indices) and gone in full.labels
    out = full.model.predict(task.ds.latents[task.held_rows])
    assert out.shape == (len(task.held_rows), 2) and np.isfinite(out).all()


def test_ablate_style_fixed_prototypes_get_the_same_rule(box_gap):
    task, gone = box_gap
    own = select_prototypes("random", task, fill="none")
    filled = fill_missing(own, task, "heuristic")
    np.testing.assert_array_equal(filled.indices,
                                  select_prototypes("random", task, fill="heuristic").indices)
    assert filled.meta["filled_classes"] == [task.ds.class_names[gone]]


# -- k-means: PW-Net's baseline -----------------------------------------------------------

def _naive_similarity(Z: np.ndarray, P: np.ndarray) -> np.ndarray:
    """``log((d + 1) / (d + 1e-5))`` with ``d = ||z - p||^2`` in raw z, one pair at a time."""
    out = np.zeros((len(Z), len(P)))
    for i, z in enumerate(np.asarray(Z, np.float64)):
        for j, p in enumerate(np.asarray(P, np.float64)):
            d = float(((z - p) ** 2).sum())
            out[i, j] = np.log((d + 1.0) / (d + 1e-5))
    return out


def test_kmeans_discrete_is_raw_z_similarity_with_nothing_to_train(cp_run):
    task = load_task(cp_run)
    ds = task.ds
    net, protos = train_pwnet(task, "kmeans", config=PWNetConfig(epochs=2))
    m = net.module_
    assert protos.projection == m.projection == "identity" and not protos.train_head
    assert [n for n, p in m.named_parameters() if p.requires_grad] == []
    assert not hasattr(m, "w1") and net.loss_curve_ == []
    np.testing.assert_array_equal(m.W_prime.numpy(), np.eye(2, dtype=np.float32)[protos.labels])
    for i, c in zip(protos.indices, protos.labels, strict=True):  # class mean, snapped
        mean = ds.latents[task.train_rows[ds.labels[task.train_rows] == c]].astype(np.float64).mean(0)
        d = ((ds.latents[task.train_rows].astype(np.float64) - mean) ** 2).sum(1)
        assert i == task.train_rows[np.argmin(d)]
    Z = ds.latents[task.held_rows[:40]]
    naive = _naive_similarity(Z, ds.latents[protos.indices])
    np.testing.assert_allclose(net.similarities(Z), naive, rtol=1e-4, atol=1e-4)
    logits = np.stack([naive[:, protos.labels == c].sum(1) for c in range(2)], 1)
    np.testing.assert_allclose(net.output(Z), logits, rtol=1e-4, atol=1e-4)


def test_kmeans_box_trains_only_its_output_layer(box_task):
    net, protos = train_pwnet(box_task, "kmeans", per_class=2, config=FAST, fill="none")
    m = net.module_
    assert m.projection == "identity" and protos.train_head
    assert [n for n, p in m.named_parameters() if p.requires_grad] == ["W_prime"]
    assert len(protos.indices) == 2 * box_task.n_classes
    Z = box_task.ds.latents[box_task.held_rows[:20]]
    np.testing.assert_allclose(net.similarities(Z),
                               _naive_similarity(Z, box_task.ds.latents[protos.indices]),
                               rtol=1e-4, atol=1e-4)


def test_kmeans_is_no_longer_the_heuristic_on_cartpole(cp_run):
    task = load_task(cp_run)
    km_net, km = train_pwnet(task, "kmeans", config=FAST)
    he_net, he = train_pwnet(task, "heuristic", config=FAST)
    assert km.projection == "identity" and he.projection == "per_prototype"
    assert set(km_net.module_.state_dict()) != set(he_net.module_.state_dict())
    Z = task.ds.latents[task.held_rows]
    assert not np.allclose(km_net.output(Z), he_net.output(Z), atol=1e-3)
    assert not np.allclose(km_net.similarities(Z), he_net.similarities(Z), atol=1e-3)


# -- invalid --fill-missing ---------------------------------------------------------------

BAD = ["", "Heuristic", "nearest-action", "zero"]
MESSAGE = r"unknown --fill-missing .*; choose one of none, heuristic"


@pytest.mark.parametrize("bad", BAD)
def test_select_and_fill_refuse_an_unknown_rule(box_task, bad):
    with pytest.raises(PPAError, match=MESSAGE):
        select_prototypes("heuristic", box_task, fill=bad)
    with pytest.raises(PPAError, match=MESSAGE):
        fill_missing(heuristic.select(box_task), box_task, bad)


@pytest.mark.parametrize("command", ["pwnet", "evaluate", "quality", "ablate"])
def test_commands_refuse_an_unknown_rule(cp_run, command, capsys):
    from ppa_viewer.cli import main

    extra = ["--param", "m", "--values", "2"] if command == "ablate" else []
    assert main([command, str(cp_run), *extra, "--fill-missing", "nearest"]) == 2
    err = capsys.readouterr().err
    assert "unknown --fill-missing 'nearest'; choose one of none, heuristic" in err
    assert not (cp_run / "eval").exists() and not (cp_run / "pwnet").exists()
