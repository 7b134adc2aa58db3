"""``docs/results.md``, the whole of it, from the stored results in ``docs/runs``.

    python -m core.bench.results_doc [--runs docs/runs] [--template docs/results.md.j2]
                                     [--previous docs/previous] [--out docs/results.md]
                                     [--csv docs/results.csv] [--readme README.md]

The tables are :func:`core.bench.table.build_tables` of every ``docs/runs/<env>/eval/*.json``;
the commentary is a Jinja template (``docs/results.md.j2``) in which every number is an
expression over those results (and over ``docs/previous/``, the tables this protocol
replaced), so a re-run that changes a number changes the sentence that quotes it, and the
committed file is checked byte for byte against a fresh rendering by a test.

What the template sees (all read-only):

``tables``            the Markdown of ``ppa table`` over ``docs/runs``
``envs``              :class:`EnvResults` per env, in the tables' order (``E[slug]`` by folder)
``cell(slug, m)``     :class:`Cell` of method ``m`` (``None`` if not run)
``pm(c)``             ``"mean ± se"`` of a cell, 2 decimals (``pm(c, 0)`` for others)
``gap(a, b)``         ``100 (a - b) / |b|``: a's reward relative to b's, in percent
``z(a, b)``           ``(a - b) / sqrt(se_a² + se_b²)``: the difference in SEs of the difference
``verdict(a, b)``     words for ``z``: "equal", "within one SE", "1.8 SE below", ...
``prev(slug, m)``     the previous tables' :class:`Cell` (reward only) or ``None``
``prev_runs[slug]``   the previous datasets' class counts and prototype rows
``quality[slug]``     ``docs/quality/<env>.json`` (``ppa quality``), if present
``extra[slug][name]`` further stored results, ``docs/runs/<env>/<name>/*.json`` (e.g. ``nofill``)
``facts(slug)``       what changed since the previous tables (:func:`facts`)
``stable_goal``       the stable PPA against its goal, per env (:mod:`core.bench.stable_goal`)
``stable_design``     its vote design, ``"3 × 2"`` (:func:`core.pwnet.sources.ppa_stable.design`)
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from core.bench.stable_goal import GoalRow, goal_row, goal_summary, goal_table
from core.bench.table import (
    FULL_PROTOCOL,
    PRETTY,
    _family,
    build_tables,
    filled_classes,
    load_results,
)
from core.errors import PPAError
from core.io import atomic_write_text
from core.pwnet.sources.ppa_stable import design


@dataclass
class Cell:
    """One method on one env, as stored (``ppa evaluate``)."""

    method: str
    mean: float
    se: float
    trainings: int = 0
    episodes: int = 0
    fidelity: float | None = None
    fidelity_se: float | None = None
    metric: str | None = None
    filled: list[str] = field(default_factory=list)
    missing: list[str] = field(default_factory=list)
    returns: list[float] = field(default_factory=list)
    prototype_rows: list[list[int]] = field(default_factory=list)
    raw: dict[str, Any] = field(default_factory=dict, repr=False)

    @property
    def full(self) -> bool:
        """Measured with the paper's 5 trainings x 30 episodes."""
        return (self.trainings, self.episodes) == FULL_PROTOCOL

    @property
    def constant(self) -> bool:
        """Every episode of every training returned the same: ``± 0`` is no variation."""
        return len(self.returns) > 1 and len(set(self.returns)) == 1

    @property
    def runs(self) -> str:
        """``"5 × 30"``."""
        return f"{self.trainings} × {self.episodes}"


def _cell(res: dict[str, Any]) -> Cell:
    f = res.get("fidelity") or {}
    tr = res.get("trainings", [])
    missing = sorted({c for t in tr for c in (t.get("missing_classes") or [])})
    return Cell(res["method"], float(res["reward"]["mean"]), float(res["reward"]["se"]), len(tr),
                min((len(t["returns"]) for t in tr), default=0), f.get("mean"), f.get("se"),
                f.get("metric"), filled_classes(res), missing,
                [float(r) for t in tr for r in t["returns"]],
                [[int(p["index"]) for p in t.get("prototypes", [])] for t in tr], res)


