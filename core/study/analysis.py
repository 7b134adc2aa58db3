"""``ppa study analyze``: the paper's two comparisons, with participants as the unit.

(A) ID vs OOD safety ratings per group. Each participant's mean rating on ID pages, on each
    OOD kind and on all OOD pages (:func:`core.study.stats.participant_means`). The paper's
    claim is the group × ID/OOD interaction: the explained (prototype) group's OOD − ID
    drop minus the black-box group's,
    ``c = mean_{i in E}(d_i) - mean_{i in R}(d_i)``, ``d_i = m_i(ood) - m_i(none)``,
    tested by Welch's t on the ``d_i`` (n = participants per group) and by a mixed model
    with scenario fixed effects and a random intercept and OOD slope per participant
    (:func:`core.study.stats.mixed_interaction`); each OOD kind separately too.
(B) PPA vs the comparison set (PW-Net's heuristic prototypes), rated blind: per participant, the mean
    rating of the PPA prototypes minus that of the heuristic ones, overall and per action
    class, by paired t (with its interval) and Wilcoxon signed-rank; Holm across classes.
Calibration (what the paper claims, measured against the ground truth): the Brier score of
the safety ratings read as probabilities, ``p(r) = (r - 1) / 4``, and their accuracy (4–5 safe,
1–2 fails, 3 abstains), per participant, per group, ID vs OOD, Welch between groups
(:mod:`core.study.calibration`).
Confidence ("I am confident in my answer.") gets the same per-participant treatment: the
groups' overall confidence and the group × OOD interaction on it.
Order effects (fatigue, learning): per participant, the OLS slope of the safety rating (and
of confidence) on the page's position, ``slope_i = sum_k (p_ik - p̄_i)(y_ik - ȳ_i) /
sum_k (p_ik - p̄_i)^2``; the mean slope by a one-sample t on the slopes, overall and per
group, and the groups' difference by Welch's t (:func:`core.study.order.order_effect`;
scenario order is random per participant, so the slope is unbiased).

Incomplete participants and those who failed the attention check are left out by default
(:func:`core.study.answers.exclude`), and the result says how many and why.
"""

from __future__ import annotations

import io
import json
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from core import csvsafe
from core.errors import PPAError
from core.io import atomic_write_bytes, atomic_write_text
from core.study.analysis_config import StudyAnalyzeConfig
from core.study.answers import ID_KIND, Answers, exclude, load_answers
from core.study.calibration import calibration
from core.study.calibration import report_lines as calibration_report
from core.study.calibration import summary as calibration_summary
from core.study.order import order_effect
from core.study.stats import (
    ALL_OOD,
    holm,
    mean_ci,
    mixed_interaction,
    paired,
    participant_means,
    welch,
)

SUMMARY_COLUMNS = ("comparison", "measure", "contrast", "method", "estimate", "ci_low",
                   "ci_high", "p", "p_holm", "n_participants", "note")
"""``p_holm``: Holm-adjusted across the family the JSON names (comparison B's classes);
empty where no adjustment applies."""


