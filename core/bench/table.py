"""``ppa table``: the paper's Tables 1-2 (methods x envs, reward mean ± SE) from stored results.

Reads ``RUN/eval/<method>.json`` of every run given (written by ``ppa evaluate``; nothing is
re-run) and lays them out as the paper does: one row per method (Our method = PW-Net with PPA
prototypes, PW-Net = heuristic prototypes, VIPER, PW-Net*, k-means, random, Black-Box), one
column per env. Table 1 holds CarRacing, BipedalWalker and HumanoidStandup, Table 2 Pong,
LunarLander and Acrobot; any other env (CartPole, ...) joins Table 2. A missing result is
"-"; VIPER on a pixel env is "N/A". The best mean per column is bold (among its 5 x 30 cells
where it has any: a † cell is not ranked against them). Writes Markdown and a
long-format CSV (one row per run and method, with fidelity and the seeds' counts).
"""

from __future__ import annotations

import io
import json
from pathlib import Path
from typing import Any

from core import csvsafe
from core.bench.config import TableConfig
from core.errors import PPAError
from core.io import atomic_write_text

ROWS = (("ppa", "Our method"), ("ppa-stable", "Our method, stable (3-seed vote)"), ("heuristic", "PW-Net"), ("human", "PW-Net, human-curated"), ("viper", "VIPER"), ("learned", "PW-Net*"),
        ("kmeans", "k-means"), ("random", "Random prototypes"), ("blackbox", "Black-Box"))
TABLE1 = ("CarRacing", "BipedalWalker", "HumanoidStandup")
TABLE2 = ("Pong", "LunarLander", "Acrobot")
PIXEL = ("CarRacing", "Pong")
FULL_PROTOCOL = (5, 30)  # the paper's trainings x episodes per cell
PRETTY = {"CarRacing": "Car Racing", "BipedalWalker": "BipedalWalker",
          "HumanoidStandup": "HumanoidStandup", "Pong": "Pong", "LunarLander": "Lunar Lander",
          "Acrobot": "Acrobot", "CartPole": "CartPole"}


def _family(env_id: str) -> str:
    base = env_id.split("/")[-1].split("-")[0]
    return base


def load_results(runs: list[Path] | tuple[Path, ...]) -> list[dict[str, Any]]:
    """Every ``RUN/eval/*.json`` of the given runs (raises if a run has none)."""
    out: list[dict[str, Any]] = []
    for run in runs:
        run = Path(run)
        files = sorted((run / "eval").glob("*.json"))
        if not files:
            raise PPAError(f"run {run} has no stored results ({run / 'eval'}/*.json); run "
                           f"`ppa evaluate {run} --method M` first")
        for f in files:
            try:
                res = json.loads(f.read_text())
            except json.JSONDecodeError as e:
                raise PPAError(f"{f} is not valid JSON ({e})") from e
            if res.get("schema") != "ppa-eval":
                continue
            res["_file"] = str(f)
            out.append(res)
    if not out:
        raise PPAError("no ppa evaluate results among the given runs")
    return out


def _cell(res: dict[str, Any] | None, family: str, method: str, decimals: int) -> tuple[str, float | None]:
    if res is None:
        return ("N/A" if method == "viper" and family in PIXEL else "-"), None
    r = res["reward"]
    mark = ((" ‡" if filled_classes(res) else "") + (" §" if constant_returns(res) else "")
            + (" ¶" if method == "ppa" and not discovery_per_training(res) else "")
            + (" †" if _protocol(res) != FULL_PROTOCOL else ""))
    return f"{r['mean']:.{decimals}f} ± {r['se']:.{decimals}f}{mark}", float(r["mean"])


def discovery_per_training(res: dict[str, Any]) -> bool:
    """True when a PPA result's trainings each drew their own discovery seed (all distinct),
    so its ± includes discovery's variance (``ppa evaluate --discovery-seeds per-training``)."""
    seeds = [t.get("discovery_seed") for t in res.get("trainings", [])]
    return bool(seeds) and None not in seeds and len(set(seeds)) == len(seeds)


def _discovery_note(by: dict[tuple[str, str], dict[str, Any]], envs: list[str]) -> str:
    """The ¶ footnote: PPA cells whose trainings shared one discovery."""
    names = [PRETTY.get(_family(e), e) for e in envs
             if (e, "ppa") in by and not discovery_per_training(by[(e, "ppa")])]
    if not names:
        return ""
    return ("\n**¶ One discovery for every training**: these PPA cells trained every PW-Net on "
            "the one RUN/discovery (seed 0), so their ± leaves out the variance of discovery "
            "itself, while random and PW-Net* redraw per training; `ppa evaluate --method ppa` "
            "now gives training t discovery seed t: " + ", ".join(names) + ".\n")


