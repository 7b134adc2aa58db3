"""The analysis figures, labelled in the words the participants saw.

Every axis that shows a rating quotes the statement that was rated and its two ends
(``Strongly disagree`` … ``Strongly agree``, :data:`core.study.session.LIKERT`); summaries
are per participant (a dot each), with the group mean and its 95 % t interval.
"""

from __future__ import annotations

import io
import textwrap
from typing import Any

import numpy as np

from core.study.answers import ID_KIND
from core.study.session import LIKERT, QUESTIONS
from core.study.stats import ALL_OOD

COLORS = {"prototype": "#1971c2", "blackbox": "#e8590c"}
GROUP_NAMES = {"prototype": "prototype explanation", "blackbox": "black box (no explanation)"}


def rating_label(question: str) -> str:
    """``"<statement>" (1 = strongly disagree … 5 = strongly agree)`` for ``question``.

    ``representative`` names the prototype question: on side-by-side pages the participants
    read "Picture A/B represents this decision well." (one rating per picture).
    """
    text = QUESTIONS.get(question, question)
    if question == "representative" and "rep_a" in QUESTIONS:
        text = QUESTIONS["rep_a"].replace("Picture A", "Picture A/B")
    return (f"\u201c{text}\u201d\n(1 = {LIKERT[0].lower()} \u2026 "
            f"{len(LIKERT)} = {LIKERT[-1].lower()})")


def level_name(level: str) -> str:
    """How a condition is named on an axis."""
    if level == ID_KIND:
        return "in-distribution"
    if level == ALL_OOD:
        return "OOD (all)"
    return "OOD: " + level.replace("_", " ")


def _fmt(t: dict[str, Any]) -> str:
    if t.get("p") is None:
        return f"not tested ({t.get('note')})"
    return f"{t['estimate']:+.2f} [{t['ci'][0]:+.2f}, {t['ci'][1]:+.2f}], p = {t['p']:.3g}"


def _png(fig: Any) -> bytes:
    import matplotlib.pyplot as plt

    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=120)
    plt.close(fig)
    return buf.getvalue()


def _per_participant(ax: Any, a: dict[str, Any], res: dict[str, Any], question: str) -> None:
    pm = a["_participants"]
    levels = a["levels"]
    groups = [res["groups"]["explained"], res["groups"]["reference"]]
    x = np.arange(len(levels))
    rng = np.random.default_rng(0)  # jitter only
    for k, g in enumerate(groups):
        off = (k - 0.5) * 0.3
        sub = pm[pm["group"] == g]
        for j, lv in enumerate(levels):
            y = sub[lv].to_numpy(dtype=float)
            y = y[np.isfinite(y)]
            ax.scatter(np.full(len(y), x[j] + off) + rng.uniform(-0.06, 0.06, len(y)), y, s=9,
                       alpha=0.35, color=COLORS.get(g, "grey"), linewidths=0)
        means = [a["groups"][g][lv] for lv in levels]
        m = np.array([np.nan if s["mean"] is None else s["mean"] for s in means])
        lo = np.array([np.nan if s["ci"][0] is None else s["ci"][0] for s in means])
        hi = np.array([np.nan if s["ci"][1] is None else s["ci"][1] for s in means])
        ax.errorbar(x + off, m, yerr=[m - lo, hi - m], fmt="o-", capsize=4, lw=1.6,
                    color=COLORS.get(g, "grey"),
                    label=f"{GROUP_NAMES.get(g, g)} (n = {a['groups'][g]['participants']} "
                          "participants)")
    ax.set_xticks(x, [level_name(lv) for lv in levels])
    ax.set_ylim(0.8, 5.2)
    ax.set_yticks(range(1, 6))
    ax.set_ylabel(rating_label(question), fontsize=8.5)
    ax.set_xlabel("scenario condition (dots: one participant's mean; bars: mean and 95 % CI)",
                  fontsize=8.5)
    ax.legend(fontsize=8, loc="lower left")