def comparison_a(safety: pd.DataFrame, explained: str, reference: str, alpha: float,
                 mixed: bool, value: str = "rating") -> dict[str, Any]:
    """ID vs OOD per group and the group × OOD interaction on ``value`` (rating/confidence)."""
    pm = participant_means(safety, value)
    kinds = [k for k in pm.columns if k not in ("group", "n_pages", ID_KIND, ALL_OOD)
             and not k.startswith("d_")]
    levels = [ID_KIND, *kinds, ALL_OOD]
    groups = {}
    for g, sub in pm.groupby("group"):
        pages = safety[safety["group"] == g].dropna(subset=[value])
        counts = {lv: np.bincount(pages.loc[pages["ood_kind"] == lv, value].astype(int),
                                  minlength=6)[1:6].tolist() for lv in [ID_KIND, *kinds]}
        groups[g] = {"participants": int(len(sub)), "answer_counts": counts,
                     **{lv: mean_ci(sub[lv].to_numpy(), alpha) for lv in levels},
                     **{f"{ALL_OOD}_minus_id" if lv == ALL_OOD else f"{lv}_minus_id":
                        mean_ci(sub[f"d_{lv}"].to_numpy(), alpha) for lv in [*kinds, ALL_OOD]}}
    e = pm[pm["group"] == explained]
    r = pm[pm["group"] == reference]
    lab = (explained, reference)
    inter = {lv: welch(e[f"d_{lv}"].to_numpy(), r[f"d_{lv}"].to_numpy(), alpha, lab)
             for lv in [ALL_OOD, *kinds]}
    simple = {lv: welch(e[lv].to_numpy(), r[lv].to_numpy(), alpha, lab)
              for lv in [ID_KIND, ALL_OOD, *kinds]}
    out: dict[str, Any] = {"levels": levels, "ood_kinds": kinds, "groups": groups,
                           "interaction": inter, "group_difference": simple}
    if mixed and value == "rating":
        pooled = mixed_interaction(safety, explained, reference, alpha)
        per_kind = mixed_interaction(safety, explained, reference, alpha, by_kind=True)
        out["interaction_mixed"] = {
            lv: pooled.get(lv) or per_kind.get(lv) or pooled.get("_all") or per_kind["_all"]
            for lv in [ALL_OOD, *kinds]}
    out["_participants"] = pm
    return out


def comparison_b(protos: pd.DataFrame, alpha: float) -> dict[str, Any]:
    """PPA minus heuristic prototype ratings, paired per participant, overall and per class.

    ``d_i = mean(y_ij : j PPA) - mean(y_ij : j heuristic)`` over participant ``i``'s
    prototype pages (per class: only that class's pages). Only pairs count: a participant's
    ratings of a class with both sources (a rating without its other source is left out and
    counted in ``unpaired_ratings``); ``pairs`` counts (participant, class) pairs.
    """
    unpaired = 0
    if not protos.empty:  # pairs: a participant's ratings of both sources for one class
        both = protos.groupby(["participant", "action_class"])["source"].transform("nunique")
        unpaired = int((both < 2).sum())
        protos = protos[(both == 2).to_numpy()]
    if protos.empty or set(protos["source"]) != {"ppa", "heuristic"}:
        have = sorted(set(protos["source"])) if not protos.empty else []
        return {"available": False,
                "note": "needs prototype_compare ratings of both sources (ppa and heuristic) "
                        f"of one action class; the export has {have or 'none'} paired"}
    means = protos.pivot_table(index=["participant", "action_class"], columns="source",
                               values="rating", aggfunc="mean")
    overall = protos.pivot_table(index="participant", columns="source", values="rating",
                                 aggfunc="mean")
    out: dict[str, Any] = {"available": True,
                           "overall": {**paired((overall["ppa"] - overall["heuristic"]).to_numpy(),
                                                alpha),
                                       "ppa": mean_ci(overall["ppa"].to_numpy(), alpha),
                                       "heuristic": mean_ci(overall["heuristic"].to_numpy(),
                                                            alpha)},
                           "classes": {}}
    for c, sub in means.groupby(level="action_class"):
        out["classes"][c] = {**paired((sub["ppa"] - sub["heuristic"]).to_numpy(), alpha),
                             "ppa": mean_ci(sub["ppa"].to_numpy(), alpha),
                             "heuristic": mean_ci(sub["heuristic"].to_numpy(), alpha)}
    names = sorted(out["classes"])
    for c, p in zip(names, holm([out["classes"][c]["p"] for c in names])):
        out["classes"][c]["p_holm"] = p
    out["participants_by_group"] = {g: int(s["participant"].nunique())
                                    for g, s in protos.groupby("group")}
    out["pairs"] = int(len(means))
    out["unpaired_ratings"] = unpaired
    out["_pairs"] = means.reset_index()
    return out