@dataclass
class EnvResults:
    """Every stored result of one env folder of ``docs/runs``."""

    slug: str
    env_id: str
    cells: dict[str, Cell]
    manifest: dict[str, Any]
    discovery: dict[str, Any]

    @property
    def name(self) -> str:
        """The tables' name of the env (``Lunar Lander``)."""
        return PRETTY.get(_family(self.env_id), self.env_id)

    @property
    def discrete(self) -> bool:
        return (self.manifest.get("discretizer") or {}).get("kind") == "discrete"

    @property
    def class_counts(self) -> list[int]:
        return list(self.manifest.get("class_counts") or [])

    @property
    def seen_classes(self) -> int:
        return sum(1 for c in self.class_counts if c > 0)

    @property
    def n_classes(self) -> int:
        return len(self.class_counts)

    @property
    def reduced(self) -> list[Cell]:
        """Cells run with fewer than 5 trainings x 30 episodes."""
        return [c for c in self.cells.values() if not c.full]

    def m(self, method: str) -> Cell | None:
        return self.cells.get(method)


def _read_json(path: Path) -> dict[str, Any]:
    try:
        return json.loads(path.read_text())
    except (OSError, json.JSONDecodeError) as e:
        raise PPAError(f"{path}: cannot read ({e})") from e


def load_envs(runs: Path) -> list[EnvResults]:
    """The env folders of ``runs`` (each with ``eval/*.json``), in the tables' order."""
    folders = sorted(p for p in Path(runs).iterdir() if (p / "eval").is_dir())
    if not folders:
        raise PPAError(f"{runs}: no <env>/eval/*.json results (run docs/reproduce.sh ENV first)")
    out = []
    for d in folders:
        cells = {r["method"]: _cell(r) for r in load_results([d])}
        env_id = next(iter(cells.values())).raw["env_id"]
        man = _read_json(d / "dataset_manifest.json") if (d / "dataset_manifest.json").exists() else {}
        disc = (_read_json(d / "discovery" / "config.json")
                if (d / "discovery" / "config.json").exists() else {})
        out.append(EnvResults(d.name, env_id, cells, man, disc))
    order = ("CarRacing", "BipedalWalker", "HumanoidStandup", "Pong", "LunarLander", "Acrobot")
    return sorted(out, key=lambda e: (order.index(_family(e.env_id)) if _family(e.env_id) in order
                                      else 99, e.env_id))


def load_previous(folder: Path | None) -> tuple[dict[str, dict[str, Cell]], dict[str, Any]]:
    """The previous tables (``results-v1.csv``) as cells by slug, and ``runs-v1.json``."""
    cells: dict[str, dict[str, Cell]] = {}
    if folder is None or not Path(folder).is_dir():
        return cells, {}
    path = Path(folder) / "results-v1.csv"
    if path.exists():
        with path.open(newline="") as f:
            for row in csv.DictReader(f):
                slug = row["env_id"].replace("/", "-")
                cells.setdefault(slug, {})[row["method"]] = Cell(
                    row["method"], float(row["reward_mean"]), float(row["reward_se"]),
                    int(row["trainings"]), int(row["episodes_per_training"]),
                    float(row["fidelity_mean"]) if row["fidelity_mean"] else None,
                    float(row["fidelity_se"]) if row["fidelity_se"] else None,
                    row["fidelity_metric"])
    runs = Path(folder) / "runs-v1.json"
    return cells, (_read_json(runs) if runs.exists() else {})


def held_episodes(e: EnvResults) -> list[int]:
    """The held-out episodes of the split, as the stored prototype sets record it."""
    for c in e.cells.values():
        for t in c.raw.get("trainings", []):
            split = (t.get("prototype_set") or {}).get("split")
            if split:
                return list(split["held_episodes"])
    return []


def _projection(c: Cell) -> str | None:
    """The PW-Net projection a cell's trainings used (``identity`` for raw-z k-means)."""
    tr = c.raw.get("trainings") or [{}]
    return tr[0].get("projection")


