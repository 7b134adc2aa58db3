"""The study's statistics, with the participant as the unit.

Ratings of one participant are not independent (a participant who rates everything high
does so on every page), so no test here treats ratings as the sample: each participant is
first reduced to a summary (:func:`participant_means`), and the tests compare summaries
across participants (:func:`welch`, :func:`paired`, :func:`one_sample_t`), or a mixed model
carries a random intercept and a random OOD slope per participant (:func:`mixed_interaction`).
The standard tests come from scipy and statsmodels; only their inputs are built here.
"""

from __future__ import annotations

import warnings
from typing import Any

import numpy as np
import pandas as pd

from core.study.answers import ID_KIND

ALL_OOD = "ood"  # the summary column averaging every OOD page, whatever its kind


def participant_means(safety: pd.DataFrame, value: str = "rating") -> pd.DataFrame:
    """Per participant, the mean of ``value`` on ID pages, on each OOD kind, and on all OOD.

    For participant ``i`` with pages ``P_i(k)`` of OOD kind ``k`` (``none`` = ID),

    ``m_i(k) = (1 / |P_i(k)|) * sum_{j in P_i(k)} y_ij``,
    ``m_i(ood) = mean of y_ij over every OOD page of i`` (pages weigh equally),
    ``d_i = m_i(ood) - m_i(none)``, and ``d_i(k) = m_i(k) - m_i(none)``.

    Returns one row per participant (sorted), columns ``group``, ``n_pages``, ``none``, each
    OOD kind, ``ood``, ``d_ood`` and ``d_<kind>``; NaN where a participant has no such page
    (or no ``value``, e.g. confidence not asked).
    """
    df = safety[["participant", "group", "ood_kind", value]].dropna(subset=[value])
    kinds = sorted(k for k in safety["ood_kind"].unique() if k != ID_KIND)
    out = pd.DataFrame(index=pd.Index(sorted(safety["participant"].unique()), name="participant"))
    out["group"] = safety.groupby("participant")["group"].first()
    out["n_pages"] = df.groupby("participant").size().reindex(out.index, fill_value=0)
    table = df.groupby(["participant", "ood_kind"])[value].mean().unstack("ood_kind") \
        .reindex(index=out.index)
    for k in [ID_KIND, *kinds]:
        out[k] = table[k].astype(float) if k in table.columns else np.nan
    ood = df[df["ood_kind"] != ID_KIND].groupby("participant")[value].mean()
    out[ALL_OOD] = ood.reindex(out.index).astype(float)
    out[f"d_{ALL_OOD}"] = out[ALL_OOD] - out[ID_KIND]
    for k in kinds:
        out[f"d_{k}"] = out[k] - out[ID_KIND]
    return out


def _clean(x: Any) -> np.ndarray:
    """Finite values, rounded to 1e-10: means of the same answers are then exactly equal
    (not a few ulps apart, which scipy reads as catastrophic cancellation)."""
    x = np.asarray(x, dtype=float)
    return np.round(x[np.isfinite(x)], 10)


def mean_ci(x: np.ndarray, alpha: float = 0.05) -> dict[str, Any]:
    """Mean of participant summaries with its t interval.

    ``mean ± t_{1-alpha/2, n-1} * s / sqrt(n)`` (``s`` the sample SD); no interval for n < 2.
    """
    x = _clean(x)
    n = len(x)
    out: dict[str, Any] = {"mean": float(x.mean()) if n else None, "ci": [None, None], "n": n,
                           "sd": float(x.std(ddof=1)) if n > 1 else None}
    if n > 1:
        from scipy import stats

        half = stats.t.ppf(1 - alpha / 2, n - 1) * x.std(ddof=1) / np.sqrt(n)
        out["ci"] = [float(x.mean() - half), float(x.mean() + half)]
    return out


def not_testable(why: str, **n: Any) -> dict[str, Any]:
    """A test that could not be run, with the reason and the ``n`` that it had."""
    return {"estimate": None, "ci": [None, None], "p": None, "note": why, **n}