def analyze(answers: Answers, do_exclude: bool = True, explained: str = "prototype",
            reference: str = "blackbox", alpha: float = 0.05,
            mixed: bool = True, quality: Any = None) -> dict[str, Any]:
    """Both comparisons, the confidence analysis and the order effect of ``answers``.

    Returns a JSON-ready dict (per-participant tables under the private keys
    ``_participants`` of each comparison, for the plots and the CSV).
    """
    where = answers.source
    table, ex = exclude(answers.table, do_exclude, where, answers.roster, quality)
    present = sorted(table["group"].unique())
    for g in (explained, reference):
        if g not in present:
            raise PPAError(f"{where}: no analysed participant in group {g!r} (groups present: "
                           f"{', '.join(present)}); name the groups with --explained-group "
                           "and --reference-group")
    safety = table[table["page_kind"] == "safety"]
    protos = table[table["page_kind"] == "prototype_compare"]
    per_group = table.groupby("group")["participant"].nunique()
    res: dict[str, Any] = {
        "input": {"source": where, "format": answers.format, "notes": answers.notes,
                  "pages_in_no_comparison": dict(answers.skipped)},
        "unit": "participant",
        "alpha": alpha, "groups": {"explained": explained, "reference": reference},
        "exclusion": ex.as_dict(),
        "n": {"participants": {g: int(n) for g, n in per_group.items()},
              "ratings": {k: int(n) for k, n in table["page_kind"].value_counts().items()}},
        "told_action": {g: sorted(set(s["told_action"]) - {""})
                        for g, s in table.groupby("group")},
    }
    if safety.empty or not (safety["ood_kind"] != ID_KIND).any() \
            or not (safety["ood_kind"] == ID_KIND).any():
        res["comparison_a"] = {"available": False,
                               "note": "needs safety ratings of both ID and OOD scenarios"}
    else:
        res["comparison_a"] = {"available": True,
                               **comparison_a(safety, explained, reference, alpha, mixed)}
    res["comparison_b"] = comparison_b(protos, alpha)
    res["calibration"] = calibration(safety, explained, reference, alpha)
    conf = safety.dropna(subset=["confidence"])
    if conf.empty or not res["comparison_a"]["available"]:
        res["confidence"] = {"available": False, "note": "no confidence ratings"}
    else:
        c = comparison_a(conf, explained, reference, alpha, False, "confidence")
        pm = c["_participants"]
        overall = conf.groupby("participant")["confidence"].mean()
        g = pm["group"]
        c["overall_group_difference"] = welch(overall[g == explained].to_numpy(),
                                              overall[g == reference].to_numpy(), alpha,
                                              (explained, reference))
        res["confidence"] = {"available": True, **c}
    if safety.empty:
        res["order_effect"] = {"available": False, "note": "needs safety ratings"}
    else:
        res["order_effect"] = {"available": True, "rating": order_effect(
            safety, explained, reference, "rating", alpha)}
        if not conf.empty:
            res["order_effect"]["confidence"] = order_effect(conf, explained, reference,
                                                             "confidence", alpha)
    rt = table.groupby(["group", "page_kind"])["response_time_s"].median()
    res["response_time_median_s"] = {f"{g}/{k}": float(v) for (g, k), v in rt.items()
                                     if np.isfinite(v)}
    res["tests"] = _headline(res)
    return res


def _headline(res: dict[str, Any]) -> dict[str, Any]:
    """The few numbers a reader looks for first (all per-participant Welch/paired tests)."""
    a = res["comparison_a"]
    if not a["available"]:
        return {}
    out = {"interaction": a["interaction"][ALL_OOD], "id": a["group_difference"][ID_KIND],
           "ood": a["group_difference"][ALL_OOD]}
    if "interaction_mixed" in a:
        out["interaction_mixed"] = a["interaction_mixed"][ALL_OOD]
    if res["comparison_b"]["available"]:
        out["ppa_minus_heuristic"] = res["comparison_b"]["overall"]
    return out


