"""One run, one truth: the split and K are recorded once and read (or refused) by every stage."""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np
import pytest

from core.data.dataset import CollectConfig, collect_run, load_dataset
from core.data.split import split_rows
from core.errors import PPAError
from core.rundir import DEFAULT_HOLDOUT, SPLIT_RULE, RunDir
from core.types import RunSettings
from ppa_viewer.cli import main

from .conftest import ACROBOT, private_copy


@pytest.fixture
def acro(acro_master, tmp_path) -> Path:
    return private_copy(acro_master, tmp_path)


def _held(run: Path, holdout: float) -> list[int]:
    ds = load_dataset(run)
    return [int(e) for e in np.unique(ds.episode[split_rows(ds, holdout)[1]])]


# -- RunDir, client-free ------------------------------------------------------------------------

def test_layout_names_every_stage(tmp_path: Path) -> None:
    rd = RunDir(tmp_path)
    assert rd.dataset == tmp_path / "dataset" and rd.discovery == tmp_path / "discovery"
    assert rd.pwnet("kmeans") == tmp_path / "pwnet" / "kmeans"
    assert rd.eval_file("ppa") == tmp_path / "eval" / "ppa.json"
    assert rd.cache == tmp_path / "cache" and rd.ablate == tmp_path / "ablate"
    assert rd.settings_path == tmp_path / "settings.json"


def test_nothing_recorded_gives_the_defaults_or_the_flags(tmp_path: Path) -> None:
    rd = RunDir(tmp_path)
    assert rd.recorded() is None
    s = rd.resolve()
    assert (s.holdout, s.prototypes_per_class, s.source) == (DEFAULT_HOLDOUT, 1, None)
    s = rd.resolve(0.1, 3)
    assert (s.holdout, s.prototypes_per_class) == (0.1, 3)


def test_recorded_settings_win_and_a_disagreeing_flag_is_refused(tmp_path: Path) -> None:
    rd = RunDir(tmp_path)
    rd.record(RunSettings(0.1, 2), "ppa discover", np.array([9, 19]))
    doc = json.loads(rd.settings_path.read_text())
    assert doc["split"]["holdout"] == 0.1 and doc["split"]["held_out_episodes"] == [9, 19]
    assert doc["recorded_by"] == {"holdout": "ppa discover", "prototypes_per_class": "ppa discover"}
    s = rd.resolve()
    assert (s.holdout, s.prototypes_per_class, s.held_out_episodes) == (0.1, 2, (9, 19))
    assert rd.resolve(0.1, 2).holdout == 0.1  # repeating the recorded value is fine
    with pytest.raises(PPAError, match=r"^--holdout 0.2 disagrees with this run's recorded "
                                       r"holdout 0.1 \(ppa discover, .*settings.json\)"):
        rd.resolve(holdout=0.2)
    with pytest.raises(PPAError, match=r"^--prototypes-per-class 1 disagrees with this run's "
                                       r"recorded prototypes-per-class 2"):
        rd.resolve(prototypes_per_class=1)


def test_a_second_record_keeps_the_first(tmp_path: Path) -> None:
    rd = RunDir(tmp_path)
    rd.record(RunSettings(0.1, 1), "ppa discover", np.array([9]))
    before = rd.settings_path.read_bytes()
    rd.record(rd.resolve(), "ppa pwnet", np.array([9]))
    assert rd.settings_path.read_bytes() == before
    with pytest.raises(PPAError, match="recorded meanwhile with holdout 0.1"):
        rd.record(RunSettings(0.2, 1), "ppa evaluate", np.array([4]))


