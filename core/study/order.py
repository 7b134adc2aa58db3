"""Order effects: do safety ratings drift with the page's position in the study?

Fatigue (ratings sink as the study goes on) or learning (they change once a participant has
seen a few scenarios) shows as a slope of the ratings on the page's position. Each
participant sees the scenarios in an order of their own, drawn at random, so within a
participant the position is independent of which scenario is shown, and the participant's
OLS slope estimates the drift without bias, whatever the scenarios' own means. As in the
rest of the analysis the participant is the unit: each one is reduced to one slope
(:func:`participant_slopes`), and the slopes are tested across participants
(:func:`order_effect`).
"""

from __future__ import annotations

from typing import Any

import pandas as pd

from core.study.stats import one_sample_t, welch

MIN_PAGES = 3  # a slope from two pages is their difference: no residual, all noise

SAME_POSITION = "every rated page at the same position"


def participant_slopes(safety: pd.DataFrame, value: str = "rating",
                       min_pages: int = MIN_PAGES) -> pd.DataFrame:
    """Per participant, the OLS slope of ``value`` on the page's ``position``.

    For participant ``i`` with rated pages ``k`` at positions ``p_ik`` (0-based, in that
    participant's order) and answers ``y_ik``,

    ``slope_i = sum_k (p_ik - p̄_i)(y_ik - ȳ_i) / sum_k (p_ik - p̄_i)^2``

    (``p̄_i``, ``ȳ_i`` the participant's means): ``value`` points per page. Pages without
    ``value`` or ``position`` do not count.

    Returns one row per participant (sorted), columns ``group``, ``n_pages``, ``slope`` and
    ``left_out`` (the reason the slope is NaN: fewer than ``min_pages`` rated pages, or every
    rated page at the same position; empty where there is a slope).
    """
    df = safety[["participant", "position", value]].dropna().astype(
        {"position": float, value: float})
    by = df.groupby("participant")
    dp = df["position"] - by["position"].transform("mean")
    dy = df[value] - by[value].transform("mean")
    sums = pd.DataFrame({"participant": df["participant"], "sxy": dp * dy, "sxx": dp * dp}) \
        .groupby("participant").sum()
    out = pd.DataFrame(index=pd.Index(sorted(safety["participant"].unique()), name="participant"))
    out["group"] = safety.groupby("participant")["group"].first()
    out["n_pages"] = by.size().reindex(out.index, fill_value=0)
    spread = by["position"].nunique().reindex(out.index, fill_value=0) > 1
    few = out["n_pages"] < min_pages
    sums = sums.reindex(out.index)
    out["slope"] = (sums["sxy"] / sums["sxx"]).where(~few & spread)
    out["left_out"] = ""
    out.loc[~few & ~spread, "left_out"] = SAME_POSITION
    out.loc[few, "left_out"] = f"fewer than {min_pages} rated pages"
    return out


def order_effect(safety: pd.DataFrame, explained: str, reference: str, value: str = "rating",
                 alpha: float = 0.05, min_pages: int = MIN_PAGES) -> dict[str, Any]:
    """The mean drift of ``value`` per page, overall, per group, and the groups' difference.

    From the slopes ``slope_i`` of :func:`participant_slopes` (participants without one are
    counted in ``left_out``), the mean slope ``b = (1/n) sum_i slope_i`` is tested against 0
    by a one-sample t, ``t = b / (s_b / sqrt(n))`` on ``n - 1`` df, interval
    ``b ± t_{1-alpha/2, n-1} * s_b / sqrt(n)`` (:func:`core.study.stats.one_sample_t`); per
    group the same on that group's slopes; ``b_E - b_R`` by Welch's t
    (:func:`core.study.stats.welch`). ``n`` counts participants; the estimates are ``value``
    points per page (negative: answers sink as the study goes on).
    """
    pm = participant_slopes(safety, value, min_pages)
    slopes = pm["slope"]
    on = f"per-participant slopes of {value} on page position"

    def test(x: pd.Series) -> dict[str, Any]:
        return one_sample_t(x.to_numpy(), alpha, f"one-sample t on {on}",
                            f"needs at least 2 participants with a slope ({min_pages} or more "
                            "rated pages at different positions)",
                            "every participant has the same slope (no variance)")

    diff = welch(slopes[pm["group"] == explained].to_numpy(),
                 slopes[pm["group"] == reference].to_numpy(), alpha, (explained, reference))
    if "method" in diff:
        diff["method"] = f"Welch t on {on}"
    left = pm.loc[pm["slope"].isna(), "left_out"].value_counts()
    return {"estimate_unit": f"{value} points per page", "min_pages": min_pages,
            "participants": int(len(pm)), "participants_with_slope": int(slopes.notna().sum()),
            "left_out": {k: int(v) for k, v in sorted(left.items())},
            "overall": test(slopes),
            "groups": {g: test(sub["slope"]) for g, sub in pm.groupby("group")},
            "group_difference": diff, "_participants": pm}