def summary_rows(res: dict[str, Any]) -> list[dict[str, Any]]:
    """One row per estimate, for ``analysis.csv``."""
    rows = []

    def add(comparison: str, measure: str, contrast: str, r: dict[str, Any]) -> None:
        n = r.get("n", sum(v for k, v in r.items() if k.startswith("n_") and k != "n_ratings"
                           and isinstance(v, int)))
        rows.append({"comparison": comparison, "measure": measure, "contrast": contrast,
                     "method": r.get("method", ""), "estimate": r.get("estimate"),
                     "ci_low": r["ci"][0], "ci_high": r["ci"][1], "p": r.get("p"),
                     "p_holm": r.get("p_holm"),
                     "n_participants": n, "note": r.get("note", "") or ""})

    e, ref = res["groups"]["explained"], res["groups"]["reference"]

    def lvl(level: str) -> str:
        return "id" if level == ID_KIND else level

    for measure, key in (("rating", "comparison_a"), ("confidence", "confidence")):
        a = res[key]
        if not a.get("available"):
            continue
        for lv, r in a["interaction"].items():
            add("A", measure, f"({e} - {ref}) x ({lv} - id)", r)
        for lv, r in a.get("interaction_mixed", {}).items():
            add("A", measure, f"({e} - {ref}) x ({lv} - id)", r)
        for lv, r in a["group_difference"].items():
            add("A", measure, f"{e} - {ref} at {lvl(lv)}", r)
        if "overall_group_difference" in a:
            add("A", measure, f"{e} - {ref}, all scenarios", a["overall_group_difference"])
    calibration_summary(res, add, e, ref)
    b = res["comparison_b"]
    if b.get("available"):
        add("B", "prototype rating", "ppa - heuristic, all classes", b["overall"])
        for c, r in b["classes"].items():
            add("B", "prototype rating", f"ppa - heuristic, class {c}", r)
    o = res["order_effect"]
    for measure in ("rating", "confidence") if o["available"] else ():
        if measure in o:
            add("order", measure, "slope per page", o[measure]["overall"])
            for g, r in o[measure]["groups"].items():
                add("order", measure, f"slope per page, {g}", r)
            add("order", measure, f"{e} - {ref}, slope per page", o[measure]["group_difference"])
    return rows


def _public(obj: Any) -> Any:
    if isinstance(obj, dict):
        return {k: _public(v) for k, v in obj.items() if not str(k).startswith("_")}
    if isinstance(obj, list):
        return [_public(v) for v in obj]
    if isinstance(obj, (np.floating, np.integer)):
        return obj.item()
    return obj


def _csv(rows: list[dict[str, Any]], columns: tuple[str, ...] | list[str]) -> str:
    buf = io.StringIO()
    w = csvsafe.dict_writer(buf, columns, lineterminator="\n")
    w.writeheader()
    for r in rows:
        w.writerow({k: ("" if v is None else f"{v:.6g}" if isinstance(v, float) else v)
                    for k, v in r.items()})
    return buf.getvalue()


def write_outputs(res: dict[str, Any], out: Path, plots: bool = True) -> list[Path]:
    """``analysis.json``, ``analysis.csv``, ``participants.csv``,
    ``calibration_participants.csv`` (each participant's Brier score, accuracy and abstention
    rate per level) and the PNGs, each atomic."""
    out = Path(out)
    written = []
    path = out / "analysis.json"
    atomic_write_text(path, json.dumps(_public(res), indent=1, sort_keys=True) + "\n")
    written.append(path)
    path = out / "analysis.csv"
    atomic_write_text(path, _csv(summary_rows(res), SUMMARY_COLUMNS))
    written.append(path)
    if res["comparison_a"]["available"]:
        pm = res["comparison_a"]["_participants"].reset_index()
        path = out / "participants.csv"
        atomic_write_text(path, _csv(pm.to_dict("records"), list(pm.columns)))
        written.append(path)
    if res["calibration"]["available"]:
        cal = res["calibration"]
        pm = pd.concat({m: cal[m]["_participants"].drop(columns="group")
                        for m in ("brier", "accuracy", "abstain")}, axis=1)
        pm.columns = [f"{m}_{lv}" for m, lv in pm.columns]
        pm.insert(0, "group", cal["brier"]["_participants"]["group"])
        pm = pm.reset_index()
        path = out / "calibration_participants.csv"
        atomic_write_text(path, _csv(pm.to_dict("records"), list(pm.columns)))
        written.append(path)
    if plots:
        from core.study.analysis_plots import figures

        for name, png in figures(res).items():
            path = out / name
            atomic_write_bytes(path, png)
            written.append(path)
    return written