def test_the_fill_rule_is_added_by_the_first_stage_that_fills(tmp_path: Path) -> None:
    rd = RunDir(tmp_path)
    rd.record(rd.resolve(0.1, 2), "ppa discover", np.array([9, 19]))  # discovery fills nothing
    first = json.loads(rd.settings_path.read_text())
    assert "fill_missing" not in first and rd.recorded().fill_missing is None
    assert rd.resolve().fill_missing == "heuristic"  # not recorded: the default ...
    s = rd.resolve(fill_missing="none")  # ... or this stage's flag decides
    assert (s.fill_missing, s.holdout, s.prototypes_per_class) == ("none", 0.1, 2)
    rd.record(s, "ppa evaluate", np.array([9, 19]))  # a stage that applied no fill records none
    assert json.loads(rd.settings_path.read_text()) == first
    rd.record(s, "ppa pwnet", np.array([9, 19]), fill=True)
    doc = json.loads(rd.settings_path.read_text())
    assert doc == {**first, "fill_missing": "none",
                   "recorded_by": {**first["recorded_by"], "fill_missing": "ppa pwnet"}}
    assert [p.name for p in tmp_path.iterdir()] == ["settings.json"]  # no temp file left
    rec = rd.resolve()
    assert (rec.fill_missing, rec.recorded_by["fill_missing"], rec.held_out_episodes) == (
        "none", "ppa pwnet", (9, 19))
    assert rd.resolve(fill_missing="none").fill_missing == "none"  # the recorded value again
    with pytest.raises(PPAError) as e:
        rd.resolve(fill_missing="heuristic")
    assert str(e.value) == (f"--fill-missing heuristic disagrees with this run's recorded "
                            f"fill-missing none (ppa pwnet, {rd.settings_path}): leave "
                            f"--fill-missing out to use it, or start a new run")
    with pytest.raises(PPAError, match=r"recorded meanwhile with fill-missing none; this "
                                       r"ppa quality used heuristic$"):
        rd.record(RunSettings(0.1, 2, fill_missing="heuristic"), "ppa quality",
                  np.array([9, 19]), fill=True)
    before = rd.settings_path.read_bytes()
    rd.record(rd.resolve(), "ppa ablate", np.array([9, 19]), fill=True)  # agrees: untouched
    assert rd.settings_path.read_bytes() == before


def test_a_first_stage_that_fills_records_everything_at_once(tmp_path: Path) -> None:
    rd = RunDir(tmp_path)
    rd.record(rd.resolve(fill_missing="none"), "ppa pwnet", np.array([4]), fill=True)
    doc = json.loads(rd.settings_path.read_text())
    assert doc == {"schema": "ppa-run-settings", "schema_version": 1,
                   "split": {"holdout": 0.2, "rule": SPLIT_RULE, "held_out_episodes": [4]},
                   "prototypes_per_class": 1, "fill_missing": "none",
                   "recorded_by": {"holdout": "ppa pwnet", "prototypes_per_class": "ppa pwnet",
                                   "fill_missing": "ppa pwnet"}}


@pytest.mark.parametrize(("text", "match"), [
    ("{not json", "cannot read the run's settings"),
    ("[1, 2, 3]", "expected a ppa-run-settings document"),
    ('{"schema": "ppa-run-settings", "split": {}}', "expected a ppa-run-settings document"),
    ('{"schema": "other", "split": {"holdout": 0.2}, "prototypes_per_class": 1}',
     "expected a ppa-run-settings document"),
    ('{"schema": "ppa-run-settings", "split": {"holdout": 0.2}, "prototypes_per_class": 1, '
     '"fill_missing": "nearest"}',
     r"settings.json: fill_missing 'nearest' is not a missing-class rule; expected one of "
     r"none, heuristic$"),
])
def test_a_corrupt_settings_file_is_one_clear_error(tmp_path: Path, text: str, match: str) -> None:
    (tmp_path / "settings.json").write_text(text)
    with pytest.raises(PPAError, match=match):
        RunDir(tmp_path).resolve()


@pytest.mark.parametrize(("holdout", "k", "fill", "match"), [
    (1.0, None, None, r"--holdout must lie in \[0, 1\), got 1.0"),
    (-0.1, None, None, r"--holdout must lie in \[0, 1\), got -0.1"),
    (None, 0, None, "--prototypes-per-class must be at least 1, got 0"),
    (None, None, "Heuristic", "unknown --fill-missing 'Heuristic'; choose one of none, heuristic"),
    (None, None, "", "unknown --fill-missing ''; choose one of none, heuristic"),
])
def test_invalid_flags_are_refused(tmp_path: Path, holdout, k, fill, match) -> None:
    with pytest.raises(PPAError, match=match):
        RunDir(tmp_path).resolve(holdout, k, fill)


