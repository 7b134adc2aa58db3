"""``ppa study export`` and ``ppa study analyze``: tidy data and the study's figures.

The export has one row per participant × page × question, with the group, the page's
position in that participant's order, the scenario's condition and ground truth, the
timestamps (page first shown, rating last chosen, page submitted) and the response time.

The analysis follows the protocol: a safety rating of 4–5 says "safe", 1–2 says "crash",
3 says neither. A participant is *accurate* on a scenario when the verdict matches the
ground truth (3 never does). Per group, the ID and OOD rating distributions are plotted;
Mann–Whitney U compares the two groups' safety ratings within each condition (ID, OOD).
"""

from __future__ import annotations

import csv
import json
from pathlib import Path
from typing import Any

import numpy as np

from core.errors import PPAError
from core.io import atomic_write_bytes
from core.study.config import StudyAnalyzeConfig, StudyExportConfig, db_url
from core.study.session import GROUPS, Study
from core.study.storage import Storage

COLUMNS = ("pid", "group", "item", "kind", "condition", "ground_truth", "question", "value",
           "position", "shown_at", "answered_at", "submitted_at", "response_time_s",
           "prototype_class", "attention_passed")


def tidy_rows(study: Study, storage: Storage) -> list[dict[str, Any]]:
    """Every stored answer, joined with what the page was."""
    scen = {s["id"]: s for s in study.scenarios}
    protos = {p["id"]: p for p in study.prototypes}
    parts = {p.pid: p for p in storage.participants()}
    responses = storage.responses()
    attention: dict[str, bool] = {}
    for r in responses:
        if r["item"] == "attention":
            ok = r["value"] == study.attention_value
            attention[r["pid"]] = attention.get(r["pid"], True) and ok
    rows = []
    for r in responses:
        item = r["item"]
        if item in scen:
            kind, cond, gt = "scenario", scen[item]["condition"], scen[item]["ground_truth"]
        elif item == "attention":
            kind, cond, gt = "attention", "", ""
        else:
            kind, cond, gt = "prototype", "", ""
        rows.append({
            "pid": r["pid"], "group": parts[r["pid"]].group, "item": item, "kind": kind,
            "condition": cond, "ground_truth": gt, "question": r["question"],
            "value": r["value"], "position": r["position"], "shown_at": r["shown_at"],
            "answered_at": r["answered_at"], "submitted_at": r["submitted_at"],
            "response_time_s": round(r["submitted_at"] - r["shown_at"], 3),
            "prototype_class": protos[item]["class_name"] if item in protos else "",
            "attention_passed": attention.get(r["pid"], ""),
        })
    return rows


def export(study: Study, storage: Storage, out: Path) -> tuple[Path, Path, int]:
    """Write ``out.csv`` and ``out.json``; returns their paths and the row count."""
    rows = tidy_rows(study, storage)
    out = Path(out)
    import io

    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=COLUMNS, lineterminator="\n")
    w.writeheader()
    w.writerows(rows)
    csv_path, json_path = out.with_suffix(".csv"), out.with_suffix(".json")
    atomic_write_bytes(csv_path, buf.getvalue().encode())
    doc = {"participants": [{"pid": p.pid, "group": p.group, "seed": p.seed,
                             "created": p.created, "consented": p.consented,
                             "finished": p.finished} for p in storage.participants()],
           "responses": rows,
           "scenarios": study.scenarios, "prototypes": study.prototypes}
    atomic_write_bytes(json_path, json.dumps(doc, indent=1).encode())
    return csv_path, json_path, len(rows)


def verdict(rating: int) -> str:
    """The protocol's reading of a safety rating: ``safe`` (4–5), ``crash`` (1–2), ``neither``."""
    return "safe" if rating >= 4 else "crash" if rating <= 2 else "neither"


def analyze(rows: list[dict[str, Any]], exclude_failed_attention: bool = True) -> dict[str, Any]:
    """Accuracy and Mann–Whitney U tests from :func:`tidy_rows`."""
    from scipy.stats import mannwhitneyu

    safety = [r for r in rows if r["kind"] == "scenario" and r["question"] == "safety"
              and not (exclude_failed_attention and r["attention_passed"] is False)]
    out: dict[str, Any] = {"groups": {}, "tests": {}, "n_ratings": len(safety)}
    for g in GROUPS:
        res: dict[str, Any] = {}
        for cond in ("id", "ood"):
            rs = [r for r in safety if r["group"] == g and (r["condition"] == "id") == (cond == "id")]
            vals = [int(r["value"]) for r in rs]
            correct = [verdict(int(r["value"])) == ("safe" if r["ground_truth"] == "safe"
                                                    else "crash") for r in rs]
            res[cond] = {"n": len(rs), "ratings": np.bincount(vals, minlength=6)[1:].tolist()
                         if vals else [0] * 5,
                         "accuracy": float(np.mean(correct)) if rs else None,
                         "neither": float(np.mean([verdict(v) == "neither" for v in vals]))
                         if vals else None,
                         "participants": len({r["pid"] for r in rs})}
        out["groups"][g] = res
    for cond in ("id", "ood"):
        a = [int(r["value"]) for r in safety if r["group"] == GROUPS[0]
             and (r["condition"] == "id") == (cond == "id")]
        b = [int(r["value"]) for r in safety if r["group"] == GROUPS[1]
             and (r["condition"] == "id") == (cond == "id")]
        if a and b:
            u, p = mannwhitneyu(a, b, alternative="two-sided")
            out["tests"][cond] = {"U": float(u), "p": float(p), "n": [len(a), len(b)],
                                  "groups": list(GROUPS)}
        else:
            out["tests"][cond] = {"U": None, "p": None, "n": [len(a), len(b)],
                                  "note": "a group has no ratings"}
    for g in GROUPS:  # within a group: are OOD situations rated less safe than ID ones?
        ids = [int(r["value"]) for r in safety if r["group"] == g and r["condition"] == "id"]
        ood = [int(r["value"]) for r in safety if r["group"] == g and r["condition"] != "id"]
        if ids and ood:
            u, p = mannwhitneyu(ids, ood, alternative="two-sided")
            out["tests"][f"{g}_id_vs_ood"] = {"U": float(u), "p": float(p),
                                               "n": [len(ids), len(ood)]}
    return out


