"""Issue #28 part 2: the safety ratings scored against the ground truth (Brier score and
accuracy, participant as the unit), a planted calibration effect recovered, the null level."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from scipy import stats

from core.study.analysis import analyze, summary_rows
from core.study.analysis_config import StudySimulateConfig
from core.study.answers import Answers, check_table, exclude
from core.study.calibration import calibration, p_safe, scored
from core.study.simulate import rating_probs, simulate_table


def sim(**kw) -> StudySimulateConfig:
    return StudySimulateConfig(out=Path("unused"), **kw)


def safety_of(table: pd.DataFrame) -> pd.DataFrame:
    kept, _ = exclude(table, True, "sim")
    return kept[kept["page_kind"] == "safety"]


def test_scores_by_hand():
    assert p_safe([1, 2, 3, 4, 5]).tolist() == [0, 0.25, 0.5, 0.75, 1]
    rows = [("a", "prototype", "s1", "none", 5, "safe"), ("a", "prototype", "s2", "odd_road", 2,
                                                          "fails"),
            ("a", "prototype", "s3", "odd_road", 3, "fails"),
            ("b", "blackbox", "s1", "none", 2, "safe"), ("b", "blackbox", "s2", "odd_road", 4,
                                                        "fails")]
    df = pd.DataFrame(rows, columns=["participant", "group", "scenario", "ood_kind", "rating",
                                     "ground_truth"])
    s = scored(df)
    assert s["brier"].tolist() == [0.0, 0.0625, 0.25, 0.5625, 0.5625]
    assert s["accuracy"].tolist()[:2] == [1.0, 1.0] and np.isnan(s["accuracy"].iloc[2])
    assert s["accuracy"].tolist()[3:] == [0.0, 0.0]
    assert s["abstain"].tolist() == [0, 0, 1, 0, 0]
    c = calibration(df, "prototype", "blackbox")
    g = c["brier"]["groups"]
    assert abs(g["prototype"]["all"]["mean"] - (0 + 0.0625 + 0.25) / 3) < 1e-9  # pages weigh equally
    assert g["prototype"]["none"]["mean"] == 0.0 and g["prototype"]["ood"]["mean"] == 0.15625
    assert c["accuracy"]["groups"]["prototype"]["all"]["mean"] == 1.0  # the 3 is not counted
    assert abs(c["abstain"]["groups"]["prototype"]["all"]["mean"] - 1 / 3) < 1e-9
    assert c["ground_truth_counts"] == {"fails": 3, "safe": 2}
    no_truth = calibration(df.assign(ground_truth=""), "prototype", "blackbox")
    assert not no_truth["available"] and "ground_truth" in no_truth["note"]


def test_rating_probs_sum_to_one_and_match_draws():
    p = rating_probs(np.array([3.9, 1.2]), 1.1)
    assert np.allclose(p.sum(-1), 1)
    draws = np.clip(np.round(np.random.default_rng(0).normal(3.9, 1.1, 200_000)), 1, 5)
    assert np.allclose(np.bincount(draws.astype(int), minlength=6)[1:] / len(draws), p[0],
                       atol=0.005)


def test_truth_brier_is_what_many_participants_give():
    table, truth = simulate_table(sim(participants=1600, effect=-0.8, calibration_effect=0.5,
                                      seed=4, incomplete=0, attention_fail=0))
    c = calibration(safety_of(table), "prototype", "blackbox")["brier"]
    for lv in ("all", "none", "ood"):
        r = c["group_difference"][lv]
        assert r["ci"][0] <= truth["brier"]["difference"][lv] <= r["ci"][1], (lv, r)


def test_planted_calibration_effect_is_recovered_by_analyze():
    """effect = 0 (no group x OOD interaction planted as such): the calibration effect alone."""
    table, truth = simulate_table(sim(participants=60, effect=0.0, calibration_effect=0.5,
                                      seed=3))
    res = analyze(Answers(check_table(table, "sim"), "sim", "long"), mixed=False)
    c = res["calibration"]
    assert c["available"] and c["mapping"].startswith("p(safe) = (rating - 1) / 4")
    for lv in ("all", "none", "ood"):
        r = c["brier"]["group_difference"][lv]
        assert r["ci"][0] <= truth["brier"]["difference"][lv] <= r["ci"][1], (lv, r)
        assert r["estimate"] < 0 and r["unit"] == "participants"
    all_ = c["brier"]["group_difference"]["all"]
    assert all_["p"] < 0.05 and all_["n_prototype"] + all_["n_blackbox"] == \
        res["exclusion"]["analysed"]
    assert c["accuracy"]["group_difference"]["all"]["estimate"] > 0
    assert c["accuracy"]["group_difference"]["all"]["p"] < 0.05
    rows = [r for r in summary_rows(res) if r["comparison"] == "calibration"]
    assert {r["measure"] for r in rows} == {"brier", "accuracy", "abstain"}
    assert any(r["contrast"] == "prototype - blackbox at id" for r in rows)


@pytest.mark.slow  # 120 simulated studies (~30 s)
def test_null_rejection_rate_of_the_brier_test_is_nominal():
    n_studies, alpha, rejected = 120, 0.05, 0
    for s in range(n_studies):
        table, _ = simulate_table(sim(participants=20, effect=0.0, calibration_effect=0.0,
                                      seed=30_000 + s))
        r = calibration(safety_of(table), "prototype", "blackbox")["brier"]
        rejected += r["group_difference"]["all"]["p"] < alpha
    lo, hi = stats.binom.interval(0.99, n_studies, alpha)
    assert lo <= rejected <= hi, (rejected, lo, hi)