def test_a_run_from_before_settings_json_reads_its_discovery_config(tmp_path: Path) -> None:
    disc = tmp_path / "discovery"
    disc.mkdir()
    (disc / "config.json").write_text(json.dumps({"holdout": 0.25,
                                                  "config": {"prototypes_per_class": 2}}))
    s = RunDir(tmp_path).resolve()
    assert (s.holdout, s.prototypes_per_class) == (0.25, 2)
    assert s.recorded_by["holdout"] == "ppa discover"
    with pytest.raises(PPAError, match="--holdout 0.2 disagrees"):
        RunDir(tmp_path).resolve(0.2)
    # a dataset newer than that discovery was collected anew: the old discovery decides nothing
    (tmp_path / "dataset").mkdir()
    (tmp_path / "dataset" / "manifest.json").write_text("{}")
    old = (disc / "config.json").stat().st_mtime - 10
    os.utime(disc / "config.json", (old, old))
    assert RunDir(tmp_path).recorded() is None


# -- the stages, on a real Acrobot run ----------------------------------------------------------

def _one_line_exit_2(capsys, argv: list[str], *needles: str) -> None:
    assert main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1, err
    for n in needles:
        assert n in err[0], err[0]


@pytest.mark.slow
def test_discover_records_the_split_and_every_later_stage_uses_it(acro: Path, capsys) -> None:
    assert _held(acro, 0.1) != _held(acro, 0.2)  # the two splits differ on this run
    run = str(acro)
    assert main(["discover", run, "--holdout", "0.1", "--epochs", "1", "--no-progress"]) == 0
    settings = json.loads((acro / "settings.json").read_text())
    assert settings["split"]["holdout"] == 0.1
    assert settings["split"]["held_out_episodes"] == _held(acro, 0.1)
    assert settings["recorded_by"]["holdout"] == "ppa discover"
    disc = json.loads((acro / "discovery" / "config.json").read_text())
    assert disc["holdout"] == 0.1
    protos = json.loads((acro / "discovery" / "prototypes.json").read_text())
    ds = load_dataset(acro)
    held_eps = set(_held(acro, 0.1))
    assert all(int(ds.episode[p["index"]]) not in held_eps for p in protos if p["index"] >= 0)

    assert main(["pwnet", run, "--prototypes", "ppa", "--epochs", "1"]) == 0
    pw = json.loads((acro / "pwnet" / "ppa" / "pwnet.json").read_text())
    assert pw["meta"]["holdout"] == 0.1
    pset = json.loads((acro / "pwnet" / "ppa" / "prototypes.json").read_text())
    assert pset["split"]["holdout"] == 0.1 and pset["split"]["held_episodes"] == _held(acro, 0.1)

    assert main(["evaluate", run, "--method", "ppa", "--trainings", "1", "--episodes", "1",
                 "--epochs", "1", "--no-progress"]) == 0
    ev = json.loads((acro / "eval" / "ppa.json").read_text())
    assert ev["config"]["holdout"] == 0.1 and ev["config"]["prototypes_per_class"] == 1
    assert ev["trainings"][0]["prototype_set"]["split"]["holdout"] == 0.1
    capsys.readouterr()

    for argv in (["pwnet", run, "--prototypes", "ppa", "--holdout", "0.2"],
                 ["evaluate", run, "--method", "ppa", "--holdout", "0.2"],
                 ["quality", run, "--holdout", "0.2"],
                 ["discover", run, "--holdout", "0.2"],
                 ["pwnet", run, "--prototypes", "heuristic", "--prototypes-per-class", "2"]):
        before = sorted(p.relative_to(acro) for p in acro.rglob("*"))
        flag = "--holdout 0.2" if "--holdout" in argv else "--prototypes-per-class 2"
        _one_line_exit_2(capsys, argv, flag, "disagrees", "recorded", "ppa discover")
        assert sorted(p.relative_to(acro) for p in acro.rglob("*")) == before  # nothing written