def facts(e: EnvResults, prev_run: dict[str, Any] | None,
          prev_cells: dict[str, Cell]) -> dict[str, Any]:
    """What changed on ``e`` since the previous tables, as facts the template words.

    Keys: ``same_counts`` (class counts equal to the previous dataset's), ``counts_differ``
    (how many classes' counts differ), ``ppa_same`` (PPA grounds the same states),
    ``old_ppa_held`` (previous PPA prototypes in what are now held-out episodes, of
    ``old_ppa_n``), ``kmeans_was_heuristic`` / ``kmeans_is_heuristic`` (equal rewards and
    states), ``filled[m]`` / ``filled_before[m]`` (classes the rule supplied per method).
    """
    prev_run = prev_run or {}
    counts = prev_run.get("class_counts")
    same = counts == e.class_counts
    old_rows = [r for r in prev_run.get("ppa_rows", []) if r >= 0]
    old_eps = [ep for ep, r in zip(prev_run.get("ppa_episodes", []), prev_run.get("ppa_rows", []),
                                   strict=False) if r >= 0]
    ppa = e.m("ppa")
    now_rows = []
    if ppa is not None and ppa.raw.get("trainings"):
        ps = ppa.raw["trainings"][0].get("prototype_set") or {}
        now_rows = [r["index"] for r in ps.get("prototypes", []) if not r.get("filled")]
    held = set(held_episodes(e))
    heur, km = e.m("heuristic"), e.m("kmeans")
    ph, pk = prev_cells.get("heuristic"), prev_cells.get("kmeans")
    prev_eval = prev_run.get("eval", {})
    return {
        "same_counts": same,
        "counts_differ": (sum(a != b for a, b in zip(counts, e.class_counts, strict=False))
                          if counts else None),
        "ppa_same": sorted(old_rows) == sorted(now_rows),
        "old_ppa_n": len(old_rows),
        "old_ppa_held": sum(ep in held for ep in old_eps) if same else None,
        "kmeans_was_heuristic": bool(ph and pk and ph.mean == pk.mean and
                                     prev_eval.get("kmeans", {}).get("prototype_rows") ==
                                     prev_eval.get("heuristic", {}).get("prototype_rows")),
        "kmeans_is_heuristic": bool(heur and km and heur.mean == km.mean
                                    and heur.prototype_rows == km.prototype_rows
                                    and _projection(heur) == _projection(km)),
        "kmeans_projection": _projection(km) if km else None,
        "filled": {m: c.filled for m, c in e.cells.items()},
        "filled_before": {m: v.get("filled_classes", []) for m, v in prev_eval.items()},
    }


def gap(a: Cell | None, b: Cell | None) -> float:
    """``100 (a - b) / |b|``: a's reward relative to b's, in percent (nan if either is missing)."""
    if a is None or b is None or b.mean == 0:
        return math.nan
    return 100.0 * (a.mean - b.mean) / abs(b.mean)


def z(a: Cell | None, b: Cell | None) -> float:
    """``(a - b) / sqrt(se_a² + se_b²)`` (inf for a difference with zero SE, 0 for none)."""
    if a is None or b is None:
        return math.nan
    d = a.mean - b.mean
    s = math.hypot(a.se, b.se)
    if s == 0:
        return 0.0 if d == 0 else math.copysign(math.inf, d)
    return d / s


def verdict(a: Cell | None, b: Cell | None) -> str:
    """``"within one SE"``, ``"equal"`` or ``"2.3 SE below"`` / ``"above"`` (a against b).

    A cell not yet at the full protocol (5 x 30) gets no SE-based verdict: with 2 trainings
    an SE has one degree of freedom (``"2 trainings: no SE verdict yet"``)."""
    v = z(a, b)
    if math.isnan(v):
        return "not comparable"
    if not (a.full and b.full):
        t = min(a.trainings, b.trainings)
        return f"{t} training{'s' if t != 1 else ''}: no SE verdict yet"
    if v == 0 and a is not None and b is not None and a.mean == b.mean:
        return "equal"
    if abs(v) < 1:
        return "within one SE"
    side = "above" if v > 0 else "below"
    return f"far {side}" if math.isinf(v) else f"{abs(v):.1f} SE {side}"


def _full(env: Any, a: str, b: str) -> bool:
    """Both methods' cells of ``env`` measured at the full protocol."""
    ca, cb = env.m(a), env.m(b)
    return ca is not None and cb is not None and ca.full and cb.full