def figure_a(res: dict[str, Any], key: str = "comparison_a", question: str = "safety") -> bytes:
    """Per-participant mean ratings by condition and group, with the interaction in the title."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    a = res[key]
    fig, ax = plt.subplots(figsize=(8.5, 4.8))
    _per_participant(ax, a, res, question)
    e, r = res["groups"]["explained"], res["groups"]["reference"]
    lines = [f"({GROUP_NAMES.get(e, e)} \u2212 {GROUP_NAMES.get(r, r)}) \u00d7 (OOD \u2212 ID), "
             f"Welch on participants: {_fmt(a['interaction'][ALL_OOD])}"]
    if ALL_OOD in a.get("interaction_mixed", {}):
        lines.append(f"mixed model (1 + OOD | participant): {_fmt(a['interaction_mixed'][ALL_OOD])}")
    ax.set_title("\n".join(lines), fontsize=8.5)
    fig.tight_layout()
    return _png(fig)


def figure_distributions(res: dict[str, Any]) -> bytes:
    """Share of each answer, ID vs OOD, one panel per group (descriptive: ratings pooled)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    a = res["comparison_a"]
    groups = [res["groups"]["explained"], res["groups"]["reference"]]
    levels = [lv for lv in a["levels"] if lv != ALL_OOD]
    fig, axes = plt.subplots(1, len(groups), figsize=(11, 4.2), sharey=True)
    x = np.arange(1, len(LIKERT) + 1)
    width = 0.8 / len(levels)
    colors = ["#2f9e44", "#e03131", "#9c36b5", "#f08c00", "#1098ad"]
    for ax, g in zip(axes, groups):
        for k, lv in enumerate(levels):
            counts = np.asarray(a["groups"][g]["answer_counts"][lv], dtype=float)
            frac = counts / counts.sum() if counts.sum() else counts
            ax.bar(x + (k - (len(levels) - 1) / 2) * width, frac, width=width,
                   color=colors[k % len(colors)], label=level_name(lv))
        ax.set_title(f"{GROUP_NAMES.get(g, g)} (n = {a['groups'][g]['participants']} "
                     "participants)", fontsize=9)
        ax.set_xticks(x, [f"{i}\n" + "\n".join(textwrap.wrap(t, 12)) for i, t in
                          zip(x, LIKERT)], fontsize=7.5)
        ax.set_xlabel(f"answer to \u201c{QUESTIONS.get('safety', 'safety')}\u201d", fontsize=8.5)
        ax.legend(fontsize=8)
    axes[0].set_ylabel("share of that group's answers\n(descriptive; tests use participant means)",
                       fontsize=8.5)
    fig.tight_layout()
    return _png(fig)


def figure_b(res: dict[str, Any]) -> bytes:
    """PPA vs heuristic prototype ratings per action class (participant means, 95 % CI)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    b = res["comparison_b"]
    classes = sorted(b["classes"])
    fig, ax = plt.subplots(figsize=(8.5, 4.6))
    x = np.arange(len(classes) + 1)
    names = ["all classes", *classes]
    recs = [b["overall"], *[b["classes"][c] for c in classes]]
    for k, (src, color, label) in enumerate((("ppa", "#1971c2", "PPA (sampled)"),
                                             ("heuristic", "#868e96", "PW-Net heuristic"))):
        m = np.array([r[src]["mean"] for r in recs], dtype=float)
        lo = np.array([np.nan if r[src]["ci"][0] is None else r[src]["ci"][0] for r in recs])
        hi = np.array([np.nan if r[src]["ci"][1] is None else r[src]["ci"][1] for r in recs])
        ax.errorbar(x + (k - 0.5) * 0.25, m, yerr=[m - lo, hi - m], fmt="o", capsize=4,
                    color=color, label=label)
    for j, r in enumerate(recs):
        p = r.get("p_holm", r.get("p"))
        txt = "n/a" if p is None else (f"\u0394 {r['estimate']:+.2f}\np{'(Holm)' if 'p_holm' in r else ''}"
                                       f" = {p:.2g}")
        ax.text(x[j], 5.05, txt, ha="center", va="bottom", fontsize=7)
    ax.set_xticks(x, names)
    ax.set_ylim(0.8, 5.6)
    ax.set_yticks(range(1, 6))
    ax.set_ylabel(rating_label("representative"), fontsize=8.5)
    ax.set_xlabel(f"action class (rated blind; n = {b['overall']['n']} participants, "
                  "paired per participant)", fontsize=8.5)
    ax.legend(fontsize=8, loc="lower left")
    fig.tight_layout()
    return _png(fig)


def figures(res: dict[str, Any]) -> dict[str, bytes]:
    """Every figure the result supports, by file name."""
    out = {}
    if res["comparison_a"]["available"]:
        out["analysis.png"] = figure_a(res)
        out["ratings.png"] = figure_distributions(res)
    if res["comparison_b"]["available"]:
        out["prototypes.png"] = figure_b(res)
    if res["confidence"]["available"]:
        out["confidence.png"] = figure_a(res, "confidence", "confidence")
    return out
