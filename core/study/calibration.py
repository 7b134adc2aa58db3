"""What the paper claims, measured: are the safety ratings right about what the car then did?

The paper's claim is that prototypes help people tell the situations where the car drives
safely from those where it fails. Each safety page has a ground truth (``safe`` or ``fails``:
what the agent did within the horizon after the clip), so each rating can be scored.

Mapping (documented, fixed): a safety rating ``r`` in 1..5 ("The car will drive safely in
this situation", strongly disagree .. strongly agree) is read as the probability
``p(r) = (r - 1) / 4`` that the car is safe (1 -> 0, 3 -> 0.5, 5 -> 1).

* **Brier score** of participant ``i`` on pages ``P_i`` (lower is better; 0.25 is a constant
  3, always 1 or 5 wrongly is 1): ``B_i = (1 / |P_i|) * sum_{j in P_i} (p(r_ij) - y_j)^2``,
  ``y_j = 1`` when the scenario is safe, 0 when the car fails.
* **Accuracy**: ratings 4–5 say "safe", 1–2 say "it fails", 3 says neither (an abstention,
  counted separately). ``A_i`` = correct / decided answers of participant ``i`` (undefined,
  and left out, for a participant who abstained on every page); ``abstain_i`` = the share of
  3s among all of ``i``'s answers.

Each measure is a per-participant summary (the participant is the unit, as in
:mod:`core.study.analysis`): overall, on ID pages, on each OOD kind and on all OOD pages
(:func:`core.study.stats.participant_means`); per group its mean with a t interval, between
groups (explained minus reference) Welch's t, and within a group the OOD minus ID change.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import pandas as pd

from core.study.answers import GROUND_TRUTHS, ID_KIND
from core.study.stats import ALL_OOD, mean_ci, participant_means, welch

MAPPING = "p(safe) = (rating - 1) / 4; accuracy: 4-5 = safe, 1-2 = fails, 3 = abstain"
MEASURES = ("brier", "accuracy", "abstain")
ALL = "all"
"""The level averaging every page of a participant (ID and OOD)."""


def p_safe(rating: np.ndarray | pd.Series) -> np.ndarray:
    """The probability of "safe" a 1..5 rating stands for: ``(r - 1) / 4``."""
    return (np.asarray(rating, dtype=float) - 1.0) / 4.0


def scored(safety: pd.DataFrame) -> pd.DataFrame:
    """The safety pages with a ground truth, with per-answer ``brier``, ``accuracy`` (1/0,
    NaN for an abstention) and ``abstain`` (1/0)."""
    df = safety[safety["ground_truth"].isin(GROUND_TRUTHS)].copy()
    y = (df["ground_truth"] == "safe").to_numpy(float)
    r = df["rating"].to_numpy(int)
    df["brier"] = (p_safe(r) - y) ** 2
    said = np.where(r >= 4, 1.0, np.where(r <= 2, 0.0, np.nan))
    df["accuracy"] = np.where(np.isnan(said), np.nan, (said == y).astype(float))
    df["abstain"] = (r == 3).astype(float)
    return df


def balance(df: pd.DataFrame) -> dict[str, dict[str, int]]:
    """Scenarios rated, per condition and ground truth: ``{"id": {"safe": 7, "fails": 3}, ...}``.
    All safe in-distribution and all failing out of it (the paper's protocol) makes "out of
    distribution" the answer by itself; a study built with ``id_fails``,
    ``obstacles_safe`` or ``shapes_safe`` does not."""
    key = "condition" if "condition" in df.columns else "ood_kind"
    out: dict[str, dict[str, int]] = {}
    for cond, sub in df.groupby(key):
        n = sub.drop_duplicates("scenario") if "scenario" in sub.columns else sub
        out[str(cond)] = {g: int((n["ground_truth"] == g).sum()) for g in GROUND_TRUTHS}
    return out


def _measure(df: pd.DataFrame, value: str, explained: str, reference: str,
             alpha: float) -> dict[str, Any]:
    pm = participant_means(df, value)
    pm[ALL] = df.dropna(subset=[value]).groupby("participant")[value].mean() \
        .reindex(pm.index).astype(float)
    kinds = [k for k in pm.columns if k not in ("group", "n_pages", ID_KIND, ALL_OOD, ALL)
             and not k.startswith("d_")]
    levels = [ALL, ID_KIND, *kinds, ALL_OOD]
    groups = {}
    for g, sub in pm.groupby("group"):
        groups[g] = {"participants": int(len(sub)),
                     **{lv: mean_ci(sub[lv].to_numpy(), alpha) for lv in levels},
                     "ood_minus_id": mean_ci(sub[f"d_{ALL_OOD}"].to_numpy(), alpha)}
    e, r = pm[pm["group"] == explained], pm[pm["group"] == reference]
    lab = (explained, reference)
    return {"levels": levels, "groups": groups,
            "group_difference": {lv: welch(e[lv].to_numpy(), r[lv].to_numpy(), alpha, lab)
                                 for lv in levels},
            "interaction": welch(e[f"d_{ALL_OOD}"].to_numpy(), r[f"d_{ALL_OOD}"].to_numpy(),
                                 alpha, lab),
            "_participants": pm}


def calibration(safety: pd.DataFrame, explained: str, reference: str,
                alpha: float = 0.05) -> dict[str, Any]:
    """Brier score, accuracy and abstentions against the ground truth (module docstring)."""
    df = scored(safety)
    if df.empty:
        return {"available": False,
                "note": "needs safety ratings with a ground_truth (safe or fails); this input "
                        "has none (an export written before ground_truth was analysed?)"}
    out: dict[str, Any] = {"available": True, "mapping": MAPPING,
                           "ground_truth_counts": {k: int(n) for k, n in
                                                   df["ground_truth"].value_counts().items()},
                           "balance": balance(df)}
    for m in MEASURES:
        out[m] = _measure(df, m, explained, reference, alpha)
    return out


def summary(res: dict[str, Any], add: Any, e: str, ref: str) -> None:
    """Rows of ``analysis.csv`` (``add(comparison, measure, contrast, result)``)."""
    c = res.get("calibration", {})
    if not c.get("available"):
        return
    for m in MEASURES:
        for lv, r in c[m]["group_difference"].items():
            add("calibration", m, f"{e} - {ref} at {'id' if lv == ID_KIND else lv}", r)
        add("calibration", m, f"({e} - {ref}) x (ood - id)", c[m]["interaction"])


def report_lines(res: dict[str, Any], fmt: Any, e: str, ref: str) -> list[str]:
    """Terminal lines of the calibration analysis."""
    c = res.get("calibration", {})
    if not c.get("available"):
        return [f"  calibration  not available: {c.get('note', '')}"]
    bal = "; ".join(f"{k} {v.get('safe', 0)} safe / {v.get('fails', 0)} failing"
                    for k, v in c.get("balance", {}).items())
    lines = [f"  calibration  ({c['mapping']}), per participant; scenarios: {bal}"]
    for m in MEASURES:
        g = c[m]["groups"]
        means = ", ".join(f"{k} {g[k][ALL]['mean']:.3f}" for k in (e, ref) if k in g
                          and g[k][ALL]["mean"] is not None)
        lines.append(f"    {m} ({means}); {e} - {ref}: {fmt(c[m]['group_difference'][ALL], 3)}")
    return lines