@pytest.mark.slow
def test_the_first_stage_decides_when_discovery_has_not_run(acro: Path, capsys) -> None:
    run = str(acro)
    assert main(["pwnet", run, "--prototypes", "heuristic", "--holdout", "0.1",
                 "--epochs", "1"]) == 0
    s = RunDir(acro).resolve()
    assert (s.holdout, s.recorded_by["holdout"]) == (0.1, "ppa pwnet")
    capsys.readouterr()
    _one_line_exit_2(capsys, ["discover", run, "--holdout", "0.2"], "--holdout 0.2 disagrees",
                     "ppa pwnet")
    assert main(["discover", run, "--epochs", "1", "--no-progress"]) == 0  # reads 0.1
    assert json.loads((acro / "discovery" / "config.json").read_text())["holdout"] == 0.1


def test_a_new_dataset_forgets_the_recorded_settings(acro: Path) -> None:
    RunDir(acro).record(RunSettings(0.1, 1, fill_missing="none"), "ppa pwnet",
                        np.array(_held(acro, 0.1)), fill=True)
    assert RunDir(acro).recorded().fill_missing == "none"
    collect_run(CollectConfig(policy=ACROBOT, out=acro, steps=300, n_envs=1, frames=False,
                              progress=False, overwrite=True))
    assert not (acro / "settings.json").exists()


def test_a_replaced_dataset_under_a_recorded_split_is_refused(acro: Path) -> None:
    from core.pwnet.task import load_task

    RunDir(acro).record(RunSettings(0.2, 1), "ppa discover", np.array([0, 1]))
    with pytest.raises(PPAError, match=r"holds out episodes \[0, 1\], but the dataset .* splits "
                                       r"into held-out episodes \[4, 9"):
        load_task(acro)


def test_the_study_build_refuses_a_k_that_is_not_the_runs(acro: Path, tmp_path: Path) -> None:
    from core.study.config import BuildSpec
    from core.study.scenarios import build

    RunDir(acro).record(RunSettings(0.2, 1), "ppa discover", np.array(_held(acro, 0.2)))
    spec = BuildSpec(policy=str(ACROBOT), out=str(tmp_path / "study"), run=str(acro),
                     prototypes_per_class=2)
    with pytest.raises(PPAError, match=r"prototypes_per_class: --prototypes-per-class 2 "
                                       r"disagrees with this run's recorded"):
        build(spec)


@pytest.mark.slow
def test_info_lists_the_runs_settings_pwnets_and_evaluations(acro: Path, capsys) -> None:
    assert main(["info", str(acro)]) == 0
    out = capsys.readouterr().out
    assert "settings none recorded yet" in out and "pwnet    none" in out and "eval     none" in out
    assert main(["pwnet", str(acro), "--prototypes", "heuristic", "--epochs", "1"]) == 0
    assert main(["evaluate", str(acro), "--method", "blackbox", "--trainings", "1",
                 "--episodes", "1", "--no-progress"]) == 0
    capsys.readouterr()
    assert main(["info", str(acro)]) == 0
    out = capsys.readouterr().out
    assert "settings holdout 0.2, K 1 (recorded by ppa pwnet" in out
    assert "; fill-missing heuristic (recorded by ppa pwnet)" in out
    assert "pwnet    heuristic    3 prototypes, seed 0, held-out agreement" in out
    assert "eval     blackbox     reward" in out and "(1 x 1 episodes)" in out


# -- the missing-class rule, a run setting like K (real Acrobot runs) ----------------------------

def _tree(run: Path) -> list[tuple[str, int]]:
    """Every path under ``run`` with its size (what a refused command must leave as it was)."""
    return sorted((str(p.relative_to(run)), p.stat().st_size if p.is_file() else -1)
                  for p in run.rglob("*"))