def pm(c: Cell | None, decimals: int = 2) -> str:
    """``"mean ± se"`` with thousands separators (``"-"`` for a missing cell)."""
    if c is None:
        return "-"
    return f"{c.mean:,.{decimals}f} ± {c.se:,.{decimals}f}"


def num(x: float | None, decimals: int = 2) -> str:
    """A number with thousands separators (``"-"`` for None/nan)."""
    if x is None or (isinstance(x, float) and math.isnan(x)):
        return "-"
    return f"{x:,.{decimals}f}"


def load_quality(quality: Path | None) -> dict[str, Any]:
    """``docs/quality/<slug>.json`` by slug (empty without the folder)."""
    if quality is None or not Path(quality).is_dir():
        return {}
    return {p.stem: _read_json(p) for p in sorted(Path(quality).glob("*.json"))}


def goal_rows(envs: list[EnvResults], qual: dict[str, Any]) -> list[GoalRow]:
    """The stable PPA against its goal, one row per env (:mod:`core.bench.stable_goal`)."""
    return [goal_row(e.name, qual.get(e.slug), e.m("ppa-stable"), e.m("blackbox"),
                     e.m("ppa").raw if e.m("ppa") else None) for e in envs]


def render(runs: Path, template: Path, previous: Path | None = None,
           quality: Path | None = None) -> str:
    """The document: ``template`` rendered over the results in ``runs``."""
    import jinja2

    envs = load_envs(runs)
    by = {e.slug: e for e in envs}
    prev_cells, prev_runs = load_previous(previous)
    qual = load_quality(quality)
    extra: dict[str, dict[str, dict[str, Cell]]] = {}
    for e in envs:
        for sub in sorted(p for p in (Path(runs) / e.slug).iterdir()
                          if p.is_dir() and p.name not in ("eval", "discovery")):
            found = [_read_json(f) for f in sorted(sub.glob("*.json"))]
            extra.setdefault(e.slug, {})[sub.name] = {r["method"]: _cell(r) for r in found
                                                      if r.get("schema") == "ppa-eval"}
    md, _ = build_tables(load_results([Path(runs) / e.slug for e in envs]))
    goal = goal_table(goal_rows(envs, qual))
    env = jinja2.Environment(loader=jinja2.FileSystemLoader(str(Path(template).parent)),
                             undefined=jinja2.StrictUndefined, keep_trailing_newline=True,
                             trim_blocks=True, lstrip_blocks=True, autoescape=False)
    env.filters.update(num=num, pm=pm)
    env.tests.update(above_bb=lambda s: _full(by[s], "ppa", "blackbox") and
                     z(by[s].m("ppa"), by[s].m("blackbox")) >= 1,
                     below_bb=lambda s: _full(by[s], "ppa", "blackbox") and
                     z(by[s].m("ppa"), by[s].m("blackbox")) <= -1,
                     full_pair=lambda s, a, b: _full(by[s], a, b))
    try:
        tpl = env.get_template(Path(template).name)
        return tpl.render(tables=md.rstrip("\n"), envs=envs, E=by,
                          cell=lambda s, m: by[s].m(m) if s in by else None, pm=pm, num=num,
                          gap=gap, z=z, verdict=verdict, abs=abs, len=len, sorted=sorted,
                          prev=lambda s, m: prev_cells.get(s, {}).get(m), prev_runs=prev_runs,
                          quality=qual, extra=extra, full=FULL_PROTOCOL, stable_goal=goal,
                          stable_design=design().replace("x", " × "),
                          facts=lambda s: facts(by[s], prev_runs.get(s), prev_cells.get(s, {})))
    except jinja2.TemplateError as e:
        where = f"{template}:{getattr(e, 'lineno', '?')}"
        raise PPAError(f"{where}: {type(e).__name__}: {e}") from e


README_BEGIN = "<!-- results-summary: generated by python -m core.bench.results_doc -->"
README_END = "<!-- /results-summary -->"


