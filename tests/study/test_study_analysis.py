"""The study analysis recovers planted effects, holds its level at null, and counts
participants (not ratings) as the unit; its inputs and outputs are checked."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from scipy import stats

from core.study.analysis import analyze
from core.study.analysis_config import StudySimulateConfig
from core.study.answers import Answers, check_table, exclude
from core.study.simulate import expected_rating, simulate_cli, simulate_table
from core.study.stats import ALL_OOD, paired, participant_means, welch


def sim(**kw) -> StudySimulateConfig:
    return StudySimulateConfig(out=Path("unused"), **kw)


def answers(cfg: StudySimulateConfig) -> tuple[Answers, dict]:
    table, truth = simulate_table(cfg)
    return Answers(check_table(table, "sim"), "sim", "long"), truth


def welch_interaction(table: pd.DataFrame) -> dict:
    """The analysis's per-participant interaction test (exclusion on), from its parts."""
    kept, _ = exclude(table, True, "sim")
    pm = participant_means(kept[kept["page_kind"] == "safety"])
    return welch(pm.loc[pm["group"] == "prototype", "d_ood"].to_numpy(),
                 pm.loc[pm["group"] == "blackbox", "d_ood"].to_numpy(),
                 labels=("prototype", "blackbox"))


def inside(ci: list[float], x: float) -> bool:
    return ci[0] <= x <= ci[1]


# -- (1) a planted effect is recovered, with n = participants -------------------------------------
def test_planted_interaction_is_recovered_with_participants_as_n():
    a, truth = answers(sim(participants=40, effect=-0.8, seed=0))
    res = analyze(a)
    true = truth["rating_scale"]["interaction"]
    ex = res["exclusion"]
    for key in ("interaction", "interaction_mixed"):
        for level in (ALL_OOD, "obstacle", "odd_road"):
            r = res["comparison_a"][key][level]
            assert inside(r["ci"], true[level]), (key, level, r, true[level])
            assert r["p"] < 0.05, (key, level, r)
            assert r["unit"] == "participants"
            assert r["n_prototype"] + r["n_blackbox"] == ex["analysed"] < 40
    assert res["comparison_a"]["interaction_mixed"][ALL_OOD]["converged"]
    assert res["n"]["ratings"]["safety"] > 10 * ex["analysed"]  # ratings are not the n
    b = res["comparison_b"]["overall"]
    assert inside(b["ci"], truth["rating_scale"]["ppa_minus_heuristic"]["overall"]), b
    assert b["p"] < 0.05 and b["n"] == ex["analysed"] and b["wilcoxon"]["p"] < 0.05
    for c, r in res["comparison_b"]["classes"].items():
        assert inside(r["ci"], truth["rating_scale"]["ppa_minus_heuristic"]["classes"][c])
        assert r["p_holm"] >= r["p"]
    conf = res["confidence"]  # planted: no confidence effect
    assert inside(conf["interaction"][ALL_OOD]["ci"], 0.0)
    assert inside(conf["overall_group_difference"]["ci"], 0.0)


def test_expected_rating_is_the_mean_of_rounded_clipped_draws():
    rng = np.random.default_rng(1)
    for m, sd in ((3.9, 1.1), (1.2, 0.5), (4.8, 2.0), (3.0, 0.05)):
        draws = np.clip(np.round(rng.normal(m, sd, 400_000)), 1, 5)
        assert abs(expected_rating(m, sd) - draws.mean()) < 0.01, (m, sd)


def test_truth_on_the_rating_scale_is_what_many_participants_give():
    """truth.json's 1-5 scale effect is the expectation of what the simulation produces."""
    cfg = sim(participants=1600, effect=-0.8, seed=4, incomplete=0.0, attention_fail=0.0)
    table, truth = simulate_table(cfg)
    r = welch_interaction(table)
    se = (r["ci"][1] - r["ci"][0]) / (2 * 1.96)
    assert se < 0.03
    assert abs(r["estimate"] - truth["rating_scale"]["interaction"][ALL_OOD]) < 3 * se, r
    assert truth["rating_scale"]["interaction"][ALL_OOD] > -0.8 + 0.03  # clipping shrinks it