def welch(a: np.ndarray, b: np.ndarray, alpha: float = 0.05, labels: tuple[str, str] = ("a", "b"),
          ) -> dict[str, Any]:
    """Welch's t test of ``mean(a) - mean(b)`` on per-participant summaries.

    ``t = (mean(a) - mean(b)) / SE``, ``SE = sqrt(s_a^2/n_a + s_b^2/n_b)``, with the
    Welch–Satterthwaite degrees of freedom
    ``nu = SE^4 / ((s_a^2/n_a)^2/(n_a-1) + (s_b^2/n_b)^2/(n_b-1))``; the interval is
    ``estimate ± t_{1-alpha/2, nu} * SE`` (scipy's ``ttest_ind(equal_var=False)``).
    Needs at least 2 participants in each group.
    """
    from scipy import stats

    a, b = _clean(a), _clean(b)
    n = {f"n_{labels[0]}": len(a), f"n_{labels[1]}": len(b), "unit": "participants"}
    if len(a) < 2 or len(b) < 2:
        return not_testable("needs at least 2 participants per group", **n)
    if np.var(a) == 0 and np.var(b) == 0:
        return not_testable("every participant has the same summary (no variance)", **n)
    with warnings.catch_warnings():  # one group's summaries all equal: exact, not a loss
        warnings.filterwarnings("ignore", "Precision loss occurred", RuntimeWarning)
        res = stats.ttest_ind(a, b, equal_var=False)
    ci = res.confidence_interval(1 - alpha)
    return {"estimate": float(a.mean() - b.mean()), "ci": [float(ci.low), float(ci.high)],
            "p": float(res.pvalue), "t": float(res.statistic), "df": float(res.df),
            "method": "Welch t on per-participant summaries", **n}


def one_sample_t(d: np.ndarray, alpha: float = 0.05,
                 method: str = "one-sample t on per-participant summaries",
                 few: str = "needs at least 2 participants",
                 same: str = "every participant has the same summary (no variance)",
                 ) -> dict[str, Any]:
    """One-sample t test of ``mean(d) = 0`` on per-participant summaries ``d_i``.

    ``t = mean(d) / (s_d / sqrt(n))`` on ``n - 1`` df, interval
    ``mean(d) ± t_{1-alpha/2, n-1} * s_d / sqrt(n)`` (scipy's ``ttest_1samp`` and its
    ``confidence_interval``). Not testable for ``n < 2`` (reason ``few``) or when every
    ``d_i`` is equal (reason ``same``; the estimate is still given).
    """
    from scipy import stats

    d = _clean(d)
    n = {"n": len(d), "unit": "participants"}
    if len(d) < 2:
        return not_testable(few, **n)
    if np.var(d) == 0:
        out = not_testable(same, **n)
        out["estimate"] = float(d.mean())
        return out
    res = stats.ttest_1samp(d, 0.0)
    ci = res.confidence_interval(1 - alpha)
    return {"estimate": float(d.mean()), "ci": [float(ci.low), float(ci.high)],
            "p": float(res.pvalue), "t": float(res.statistic), "df": float(res.df),
            "method": method, **n}


def paired(d: np.ndarray, alpha: float = 0.05) -> dict[str, Any]:
    """Paired comparison from per-participant differences ``d_i``.

    Paired t: ``t = mean(d) / (s_d / sqrt(n))`` on ``n - 1`` df, interval
    ``mean(d) ± t_{1-alpha/2, n-1} * s_d / sqrt(n)`` (:func:`one_sample_t`); Wilcoxon
    signed-rank (two-sided, zero differences dropped) as the rank-based check. Needs at
    least 2 participants.
    """
    from scipy import stats

    out = one_sample_t(d, alpha, "paired t on per-participant means",
                       "needs at least 2 participants who rated both sources",
                       "every participant has the same difference (no variance)")
    d = _clean(d)
    if out["p"] is not None:  # some variance, so some d_i != 0
        w = stats.wilcoxon(d, zero_method="wilcox", alternative="two-sided")
        out["wilcoxon"] = {"statistic": float(w.statistic), "p": float(w.pvalue),
                           "n_nonzero": int(np.sum(d != 0))}
    return out


def holm(ps: list[float | None]) -> list[float | None]:
    """Holm-adjusted p values (statsmodels ``multipletests``); ``None`` stays ``None``."""
    from statsmodels.stats.multitest import multipletests

    idx = [i for i, p in enumerate(ps) if p is not None]
    out: list[float | None] = [None] * len(ps)
    if idx:
        adj = multipletests([ps[i] for i in idx], method="holm")[1]
        for i, p in zip(idx, adj):
            out[i] = float(p)
    return out