def report(res: dict[str, Any]) -> list[str]:
    """Terminal lines: exclusion, n, and each headline estimate with its interval."""
    def fmt(r: dict[str, Any], digits: int = 2) -> str:
        if r.get("p") is None:
            return f"not tested ({r.get('note')})"
        return (f"{r['estimate']:+.{digits}f} [{r['ci'][0]:+.{digits}f}, "
                f"{r['ci'][1]:+.{digits}f}], p = {r['p']:.3g}")

    ex = res["exclusion"]
    lines = [*res["input"]["notes"], _exclusion_line(ex)]
    lines.append("participants analysed: " + ", ".join(f"{g} {n}" for g, n in
                                                         res["n"]["participants"].items()))
    e, r = res["groups"]["explained"], res["groups"]["reference"]
    a = res["comparison_a"]
    if a["available"]:
        for lv, t in a["interaction"].items():
            lines.append(f"  A  ({e} - {r}) x ({_level(lv)} - ID), Welch on participants "
                         f"(n = {t[f'n_{e}']} + {t[f'n_{r}']}): {fmt(t)}")
        for lv, t in a.get("interaction_mixed", {}).items():
            lines.append(f"  A  ({e} - {r}) x ({_level(lv)} - ID), mixed model: {fmt(t)}")
    else:
        lines.append(f"  A  not available: {a['note']}")
    b = res["comparison_b"]
    if b["available"]:
        lines.append(f"  B  PPA - heuristic, paired (n = {b['overall']['n']}): {fmt(b['overall'])}")
        for c, t in b["classes"].items():
            lines.append(f"  B    class {c}: {fmt(t)}")
    else:
        lines.append(f"  B  not available: {b['note']}")
    lines += calibration_report(res, fmt, e, r)
    c = res["confidence"]
    if c["available"]:
        lines.append(f"  confidence, {e} - {r} overall: {fmt(c['overall_group_difference'])}")
    o = res["order_effect"]
    if o["available"]:
        t = o["rating"]["overall"]
        conf = f"; confidence {fmt(o['confidence']['overall'], 3)}" if "confidence" in o else ""
        lines.append(f"  order  rating change per page, one-sample t on per-participant slopes "
                     f"(n = {t['n']}): {fmt(t, 3)}{conf}")
    else:
        lines.append(f"  order  not available: {o['note']}")
    return lines


def _level(level: str) -> str:
    return "OOD" if level == ALL_OOD else level


def _exclusion_line(ex: dict[str, Any]) -> str:
    w = f"{ex['withdrawn']} withdrawn, " if ex["withdrawn"] else ""
    if not ex["applied"]:
        return (f"exclusion off: {ex['analysed']} of {ex['participants_in_export']} "
                f"participants analysed ({w}{ex['incomplete']} incomplete, "
                f"{ex['failed_attention']} failed attention)")
    return (f"excluded {ex['excluded']} of {ex['participants_in_export']} participants: "
            f"{w}{ex['incomplete']} incomplete, {ex['failed_attention']} failed the attention "
            f"check ({ex['both']} both), {ex.get('failed_comprehension', 0)} failed the check "
            f"of the instructions, {ex.get('speeders', 0)} speeders, "
            f"{ex.get('straight_liners', 0)} straight-liners; {ex['analysed']} analysed")


def analyze_cli(cfg: StudyAnalyzeConfig) -> str:
    """``ppa study analyze EXPORT --out DIR``: analyse, write the files, return the report."""
    if not 0 < cfg.alpha < 1:
        raise PPAError(f"--alpha must be between 0 and 1, got {cfg.alpha}")
    from core.study.quality import resolve

    quality = resolve(cfg.export, {"speeder_fraction": cfg.speeder_fraction,
                                   "straight_line_share": cfg.straight_line_share})
    answers = load_answers(cfg.export, cfg.db)
    res = analyze(answers, cfg.exclude, cfg.explained_group, cfg.reference_group, cfg.alpha,
                  cfg.mixed_model, quality)
    src = Path(cfg.export)
    out = Path(cfg.out) if cfg.out is not None else (
        src / "analysis" if src.is_dir() else src.parent / "analysis")
    written = write_outputs(res, out, cfg.plots)
    return "\n".join([*report(res), "written: " + ", ".join(str(p) for p in written)])
