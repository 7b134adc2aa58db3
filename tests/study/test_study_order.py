"""The order effect: per-participant slopes of ratings on page position equal their formula,
a planted drift is recovered, the test holds its level at no drift, and what cannot be tested
says why."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from scipy import stats

from core.study.analysis import analyze, report, summary_rows
from core.study.analysis_config import StudySimulateConfig
from core.study.answers import Answers, check_table, exclude
from core.study.order import SAME_POSITION, order_effect, participant_slopes
from core.study.simulate import simulate_table


def sim(**kw) -> StudySimulateConfig:
    return StudySimulateConfig(out=Path("unused"), **kw)


def kept_safety(cfg: StudySimulateConfig) -> pd.DataFrame:
    """The safety pages the analysis keeps (exclusion on)."""
    table, _ = simulate_table(cfg)
    kept, _ = exclude(table, True, "sim")
    return kept[kept["page_kind"] == "safety"]


def rows(pages: dict[str, list[tuple[float, float]]], group: str = "prototype") -> pd.DataFrame:
    """Safety rows from ``{participant: [(position, rating), ...]}``."""
    return pd.DataFrame([{"participant": pid, "group": group, "position": p, "rating": y,
                          "confidence": np.nan}
                         for pid, pr in pages.items() for p, y in pr])


def loop_slope(points: list[tuple[float, float]]) -> float:
    """``sum (p - p̄)(y - ȳ) / sum (p - p̄)^2``, by a plain loop; NaN below 3 pages or with
    every page at one position."""
    if len(points) < 3:
        return float("nan")
    pbar = sum(p for p, _ in points) / len(points)
    ybar = sum(y for _, y in points) / len(points)
    sxx = sum((p - pbar) ** 2 for p, _ in points)
    if sxx == 0:
        return float("nan")
    return sum((p - pbar) * (y - ybar) for p, y in points) / sxx


# -- the per-participant slope, by a plain loop and by np.polyfit --------------------------------
def test_participant_slopes_equal_a_plain_loop_and_polyfit():
    rng = np.random.default_rng(3)
    pages = {}
    for i in range(40):
        n = int(rng.integers(1, 16))
        pos = rng.permutation(20)[:n].astype(float)
        pages[f"p{i:02d}"] = list(zip(pos, rng.integers(1, 6, n).astype(float)))
    pages["two_pages"] = [(0.0, 2.0), (5.0, 4.0)]
    pages["same_position"] = [(3.0, 1.0), (3.0, 5.0), (3.0, 2.0), (3.0, 4.0)]
    pages["constant"] = [(0.0, 4.0), (2.0, 4.0), (7.0, 4.0), (9.0, 4.0)]
    pages["one_page"] = [(1.0, 3.0)]
    got = participant_slopes(rows(pages))
    assert list(got.index) == sorted(pages)
    for pid, pts in pages.items():
        want, slope = loop_slope(pts), got.loc[pid, "slope"]
        assert (np.isnan(want) and np.isnan(slope)) or abs(slope - want) < 1e-12, (pid, slope)
        assert got.loc[pid, "n_pages"] == len(pts)
        if not np.isnan(want):
            p, y = np.array(pts).T
            assert abs(np.polyfit(p, y, 1)[0] - slope) < 1e-9, pid
            assert got.loc[pid, "left_out"] == ""
    assert got.loc["constant", "slope"] == 0.0
    assert got.loc["two_pages", "left_out"] == got.loc["one_page", "left_out"] == \
        "fewer than 3 rated pages"
    assert got.loc["same_position", "left_out"] == SAME_POSITION


def test_pages_without_a_position_or_a_value_do_not_count():
    t = rows({"a": [(0.0, 1.0), (1.0, 2.0), (np.nan, 5.0), (3.0, 4.0)]})
    t.loc[3, "rating"] = np.nan
    got = participant_slopes(t).loc["a"]
    assert got["n_pages"] == 2 and np.isnan(got["slope"])
    assert np.isnan(participant_slopes(t, "confidence").loc["a", "slope"])


# -- a planted drift is recovered, with n = participants ------------------------------------------
def test_planted_order_drift_is_recovered():
    cfg = sim(participants=60, order_drift=-0.06, seed=2)
    safety = kept_safety(cfg)
    res = order_effect(safety, "prototype", "blackbox")
    r = res["overall"]
    assert r["estimate"] < 0 and r["ci"][1] < 0 and r["p"] < 0.05, r
    assert r["unit"] == "participants" and r["n"] == safety["participant"].nunique() < 60
    assert r["method"] == "one-sample t on per-participant slopes of rating on page position"
    for g in ("prototype", "blackbox"):
        assert res["groups"][g]["estimate"] < 0, res["groups"][g]
    diff = res["group_difference"]  # the same drift in both groups
    assert diff["ci"][0] <= 0 <= diff["ci"][1] and diff["method"].startswith("Welch t on")
    assert -0.06 - 0.03 < r["estimate"] < -0.06 + 0.03  # clipping shrinks it a little
    conf = order_effect(safety, "prototype", "blackbox", "confidence")["overall"]
    assert conf["ci"][0] <= 0 <= conf["ci"][1], conf  # drift planted on ratings only
    assert res["participants_with_slope"] == res["participants"] == r["n"]


def test_the_drift_changes_only_the_safety_ratings():
    """order_drift moves the latent safety rating and draws nothing: every other column, and
    every rating at drift 0, is what the simulator wrote before the drift existed."""
    base, truth = simulate_table(sim(participants=12, seed=6))
    drift, truth_d = simulate_table(sim(participants=12, seed=6, order_drift=-0.2))
    safety = (base["page_kind"] == "safety").to_numpy()
    pd.testing.assert_frame_equal(base.drop(columns="rating"), drift.drop(columns="rating"))
    assert (base.loc[~safety, "rating"] == drift.loc[~safety, "rating"]).all()
    assert (base.loc[safety, "rating"] != drift.loc[safety, "rating"]).any()
    assert truth["latent"]["order_drift"] == 0.0 and truth_d["latent"]["order_drift"] == -0.2
    assert truth["rating_scale"] == truth_d["rating_scale"]


# -- at no drift, the per-participant test rejects at its nominal rate ----------------------------
@pytest.mark.slow  # 200 simulated studies
def test_null_order_effect_rejection_rate_is_nominal():
    n_studies, alpha = 200, 0.05
    rej = rej_diff = 0
    for s in range(n_studies):
        res = order_effect(kept_safety(sim(participants=20, seed=50_000 + s)),
                           "prototype", "blackbox")
        rej += res["overall"]["p"] < alpha
        rej_diff += res["group_difference"]["p"] < alpha
    lo, hi = stats.binom.interval(0.99, n_studies, alpha)
    assert lo <= rej <= hi, (rej, lo, hi)
    assert lo <= rej_diff <= hi, (rej_diff, lo, hi)


# -- what cannot be tested says why ---------------------------------------------------------------
def test_not_testable_order_effects_give_the_reason():
    one = rows({"a": [(0.0, 1.0), (1.0, 3.0), (2.0, 2.0)]})
    res = order_effect(one, "prototype", "blackbox")
    assert res["overall"]["p"] is None and res["overall"]["n"] == 1
    assert res["overall"]["note"] == ("needs at least 2 participants with a slope (3 or more "
                                      "rated pages at different positions)")
    assert res["group_difference"]["note"] == "needs at least 2 participants per group"
    short = rows({"a": [(0.0, 1.0), (1.0, 3.0)], "b": [(0.0, 2.0), (4.0, 2.0)],
                  "c": [(2.0, 1.0), (2.0, 5.0), (2.0, 3.0)]})
    res = order_effect(short, "prototype", "blackbox")
    assert res["overall"]["n"] == 0 and "needs at least 2 participants" in res["overall"]["note"]
    assert res["left_out"] == {"fewer than 3 rated pages": 2, SAME_POSITION: 1}
    same = pd.concat([rows({"a": [(0.0, 1.0), (1.0, 2.0), (2.0, 3.0)],
                            "b": [(3.0, 2.0), (5.0, 4.0), (4.0, 3.0)]}),
                      rows({"c": [(1.0, 2.0), (2.0, 3.0), (0.0, 1.0)],
                            "d": [(0.0, 3.0), (1.0, 4.0), (2.0, 5.0)]}, "blackbox")])
    res = order_effect(same, "prototype", "blackbox")
    assert res["overall"]["note"] == "every participant has the same slope (no variance)"
    assert res["overall"]["estimate"] == 1.0 and res["overall"]["p"] is None
    assert res["group_difference"]["note"] == \
        "every participant has the same summary (no variance)"


def test_no_safety_ratings_no_order_effect():
    table, _ = simulate_table(sim(participants=8, seed=1, incomplete=0.0, attention_fail=0.0))
    protos = table[table["page_kind"] == "prototype_compare"].reset_index(drop=True)
    res = analyze(Answers(check_table(protos, "sim"), "sim", "long"), mixed=False)
    assert res["order_effect"] == {"available": False, "note": "needs safety ratings"}
    assert "  order  not available: needs safety ratings" in report(res)
    assert not [r for r in summary_rows(res) if r["comparison"] == "order"]


def test_analyze_reports_the_order_effect_of_rating_and_confidence():
    table, _ = simulate_table(sim(participants=24, seed=3, order_drift=-0.08))
    a = Answers(check_table(table, "sim"), "sim", "long")
    res = analyze(a, mixed=False)
    o = res["order_effect"]
    assert o["available"] and o["rating"]["overall"]["p"] < 0.05
    assert o["confidence"]["overall"]["n"] == res["exclusion"]["analysed"]
    got = {(r["measure"], r["contrast"]) for r in summary_rows(res) if r["comparison"] == "order"}
    for m in ("rating", "confidence"):
        assert {(m, "slope per page"), (m, "slope per page, prototype"),
                (m, "slope per page, blackbox"), (m, "prototype - blackbox, slope per page")} \
            <= got
    line = [x for x in report(res) if x.startswith("  order")]
    assert len(line) == 1 and "per-participant slopes" in line[0] and "confidence" in line[0]
    no_conf = analyze(replace(a, table=a.table.assign(confidence=np.nan)), mixed=False)
    assert "confidence" not in no_conf["order_effect"]
    assert "confidence" not in [x for x in report(no_conf) if x.startswith("  order")][0]
