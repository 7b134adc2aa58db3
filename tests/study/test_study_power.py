"""``ppa study power``: the power curve of the main test by simulation."""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np
import pytest

from core.study.analysis_config import StudyPowerConfig, StudySimulateConfig
from core.study.power import one_study_p, power_grid, wilson
from ppa_viewer.cli import main


@pytest.mark.parametrize(("k", "n"), [(0, 10), (3, 10), (10, 10), (50, 100), (1, 1), (7, 40)])
def test_wilson_matches_statsmodels(k, n) -> None:
    from statsmodels.stats.proportion import proportion_confint

    lo, hi = proportion_confint(k, n, alpha=0.05, method="wilson")
    assert wilson(k, n) == pytest.approx((lo, hi), abs=1e-6)
    assert np.isnan(wilson(0, 0)).all()


def test_one_study_is_the_analysis_welch_interaction() -> None:
    from core.study.answers import check_table, exclude
    from core.study.simulate import simulate_table
    from core.study.stats import participant_means, welch

    cfg = StudySimulateConfig(out=Path("unused"), participants=30, effect=-0.8, seed=4)
    table, _ = simulate_table(cfg)
    kept, _ = exclude(check_table(table, "t"), True, "t")
    pm = participant_means(kept[kept["page_kind"] == "safety"])
    want = welch(pm.loc[pm["group"] == "prototype", "d_ood"].to_numpy(),
                 pm.loc[pm["group"] == "blackbox", "d_ood"].to_numpy())["p"]
    assert one_study_p(cfg) == pytest.approx(want)


@pytest.mark.slow
def test_power_rises_with_the_effect_and_the_null_stays_near_alpha() -> None:
    rows = power_grid(StudyPowerConfig(out=Path("unused"), participants=(40,),
                                       effects=(0.0, -0.8), studies=40, seed=1), progress=False)
    null, planted = rows
    assert null["power"] <= 0.2 and planted["power"] >= 0.7
    assert null["ci_low"] <= 0.05 <= null["ci_high"]


def test_cli_writes_the_curve(tmp_path: Path, capsys) -> None:
    assert main(["study", "power", "--out", str(tmp_path), "--studies", "3", "--participants",
                 "20", "--effects", "0", "-0.8"]) == 0
    out = capsys.readouterr().out
    assert "effect -0.8" in out and "false positive rate" in out
    with open(tmp_path / "power.csv") as f:
        rows = list(csv.DictReader(f))
    assert [(r["participants"], r["effect"]) for r in rows] == [("20", "0.0"), ("20", "-0.8")]
    assert (tmp_path / "power.png").stat().st_size > 1000


@pytest.mark.parametrize(("argv", "message"), [
    (["--studies", "0"], "--studies must be at least 1, got 0"),
    (["--alpha", "1.5"], "--alpha must be between 0 and 1, got 1.5"),
    (["--participants", "2"], "--participants needs counts of at least 4"),
])
def test_bad_arguments_are_one_line(tmp_path: Path, capsys, argv, message) -> None:
    assert main(["study", "power", "--out", str(tmp_path), *argv]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and message in err[0], err
    assert not (tmp_path / "power.csv").exists()