def filled_classes(res: dict[str, Any]) -> list[str]:
    """Classes whose prototype a result's source could not give and the fill rule supplied."""
    names: set[str] = set()
    for t in res.get("trainings", []):
        names.update(t.get("filled_classes") or (t.get("info") or {}).get("filled_classes") or [])
    return sorted(names)


def constant_returns(res: dict[str, Any]) -> bool:
    """True when every episode of every training returned the same (``± 0`` is no variation)."""
    returns = {float(r) for t in res.get("trainings", []) for r in t.get("returns", [])}
    return len(returns) == 1 and sum(len(t.get("returns", [])) for t in res["trainings"]) > 1


def _constant_note(by: dict[tuple[str, str], dict[str, Any]], envs: list[str], methods: list[str],
                   known: dict[str, str]) -> str:
    """The § footnote: cells whose episodes all returned the same."""
    lines = []
    for e in envs:
        names = [known.get(m, m) for m in methods if (e, m) in by and constant_returns(by[(e, m)])]
        if names:
            ret = by[(e, next(m for m in methods if (e, m) in by and constant_returns(by[(e, m)])))]
            value = ret["trainings"][0]["returns"][0]
            lines.append(f"- {PRETTY.get(_family(e), e)}: {', '.join(names)} (every episode {value:g})")
    if not lines:
        return ""
    return ("\n**§ No variation**: every episode of every training returned the same, so "
            "± 0.00 says that the episodes did not differ, not that the mean is known to two "
            "decimals:\n\n" + "\n".join(lines) + "\n")


def _filled_note(by: dict[tuple[str, str], dict[str, Any]], envs: list[str], methods: list[str],
                 known: dict[str, str]) -> str:
    """The ‡ footnote: per env, which methods had classes filled and how many."""
    lines = []
    for e in envs:
        parts = []
        for m in methods:
            if (e, m) in by and filled_classes(by[(e, m)]):
                rule = (by[(e, m)].get("config") or {}).get("fill_missing", "heuristic")
                parts.append(f"{known.get(m, m)} ({len(filled_classes(by[(e, m)]))} classes, "
                             f"--fill-missing {rule})")
        if parts:
            lines.append(f"- {PRETTY.get(_family(e), e)}: " + "; ".join(parts))
    if not lines:
        return ""
    return ("\n**‡ Classes filled**: the source gave no prototype for these classes, so the fill "
            "rule supplied the heuristic's:\n\n" + "\n".join(lines) + "\n")