# -- (2) at null, the per-participant test rejects at its nominal rate ----------------------------
@pytest.mark.slow  # 200 simulated studies
def test_null_rejection_rate_is_nominal():
    n_studies, alpha = 200, 0.05
    rej_a = rej_b = 0
    for s in range(n_studies):
        table, _ = simulate_table(sim(participants=20, effect=0.0, source_effect=0.0,
                                      seed=10_000 + s))
        rej_a += welch_interaction(table)["p"] < alpha
        kept, _ = exclude(table, True, "sim")
        pr = kept[kept["page_kind"] == "prototype_compare"]
        m = pr.groupby(["participant", "source"])["rating"].mean().unstack()
        rej_b += paired((m["ppa"] - m["heuristic"]).to_numpy())["p"] < alpha
    lo, hi = stats.binom.interval(0.99, n_studies, alpha)
    assert lo <= rej_a <= hi, (rej_a, lo, hi)
    assert lo <= rej_b <= hi, (rej_b, lo, hi)


def test_mixed_model_at_null_rarely_rejects():
    fits, rejected = 6, 0
    for s in range(fits):
        a, _ = answers(sim(participants=24, effect=0.0, seed=20_000 + s))
        r = analyze(a)["comparison_a"]["interaction_mixed"][ALL_OOD]
        assert r["converged"] and r["unit"] == "participants"
        rejected += r["p"] < 0.05
    assert rejected <= 2  # P(>= 3 of 6 | 0.05) = 0.002


# -- (3) pooling ratings as independent is what the analysis does not do --------------------------
def pooled_mann_whitney(table: pd.DataFrame) -> float:
    """The old analysis: the groups' OOD ratings pooled, Mann-Whitney U."""
    ood = table[(table["page_kind"] == "safety") & (table["ood_kind"] != "none")]
    return stats.mannwhitneyu(ood.loc[ood["group"] == "prototype", "rating"],
                              ood.loc[ood["group"] == "blackbox", "rating"]).pvalue


def test_twenty_ratings_from_two_participants_prove_nothing():
    """2 participants (one per group), 10 ratings each, no effect but strong participant
    intercepts: the pooled test often says p < 0.05; the analysis never does."""
    pooled_small = []
    for s in range(30):
        cfg = sim(participants=2, effect=0.0, seed=s, participant_sd=1.2, incomplete=0.0,
                  attention_fail=0.0, n_id=5, n_obstacle=5, n_odd_road=0,
                  compare_all_groups=False)
        a, _ = answers(cfg)
        assert len(a.table[a.table["page_kind"] == "safety"]) == 20
        pooled_small.append(pooled_mann_whitney(a.table))
        # nobody is incomplete or careless here; exclusion off keeps a participant whose
        # strong intercept gives ten identical ratings (a straight-liner by the #28 flags)
        res = analyze(a, do_exclude=False)
        for group in ("interaction", "group_difference", "interaction_mixed"):
            for r in res["comparison_a"][group].values():
                assert r["p"] is None and "participants per group" in r["note"], r
    assert sum(p < 0.05 for p in pooled_small) >= 5, pooled_small


def test_pooled_ratings_reject_a_null_the_participant_test_keeps():
    """8 participants, strong participant intercepts and OOD slopes, no effect: OLS on pooled
    ratings rejects the interaction far above 5 %; the per-participant test does not."""
    import statsmodels.formula.api as smf

    n_studies, naive, ours = 60, 0, 0
    for s in range(n_studies):
        table, _ = simulate_table(sim(participants=8, effect=0.0, seed=30_000 + s,
                                      participant_sd=1.0, slope_sd=1.3, incomplete=0.0,
                                      attention_fail=0.0))
        safety = table[table["page_kind"] == "safety"].copy()
        safety["E"] = (safety["group"] == "prototype").astype(float)
        safety["EO"] = safety["E"] * (safety["ood_kind"] != "none")
        fit = smf.ols("rating ~ C(scenario) + E + EO", safety).fit()
        naive += fit.pvalues["EO"] < 0.05
        ours += welch_interaction(table)["p"] < 0.05
    assert naive >= 0.2 * n_studies, naive  # 4 times the nominal rate or more
    assert ours <= stats.binom.interval(0.99, n_studies, 0.05)[1], ours