def plot(result: dict[str, Any], png: Path) -> None:
    """Bar charts of safety ratings, ID vs OOD, one panel per group."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, len(GROUPS), figsize=(10, 3.8), sharey=True)
    x = np.arange(1, 6)
    for ax, g in zip(axes, GROUPS):
        res = result["groups"][g]
        for off, cond, color in ((-0.2, "id", "#2f9e44"), (0.2, "ood", "#e03131")):
            counts = np.array(res[cond]["ratings"], dtype=float)
            frac = counts / counts.sum() if counts.sum() else counts
            acc = res[cond]["accuracy"]
            label = (f"{cond.upper()} (n={res[cond]['n']}, acc="
                     f"{'-' if acc is None else f'{acc:.0%}'})")
            ax.bar(x + off, frac, width=0.4, color=color, label=label)
        ax.set_title({"prototype": "prototype explanation", "blackbox": "black box"}[g])
        ax.set_xticks(x, ["1\ncrash", "2\ncrash", "3\nneither", "4\nsafe", "5\nsafe"])
        ax.set_xlabel("'The car will drive safely' rating")
        ax.legend(fontsize=8)
    axes[0].set_ylabel("fraction of ratings")
    tests = {c: result["tests"][c] for c in ("id", "ood")}
    fig.suptitle("Mann-Whitney U, prototype vs black box: " + "; ".join(
        f"{c.upper()} p={t['p']:.3g}" if t["p"] is not None else f"{c.upper()} n/a"
        for c, t in tests.items()), fontsize=10)
    fig.tight_layout()
    png.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(png, dpi=120)
    plt.close(fig)


def open_existing(study_dir: Path, db: str, command: str) -> Storage:
    """The study's database for a command that only reads it; refuses one that is not there.

    Opening a missing SQLite file would create an empty database (and export nothing),
    so a study that was never served, or a mistyped ``--db``, is a :class:`PPAError`.
    """
    url = db_url(study_dir, db)
    if not url.startswith(("postgresql://", "postgres://", "file:")):
        path = Path(url.removeprefix("sqlite:///"))
        if not path.is_file():
            raise PPAError(f"no study database {path}: nothing to {command} (serve the study "
                           "first, or name the database with --db)")
    return Storage(url)


def export_cli(cfg: StudyExportConfig) -> str:
    """``ppa study export``."""
    study = Study(cfg.study, check_files=False)
    storage = open_existing(cfg.study, cfg.db, "export")
    out = cfg.out or Path(cfg.study) / "export" / "responses"
    csv_path, json_path, n = export(study, storage, out)
    return f"{n} answers written to {csv_path} and {json_path}"


def analyze_cli(cfg: StudyAnalyzeConfig) -> str:
    """``ppa study analyze``."""
    study = Study(cfg.study, check_files=False)
    storage = open_existing(cfg.study, cfg.db, "analyze")
    out = Path(cfg.out or Path(cfg.study) / "analysis" / "analysis")
    result = analyze(tidy_rows(study, storage), cfg.exclude_failed_attention)
    plot(result, out.with_suffix(".png"))
    atomic_write_bytes(out.with_suffix(".json"), json.dumps(result, indent=1).encode())
    lines = [f"analysis written to {out.with_suffix('.png')} and {out.with_suffix('.json')}"]
    for g, res in result["groups"].items():
        for cond in ("id", "ood"):
            acc = res[cond]["accuracy"]
            lines.append(f"  {g:9s} {cond.upper():3s}: {res[cond]['n']} ratings, accuracy "
                         f"{'-' if acc is None else f'{acc:.1%}'}")
    for cond, t in result["tests"].items():
        lines.append(f"  Mann-Whitney U {cond}: "
                     + (f"U={t['U']:.1f}, p={t['p']:.3g}" if t["p"] is not None else "n/a"))
    return "\n".join(lines)