def readme_summary(runs: Path, quality: Path | None = None) -> str:
    """The README's one-paragraph summary of the tables, every number from ``runs`` (and the
    quality JSONs in ``quality``).

    Per env: PPA's reward relative to the black box's (``gap``), and where random prototypes
    fall more than one SE below PPA, judged only on envs whose two cells are at the full
    protocol (the others are named as not yet judged); with ``quality``, the stable PPA's
    count against its goal (:func:`core.bench.stable_goal.goal_summary`).
    """
    envs = load_envs(runs)
    parts = []
    for e in envs:
        p, b = e.m("ppa"), e.m("blackbox")
        if p is not None and b is not None:
            g = gap(p, b)
            parts.append(f"{e.name} {g:+.1f} %" + (" (no variation)" if p.constant and b.constant else ""))
    # an SE verdict only where both cells are at the full protocol (2 trainings: one d.o.f.)
    judged = [e for e in envs if e.m("random") is not None and e.m("ppa") is not None
              and e.m("random").full and e.m("ppa").full]
    short = [e.name for e in envs if e.m("random") is not None and e not in judged]
    lose = [e.name for e in judged if z(e.m("random"), e.m("ppa")) <= -1]
    keep = [e.name for e in judged if e.name not in lose]
    text = ("In short, PPA's reward against the black box's: " + ", ".join(parts) + ". "
            f"Random prototypes score within one SE of PPA or above it on {len(keep)} of the "
            f"{len(judged)} envs at {FULL_PROTOCOL[0]} × {FULL_PROTOCOL[1]}"
            + (f" and more than one SE below it on {', '.join(lose)}" if lose else "")
            + ": reward alone cannot tell good prototypes from random ones (docs/quality.md "
            "measures explanation quality)."
            + (" Not yet judged (fewer trainings, "
               f"marked † in the tables): {', '.join(short)}." if short else ""))
    if quality is not None:
        text += " " + goal_summary(goal_rows(envs, load_quality(quality)))
    return f"{README_BEGIN}\n{text}\n{README_END}"


def with_readme_summary(readme: str, summary: str) -> str:
    """``readme`` with its marked summary block replaced by ``summary``."""
    i, j = readme.find(README_BEGIN), readme.find(README_END)
    if i < 0 or j < i:
        raise PPAError(f"README has no {README_BEGIN!r} ... {README_END!r} block to fill")
    return readme[:i] + summary + readme[j + len(README_END):]


def main(argv: list[str] | None = None) -> int:
    """Render the template and write ``--out`` atomically."""
    ap = argparse.ArgumentParser(prog="python -m core.bench.results_doc",
                                 description="Generate docs/results.md from docs/runs.")
    ap.add_argument("--runs", type=Path, default=Path("docs/runs"), help="stored results, one folder per env")
    ap.add_argument("--template", type=Path, default=Path("docs/results.md.j2"), help="the commentary template")
    ap.add_argument("--previous", type=Path, default=Path("docs/previous"),
                    help="the tables this protocol replaced (results-v1.csv, runs-v1.json)")
    ap.add_argument("--quality", type=Path, default=Path("docs/quality"), help="ppa quality JSONs")
    ap.add_argument("--out", type=Path, default=Path("docs/results.md"), help="where to write")
    ap.add_argument("--csv", type=str, default="docs/results.csv",
                    help="the tables as long-format CSV (one row per env and method; '' skips it)")
    ap.add_argument("--readme", type=str, default="README.md",
                    help="README whose results-summary block is refreshed (--readme '' skips it)")
    args = ap.parse_args(argv)
    try:
        text = render(args.runs, args.template, args.previous, args.quality)
        csv_text = (build_tables(load_results([d for d in sorted(Path(args.runs).iterdir())
                                               if (d / "eval").is_dir()]))[1] if args.csv else None)
        readme = None
        if args.readme:
            readme = with_readme_summary(Path(args.readme).read_text(), readme_summary(args.runs, args.quality))
    except (PPAError, OSError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 1
    atomic_write_text(args.out, text)
    if csv_text is not None:
        atomic_write_text(Path(args.csv), csv_text)
    if readme is not None:
        atomic_write_text(Path(args.readme), readme)
    return 0


if __name__ == "__main__":
    sys.exit(main())