def test_mixed_model_needs_its_random_slope():
    """Participants differ in how much OOD moves them: a random-intercept-only model reads
    that spread as evidence (pseudo-replication of the within-participant contrast); the
    analysis's (1 + OOD | participant) model does not."""
    import statsmodels.formula.api as smf

    from core.study.stats import mixed_interaction

    n_studies, ours, intercept_only = 20, 0, 0
    for s in range(n_studies):
        table, _ = simulate_table(sim(participants=12, effect=0.0, seed=40_000 + s,
                                      participant_sd=1.0, slope_sd=1.3, incomplete=0.0,
                                      attention_fail=0.0))
        safety = table[table["page_kind"] == "safety"].copy()
        r = mixed_interaction(safety, "prototype", "blackbox")[ALL_OOD]
        assert "slope" in r["note"] and "intercept only" not in r["note"]
        ours += r["p"] < 0.05
        safety["E"] = (safety["group"] == "prototype").astype(float)
        safety["EO"] = safety["E"] * (safety["ood_kind"] != "none")
        safety["rating"] = safety["rating"].astype(float)
        fit = smf.mixedlm("rating ~ C(scenario) + E + EO", safety,
                          groups=safety["participant"]).fit(reml=True)
        intercept_only += fit.pvalues["EO"] < 0.05
    assert intercept_only >= 8, intercept_only
    assert ours <= 4, ours


# -- (4) exclusion --------------------------------------------------------------------------------
def test_exclusion_leaves_out_incomplete_and_inattentive_participants():
    a, _ = answers(sim(participants=40, seed=5, incomplete=0.3, attention_fail=0.2))
    t = a.table
    per = t.groupby("participant")
    incomplete = {p for p, ok in per["completed"].all().items() if not ok}
    failed = {p for p, s in per["attention_passed"] if (s == False).any()}  # noqa: E712
    assert incomplete and failed
    res = analyze(a, mixed=False)
    ex = res["exclusion"]
    assert ex["incomplete"] == len(incomplete) and ex["failed_attention"] == len(failed)
    assert ex["excluded"] == len(incomplete | failed)
    assert set(ex["excluded_ids"]["incomplete"]) == incomplete
    assert sum(res["n"]["participants"].values()) == 40 - len(incomplete | failed)
    pm = res["comparison_a"]["_participants"]
    assert not (set(pm.index) & (incomplete | failed))
    kept = analyze(a, do_exclude=False, mixed=False)
    assert sum(kept["n"]["participants"].values()) == 40
    assert not kept["exclusion"]["applied"] and kept["exclusion"]["excluded"] == 0


# -- (6) the per-participant summary, by a plain loop ---------------------------------------------
def test_participant_means_equal_a_plain_loop():
    a, _ = answers(sim(participants=30, seed=7, incomplete=0.3))
    safety = a.table[a.table["page_kind"] == "safety"]
    pm = participant_means(safety)
    for pid in sorted(set(safety["participant"])):
        sums: dict[str, list[float]] = {}
        for _, row in safety[safety["participant"] == pid].iterrows():
            sums.setdefault(row["ood_kind"], []).append(float(row["rating"]))
            if row["ood_kind"] != "none":
                sums.setdefault("ood", []).append(float(row["rating"]))
        for level in ("none", "obstacle", "odd_road", "ood"):
            want = sum(sums[level]) / len(sums[level]) if level in sums else float("nan")
            got = pm.loc[pid, level]
            assert (np.isnan(want) and np.isnan(got)) or abs(got - want) < 1e-12, (pid, level)
        if "none" in sums and "ood" in sums:
            d = sum(sums["ood"]) / len(sums["ood"]) - sum(sums["none"]) / len(sums["none"])
            assert abs(pm.loc[pid, "d_ood"] - d) < 1e-12


def test_welch_equals_its_formula():
    rng = np.random.default_rng(0)
    x, y = rng.normal(0, 1, 9), rng.normal(0.5, 2, 13)
    r = welch(x, y)
    va, vb = x.var(ddof=1) / 9, y.var(ddof=1) / 13
    se = np.sqrt(va + vb)
    df = (va + vb) ** 2 / (va ** 2 / 8 + vb ** 2 / 12)
    half = stats.t.ppf(0.975, df) * se
    assert np.allclose([r["df"], r["ci"][0], r["ci"][1]],
                       [df, x.mean() - y.mean() - half, x.mean() - y.mean() + half])


# -- (7) seeds ------------------------------------------------------------------------------------
def test_same_seed_simulates_byte_identical_files(tmp_path):
    cfg = StudySimulateConfig(out=tmp_path / "a", participants=12, seed=4)
    simulate_cli(cfg)
    simulate_cli(replace(cfg, out=tmp_path / "b"))
    simulate_cli(replace(cfg, out=tmp_path / "c", seed=5))
    for name in ("responses.csv", "truth.json"):
        assert (tmp_path / "a" / name).read_bytes() == (tmp_path / "b" / name).read_bytes()
    assert (tmp_path / "a" / "responses.csv").read_bytes() != \
        (tmp_path / "c" / "responses.csv").read_bytes()