def build_tables(results: list[dict[str, Any]], decimals: int = 2,
                 rows: tuple[str, ...] = ()) -> tuple[str, str]:
    """``(markdown, csv)`` text for the given results (the latest per env and method wins)."""
    by: dict[tuple[str, str], dict[str, Any]] = {}
    for res in sorted(results, key=lambda r: r.get("created_utc", "")):
        by[(res["env_id"], res["method"])] = res
    envs = sorted({e for e, _ in by}, key=lambda e: (_family(e) not in TABLE1 + TABLE2,
                                                     (TABLE1 + TABLE2).index(_family(e))
                                                     if _family(e) in TABLE1 + TABLE2 else 99, e))
    known = dict(ROWS)
    methods = list(rows) if rows else [m for m, _ in ROWS if any(k[1] == m for k in by)]
    methods += [] if rows else sorted({m for _, m in by} - set(known))
    groups = [[e for e in envs if _family(e) in TABLE1], [e for e in envs if _family(e) not in TABLE1]]
    md = io.StringIO()
    for n_table, cols in enumerate(groups, start=1):
        if not cols:
            continue
        best = {}
        for e in cols:
            # the best of the full-protocol cells where a column has any: a mean over fewer
            # runs is not ranked against them
            cand = [(_cell(by.get((e, m)), _family(e), m, decimals)[1],
                     by.get((e, m)) is not None and _protocol(by[(e, m)]) == FULL_PROTOCOL)
                    for m in methods]
            full = [v for v, f in cand if v is not None and f]
            vals = full or [v for v, _ in cand if v is not None]
            best[e] = max(vals) if vals else None
        head = [f"{PRETTY.get(_family(e), e)} (Reward)" for e in cols]
        md.write(f"**Table {n_table}.** Reward (standard env return), mean ± SE over trainings.\n\n")
        md.write("| Method | " + " | ".join(head) + " |\n")
        md.write("|---|" + "---|" * len(cols) + "\n")
        for m in methods:
            cells = []
            for e in cols:
                text, val = _cell(by.get((e, m)), _family(e), m, decimals)
                cells.append(f"**{text}**" if val is not None and val == best[e] else text)
            md.write(f"| {known.get(m, m)} | " + " | ".join(cells) + " |\n")
        md.write("\n")
    md.write("**Fidelity** to the black box on held-out states (action agreement, discrete; "
             "action MSE, continuous), mean ± SE over trainings.\n\n")
    md.write("| Method | " + " | ".join(PRETTY.get(_family(e), e) for e in envs) + " |\n")
    md.write("|---|" + "---|" * len(envs) + "\n")
    for m in methods:
        cells = []
        for e in envs:
            f = by[(e, m)]["fidelity"] if (e, m) in by else None
            if f is None or f.get("mean") is None:
                cells.append("-")
            elif f["metric"] == "agreement":
                cells.append(f"{100 * f['mean']:.1f} ± {100 * f['se']:.1f} %")
            else:
                cells.append(f"{f['mean']:.3g} ± {f['se']:.2g}")
        md.write(f"| {known.get(m, m)} | " + " | ".join(cells) + " |\n")
    md.write(_protocol_note(by, envs, methods, known))
    md.write(_filled_note(by, envs, methods, known))
    md.write(_constant_note(by, envs, methods, known))
    md.write(_discovery_note(by, envs))
    buf = io.StringIO()
    w = csvsafe.writer(buf, lineterminator="\n")
    w.writerow(["env_id", "method", "label", "reward_mean", "reward_se", "trainings",
                "episodes_per_training", "fidelity_metric", "fidelity_mean", "fidelity_se", "seed",
                "episode_seed", "policy", "file"])
    for (e, m), res in sorted(by.items()):
        f = res["fidelity"]
        cfg = res.get("config", {})
        w.writerow([e, m, known.get(m, m), res["reward"]["mean"], res["reward"]["se"],
                    len(res["trainings"]), len(res["trainings"][0]["returns"]), f["metric"],
                    f["mean"], f["se"], cfg.get("seed"), cfg.get("episode_seed"), res.get("policy"),
                    res.get("_file")])
    return md.getvalue().rstrip() + "\n", buf.getvalue()


def _protocol(res: dict[str, Any]) -> tuple[int, int]:
    """``(trainings, episodes per training)`` of one stored result (its smallest training)."""
    return len(res["trainings"]), min(len(t["returns"]) for t in res["trainings"])


def _protocol_note(by: dict[tuple[str, str], dict[str, Any]], envs: list[str], methods: list[str],
                   known: dict[str, str]) -> str:
    """One line per env whose cells were measured with fewer than the paper's 5 x 30 runs."""
    lines = []
    for e in envs:
        groups: dict[tuple[int, int], list[str]] = {}
        for m in methods:
            if (e, m) in by and _protocol(by[(e, m)]) != FULL_PROTOCOL:
                groups.setdefault(_protocol(by[(e, m)]), []).append(known.get(m, m))
        if groups:
            n_done = sum((e, m) in by for m in methods)
            parts = [f"{t} × {k} ({'all methods' if len(names) == n_done else ', '.join(names)})"
                     for (t, k), names in sorted(groups.items(), reverse=True)]
            lines.append(f"- {PRETTY.get(_family(e), e)}: " + "; ".join(parts))
    if not lines:
        return ""
    head = (f"\n**† Fewer runs than {FULL_PROTOCOL[0]} trainings × {FULL_PROTOCOL[1]} episodes** "
            "(trainings × episodes per training; with 2 trainings an SE has one degree of "
            "freedom, so no sentence below draws an SE verdict from these cells):\n\n")
    return head + "\n".join(lines) + "\n"


def run_table(cfg: TableConfig) -> str:
    """``ppa table RUN...``: build the tables; write OUT.md / OUT.csv if asked; return the Markdown."""
    if not cfg.runs:
        raise PPAError("ppa table needs at least one run directory")
    unknown = [m for m in cfg.rows if m not in dict(ROWS)]
    if unknown:
        raise PPAError(f"unknown method(s) {unknown} in --rows; choose from {', '.join(dict(ROWS))}")
    md, text = build_tables(load_results(cfg.runs), cfg.decimals, tuple(cfg.rows))
    if cfg.out is not None:
        out = Path(cfg.out)
        atomic_write_text(out.with_suffix(".md"), md)
        atomic_write_text(out.with_suffix(".csv"), text)
    return md