def _refused_fill(capsys, run: Path, command: str, flag: str, have: str, by: str) -> None:
    """``ppa COMMAND RUN --fill-missing FLAG`` is refused in one exact line, exit 2, nothing
    written."""
    extra = {"pwnet": ["--prototypes", "kmeans"], "evaluate": ["--method", "kmeans"],
             "ablate": ["--param", "m", "--values", "2"]}.get(command, [])
    before = _tree(run)
    capsys.readouterr()
    assert main([command, str(run), *extra, "--fill-missing", flag]) == 2
    captured = capsys.readouterr()
    assert captured.err.splitlines() == [
        f"ppa {command}: error: --fill-missing {flag} disagrees with this run's recorded "
        f"fill-missing {have} ({by}, {run / 'settings.json'}): leave --fill-missing out to use "
        f"it, or start a new run"], captured.err
    assert _tree(run) == before  # nothing written


@pytest.mark.slow
def test_the_first_filling_stage_records_the_rule_and_every_later_stage_uses_it(
        acro: Path, capsys) -> None:
    run = str(acro)
    assert main(["discover", run, "--epochs", "1", "--no-progress"]) == 0
    assert "fill_missing" not in json.loads((acro / "settings.json").read_text())
    split = json.loads((acro / "settings.json").read_text())["split"]
    assert main(["pwnet", run, "--prototypes", "heuristic", "--fill-missing", "none",
                 "--epochs", "1"]) == 0
    settings = json.loads((acro / "settings.json").read_text())
    assert settings["fill_missing"] == "none" and settings["split"] == split
    assert settings["recorded_by"] == {"holdout": "ppa discover",
                                       "prototypes_per_class": "ppa discover",
                                       "fill_missing": "ppa pwnet"}
    pw = json.loads((acro / "pwnet" / "heuristic" / "pwnet.json").read_text())["meta"]
    assert pw["fill_missing"] == "none"
    # a later stage without the flag applies the recorded rule, and its output says so
    assert main(["evaluate", run, "--method", "kmeans", "--trainings", "1", "--episodes", "1",
                 "--epochs", "1", "--no-progress"]) == 0
    ev = json.loads((acro / "eval" / "kmeans.json").read_text())
    assert ev["config"]["fill_missing"] == "none"
    assert ev["trainings"][0]["fill_missing"] == "none"
    assert ev["trainings"][0]["prototype_set"]["source_config"]["fill_missing"] == "none"
    assert main(["pwnet", run, "--prototypes", "random", "--epochs", "1"]) == 0
    pw = json.loads((acro / "pwnet" / "random" / "pwnet.json").read_text())["meta"]
    assert pw["fill_missing"] == "none"
    capsys.readouterr()
    assert main(["info", run]) == 0
    assert "; fill-missing none (recorded by ppa pwnet)" in capsys.readouterr().out
    for command in ("pwnet", "evaluate", "quality", "ablate", "trust"):
        _refused_fill(capsys, acro, command, "heuristic", "none", "ppa pwnet")


FIRST_FILLERS = {  # each stage that fills, as the run's first one, with its quickest settings
    "pwnet": (["--prototypes", "kmeans", "--epochs", "1"], "pwnet/kmeans/pwnet.json",
              ("meta", "fill_missing")),
    "evaluate": (["--method", "random", "--trainings", "1", "--episodes", "1", "--epochs", "1",
                  "--no-progress"], "eval/random.json", ("config", "fill_missing")),
    "quality": (["--sources", "heuristic", "--stability-seeds", "0", "--epochs", "1",
                 "--random-draws", "2", "--deletion-draws", "1"], "eval/quality.json",
                ("fill_missing",)),
    "ablate": (["--param", "m", "--values", "2", "--trainings", "1", "--episodes", "1",
                "--epochs", "1", "--pwnet-epochs", "1", "--workers", "1", "--no-progress"],
               "ablate/m/m=2.json", ("settings", "fill_missing")),
}


@pytest.mark.slow
@pytest.mark.parametrize("command", list(FIRST_FILLERS))
def test_whichever_stage_fills_first_records_the_rule(acro: Path, command: str, capsys) -> None:
    args, out, key = FIRST_FILLERS[command]
    assert not (acro / "settings.json").exists()
    assert main([command, str(acro), *args, "--fill-missing", "none"]) == 0
    settings = json.loads((acro / "settings.json").read_text())
    assert settings["fill_missing"] == "none"
    assert settings["recorded_by"] == dict.fromkeys(
        ("holdout", "prototypes_per_class", "fill_missing"), f"ppa {command}")
    doc = json.loads((acro / out).read_text())
    for k in key:
        doc = doc[k]
    assert doc == "none"  # the output records the rule it applied
    _refused_fill(capsys, acro, command, "heuristic", "none", f"ppa {command}")