def mixed_interaction(safety: pd.DataFrame, explained: str, reference: str,
                      alpha: float = 0.05, by_kind: bool = False,
                      min_per_group: int = 4) -> dict[str, Any]:
    """The group × OOD interaction in a linear mixed model (statsmodels ``MixedLM``, REML).

    ``rating_ij = a_j + b * E_i + c * E_i * O_j [+ per kind] + u_i + v_i * O_j + e_ij``

    with ``a_j`` a fixed effect per scenario (which absorbs the OOD main effect), ``E_i`` 1
    for the explained group, ``O_j`` 1 on OOD pages, a random intercept ``u_i`` and a random
    OOD slope ``v_i`` per participant (correlated, ``(1 + O | participant)``), and
    ``e_ij ~ N(0, s^2)``. ``c`` is the interaction: how much lower (negative) the explained
    group rates OOD relative to ID than the reference group. ``by_kind`` fits one ``c_k``
    per OOD kind (``E_i * [kind_j = k]``), the random slope staying on ``O_j``.
    The interval is Wald's, ``c ± z_{1-alpha/2} * SE(c)``; ``n`` counts participants.
    """
    df = safety[safety["group"].isin([explained, reference])].copy()
    n_e = int(df.loc[df["group"] == explained, "participant"].nunique())
    n_r = int(df.loc[df["group"] == reference, "participant"].nunique())
    n = {f"n_{explained}": n_e, f"n_{reference}": n_r, "n_ratings": len(df),
         "unit": "participants"}
    kinds = sorted(k for k in df["ood_kind"].unique() if k != ID_KIND)
    if min(n_e, n_r) < min_per_group:
        return {"_all": not_testable(f"the mixed model needs at least {min_per_group} "
                                     "participants per group", **n)}
    if not kinds or (df["ood_kind"] == ID_KIND).sum() == 0:
        return {"_all": not_testable("needs ID and OOD pages", **n)}
    df["E"] = (df["group"] == explained).astype(float)
    df["O"] = (df["ood_kind"] != ID_KIND).astype(float)
    terms = {}
    if by_kind:
        for i, k in enumerate(kinds):
            df[f"EK{i}"] = df["E"] * (df["ood_kind"] == k)
            terms[k] = f"EK{i}"
    else:
        df["EO"] = df["E"] * df["O"]
        terms[ALL_OOD] = "EO"
    df["rating"] = df["rating"].astype(float)
    formula = "rating ~ C(scenario) + E + " + " + ".join(terms.values())
    fit, note = _fit(df, formula)
    if fit is None:
        return {k: not_testable(f"the mixed model failed: {note}", **n) for k in terms}
    z = _z(alpha)
    method = ("MixedLM rating ~ scenario + group + group:" + ("OOD kind" if by_kind else "OOD")
              + ", (1 + OOD | participant), REML, Wald interval")
    out = {}
    for k, col in terms.items():
        est, se = float(fit.params[col]), float(fit.bse[col])
        out[k] = {"estimate": est, "ci": [est - z * se, est + z * se], "se": se,
                  "p": float(fit.pvalues[col]),
                  "method": method,
                  "converged": bool(fit.converged), "note": note, **n}
    return out


def _z(alpha: float) -> float:
    from scipy import stats

    return float(stats.norm.ppf(1 - alpha / 2))


def _fit(df: pd.DataFrame, formula: str) -> tuple[Any, str]:
    """Fit with a random OOD slope; fall back to a random intercept when that cannot be fit."""
    import statsmodels.formula.api as smf
    from statsmodels.tools.sm_exceptions import ConvergenceWarning

    notes = []
    for re_formula, what in (("~O", "random intercept and OOD slope"),
                             ("~1", "random intercept only (the slope model failed)")):
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            try:
                fit = smf.mixedlm(formula, df, groups=df["participant"],
                                  re_formula=re_formula).fit(reml=True)
            except (np.linalg.LinAlgError, ValueError) as e:
                notes.append(f"{what}: {e}")
                continue
        bad = [str(w.message).split("\n")[0] for w in caught
               if issubclass(w.category, (ConvergenceWarning, RuntimeWarning))]
        if np.all(np.isfinite(fit.bse)) and fit.converged:
            return fit, "; ".join([what, *notes, *sorted(set(bad))])
        notes.append(f"{what}: did not converge" + (f" ({bad[0]})" if bad else ""))
    return None, "; ".join(notes)
