"""core.bench.backlog: what the tables have and what they still need, on a small docs tree."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from core.bench.backlog import finished, main, methods_for, quality_gaps, report, stored
from core.pwnet.sources.ppa_stable import design

SHA = "ab" * 32


def _eval(path: Path, trainings: int, episodes: int, sha: str = SHA) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps({"trainings": [
        {"returns": [1.0] * episodes, "prototype_set": {"dataset": {"sha256": sha}}}
        for _ in range(trainings)]}))


def _quality(path: Path, **over) -> None:
    doc = {"dataset": {"sha256": SHA}, "clean_tree": True, "random_draws": {"draws": 100},
           "sources": {"ppa": {"stability": {"seeds": 5}},
                       "ppa-stable": {"stability": {"design": design()}}}}
    doc.update(over)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(doc))


@pytest.fixture
def docs(tmp_path):
    d = tmp_path / "docs"
    for m in methods_for("Acrobot-v1"):
        _eval(d / "runs" / "Acrobot-v1" / "eval" / f"{m}.json", 5, 30)
    _quality(d / "quality" / "Acrobot-v1.json")
    return d


def test_a_complete_env_has_nothing_left(docs, tmp_path):
    rep = report(docs, tmp_path / "runs")
    assert all(c["full"] for c in rep["Acrobot-v1"]["cells"].values())
    assert rep["Acrobot-v1"]["quality_gaps"] == []
    assert main(["--docs", str(docs), "--runs", str(tmp_path / "runs")]) == 0


def test_a_short_cell_and_its_stored_trainings(docs, tmp_path):
    _eval(docs / "runs" / "Acrobot-v1" / "eval" / "ppa.json", 2, 10)
    parts = tmp_path / "runs" / "Acrobot-v1" / "eval" / "ppa.parts"
    parts.mkdir(parents=True)
    for t, eps in ((0, 30), (1, 30), (2, 10)):  # training 2 was stored at another protocol
        (parts / f"training={t}.json").write_text(json.dumps({"settings": {"episodes": eps}}))
    (parts / "training=3.json").write_text("{broken")
    assert stored(tmp_path / "runs" / "Acrobot-v1", "ppa") == 2
    cell = report(docs, tmp_path / "runs")["Acrobot-v1"]["cells"]["ppa"]
    assert cell == {"committed": "2 × 10", "full": False, "stored": 2, "finished_in_run": False}
    assert main(["--docs", str(docs), "--runs", str(tmp_path / "runs")]) == 1


def test_a_missing_method_is_left(docs, tmp_path):
    (docs / "runs" / "Acrobot-v1" / "eval" / "ppa-stable.json").unlink()
    cell = report(docs, tmp_path)["Acrobot-v1"]["cells"]["ppa-stable"]
    assert cell["committed"] is None and not cell["full"]


def test_pixel_envs_need_no_viper():
    assert "viper" not in methods_for("CarRacing-v3") and "viper" in methods_for("Acrobot-v1")


@pytest.mark.parametrize("over,gap", [
    ({"dataset": {"sha256": "cd" * 32}}, "not the tables' dataset"),
    ({"clean_tree": False}, "not from a clean tree"),
    ({"random_draws": {"draws": 1}}, "fewer than 100 random draws"),
    ({"sources": {"ppa": {"stability": {"seeds": 3}}, "ppa-stable": {"stability": {"design": design()}}}},
     "ppa stability over 3 seeds (< 5)"),
    ({"sources": {"ppa": {"stability": {"seeds": 5}}}}, "no ppa-stable source"),
    ({"sources": {"ppa": {"stability": {"seeds": 5}}, "ppa-stable": {"stability": {"design": "3x9"}}}},
     f"ppa-stable of design 3x9 (now {design()})"),
    ({"sources": {"ppa": {"stability": {"seeds": 5}}, "ppa-stable": {}}},
     f"ppa-stable of design unrecorded (now {design()})"),
])
def test_each_quality_gap_is_named(docs, over, gap):
    _quality(docs / "quality" / "Acrobot-v1.json", **over)
    assert quality_gaps(docs, "Acrobot-v1") == [gap]


def test_no_quality_json(docs):
    (docs / "quality" / "Acrobot-v1.json").unlink()
    assert quality_gaps(docs, "Acrobot-v1") == ["no quality JSON"]


def test_a_docs_folder_without_runs_is_exit_2(tmp_path, capsys):
    assert main(["--docs", str(tmp_path)]) == 2
    assert "runs is not a folder" in capsys.readouterr().err


@pytest.fixture
def run(tmp_path):
    from core.data.dataset import HASHED, dataset_sha256

    r = tmp_path / "run"
    (r / "dataset").mkdir(parents=True)
    for name in HASHED:
        (r / "dataset" / name).write_bytes(name.encode())
    (r / "discovery").mkdir()
    (r / "discovery" / "config.json").write_text(json.dumps({"config": {"seed": 0}}))
    sha = dataset_sha256(r / "dataset")
    for m in ("random", "ppa"):
        _eval(r / "eval" / f"{m}.json", 5, 30, sha)
        doc = json.loads((r / "eval" / f"{m}.json").read_text())
        doc.update(method=m, discovery={"seed": 0} if m == "ppa" else None)
        (r / "eval" / f"{m}.json").write_text(json.dumps(doc))
    return r


def test_finished_is_the_same_protocol_on_the_same_inputs(run):
    from core.bench.backlog import finished

    assert finished(run, "random", 5, 30) and finished(run, "ppa", 5, 30)
    assert not finished(run, "random", 5, 10)  # another protocol
    assert not finished(run, "random", 2, 30)
    assert not finished(run, "kmeans", 5, 30)  # never evaluated
    (run / "discovery" / "config.json").write_text(json.dumps({"config": {"seed": 1}}))
    assert not finished(run, "ppa", 5, 30) and finished(run, "random", 5, 30)
    next((run / "dataset").iterdir()).write_bytes(b"another dataset")
    assert not finished(run, "random", 5, 30)


def test_finished_on_the_command_line(run, capsys):
    assert main(["--finished", str(run), "random", "5", "30"]) == 0
    assert main(["--finished", str(run), "random", "5", "10"]) == 1
    assert main(["--finished", str(run), "random", "five", "30"]) == 2
    assert "must be integers" in capsys.readouterr().err


def test_harvest_copies_finished_cells_of_the_tables_dataset(run, tmp_path):
    from core.bench.backlog import harvest, report

    docs = tmp_path / "docs"
    env = docs / "runs" / "run"  # the run fixture's folder name is its slug here
    sha = json.loads((run / "eval" / "random.json").read_text())["trainings"][0]["prototype_set"]
    _eval(env / "eval" / "random.json", 2, 10, "ee" * 32)
    assert harvest(docs, run.parent) == []  # the tables were made from another dataset
    _eval(env / "eval" / "random.json", 2, 10, sha["dataset"]["sha256"])
    got = harvest(docs, run.parent)
    assert got == [env / "eval" / "ppa.json", env / "eval" / "random.json"]
    assert (env / "eval" / "random.json").read_text() == (run / "eval" / "random.json").read_text()
    assert harvest(docs, run.parent) == []  # already there
    assert report(docs, run.parent)["run"]["cells"]["random"]["full"]


def test_finished_in_the_tables(run, tmp_path):
    """--or-tables: a committed cell at the protocol on the run's dataset counts as done."""
    import shutil

    tables = tmp_path / "tables"
    (tables / "eval").mkdir(parents=True)
    shutil.copy(run / "eval" / "random.json", tables / "eval" / "random.json")
    (run / "eval" / "random.json").unlink()
    assert main(["--finished", str(run), "random", "5", "30"]) == 1
    assert main(["--finished", str(run), "random", "5", "30", "--or-tables", str(tables)]) == 0
    assert main(["--finished", str(run), "random", "5", "10", "--or-tables", str(tables)]) == 1
    next((run / "dataset").iterdir()).write_bytes(b"another dataset")
    assert main(["--finished", str(run), "random", "5", "30", "--or-tables", str(tables)]) == 1


@pytest.mark.parametrize("meta, done", [
    ({"design": design()}, True),
    ({"design": "3x9"}, False),
    # recorded before the design was: its seeds and candidate count say it
    ({"discovery_seeds": [0, 1, 2], "candidates_per_prototype": int(design().split("x")[1])}, True),
    ({"discovery_seeds": [0, 1, 2], "candidates_per_prototype": 9}, False),
    ({}, False),
])
def test_a_ppa_stable_result_of_another_design_is_not_finished(tmp_path, meta, done):
    """``ppa evaluate``'s ppa-stable JSON is reused only if its vote design is the present one."""
    run = tmp_path / "run"
    (run / "discovery").mkdir(parents=True)
    (run / "discovery" / "config.json").write_text(json.dumps({"config": {"seed": 0}}))
    doc = {"method": "ppa-stable", "discovery": {"seed": 0}, "trainings": [
        {"returns": [1.0] * 30, "prototype_set": {"dataset": {"sha256": SHA},
                                                  "source_config": {"meta": meta}}}
        for _ in range(5)]}
    (run / "eval").mkdir()
    (run / "eval" / "ppa-stable.json").write_text(json.dumps(doc))
    assert finished(run, "ppa-stable", 5, 30, sha=SHA) is done