@pytest.mark.slow
def test_a_settings_file_from_before_the_rule_is_read_and_completed(acro: Path, capsys) -> None:
    """A settings.json as written before the rule was a run setting (split and K only): its
    split is kept, a stage that fills nothing adds nothing, the first that fills adds the rule."""
    old = {"schema": "ppa-run-settings", "schema_version": 1,
           "split": {"holdout": 0.1, "rule": SPLIT_RULE, "held_out_episodes": _held(acro, 0.1)},
           "prototypes_per_class": 1,
           "recorded_by": {"holdout": "ppa discover", "prototypes_per_class": "ppa discover"}}
    (acro / "settings.json").write_text(json.dumps(old))
    run = str(acro)
    assert main(["evaluate", run, "--method", "blackbox", "--trainings", "1", "--episodes", "1",
                 "--no-progress"]) == 0
    assert json.loads((acro / "settings.json").read_text()) == old  # blackbox fills nothing
    capsys.readouterr()
    assert main(["info", run]) == 0
    out = capsys.readouterr().out
    assert "settings holdout 0.1, K 1 (recorded by ppa discover" in out
    assert "fill-missing not recorded yet (the first stage that fills decides: heuristic)" in out
    assert main(["evaluate", run, "--method", "heuristic", "--trainings", "1", "--episodes", "1",
                 "--epochs", "1", "--no-progress"]) == 0
    ev = json.loads((acro / "eval" / "heuristic.json").read_text())
    assert ev["config"]["fill_missing"] == "heuristic" and ev["config"]["holdout"] == 0.1
    assert json.loads((acro / "settings.json").read_text()) == {
        **old, "fill_missing": "heuristic",
        "recorded_by": {**old["recorded_by"], "fill_missing": "ppa evaluate"}}
    for command in ("pwnet", "evaluate", "quality", "ablate", "trust"):
        _refused_fill(capsys, acro, command, "none", "heuristic", "ppa evaluate")


@pytest.mark.slow
def test_a_nofill_run_beside_a_filled_one_has_its_own_rule(acro: Path, tmp_path: Path,
                                                           capsys) -> None:
    """docs/reproduce.sh's RUN-nofill: dataset and discovery symlinked from RUN, its own
    settings.json (RUN's recorded rule does not travel with them)."""
    run = str(acro)
    assert main(["discover", run, "--epochs", "1", "--no-progress"]) == 0
    assert main(["pwnet", run, "--prototypes", "ppa", "--epochs", "1"]) == 0
    parent = (acro / "settings.json").read_bytes()
    assert json.loads(parent)["fill_missing"] == "heuristic"
    nofill = tmp_path / "run-nofill"
    nofill.mkdir()
    (nofill / "dataset").symlink_to(acro / "dataset")
    (nofill / "discovery").symlink_to(acro / "discovery")
    assert RunDir(nofill).recorded().fill_missing is None
    assert main(["evaluate", str(nofill), "--method", "ppa", "--fill-missing", "none",
                 "--trainings", "1", "--episodes", "1", "--epochs", "1", "--no-progress"]) == 0
    ev = json.loads((nofill / "eval" / "ppa.json").read_text())
    assert ev["config"]["fill_missing"] == "none" and ev["trainings"][0]["fill_missing"] == "none"
    own = json.loads((nofill / "settings.json").read_text())
    assert own["fill_missing"] == "none" and own["recorded_by"]["fill_missing"] == "ppa evaluate"
    assert own["split"]["holdout"] == json.loads(parent)["split"]["holdout"]
    assert (acro / "settings.json").read_bytes() == parent  # the parent's rule is untouched
    assert not (acro / "eval").exists()
    _refused_fill(capsys, acro, "evaluate", "none", "heuristic", "ppa pwnet")
