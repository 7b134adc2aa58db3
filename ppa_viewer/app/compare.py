"""The Compare tab: the run's prototype sets side by side, with their stored numbers.

Numbers come from the files the benchmark commands write, never recomputed here:

* ``RUN/eval/<source>.json`` (``ppa evaluate RUN --method <source>``, schema ``ppa-eval``):
  ``reward.mean`` ± ``reward.se`` (the SE over trainings) and ``fidelity.mean`` ±
  ``fidelity.se`` (agreement with the black box on held-out states);
* ``RUN/eval/quality.json`` (``ppa quality RUN``, schema ``ppa-quality``): per source
  ``agreement`` (prototype-only), ``coverage.mean``, ``stability.overlap`` and
  ``stability.z_distance``, and (schema 2) ``random_percentile.agreement`` and ``.coverage``:
  where the value falls among the random draws (0.5 typical random, 1 above every draw).

A number that is not stored names the command that produces it. Below the table: which
states the sets share, and sets that are the very same states (merged into one entry) with
the reason they coincide.
"""

from __future__ import annotations

import asyncio
import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import viser

from ppa_viewer.app.data import PrototypeSet, RunData

#: The measures shown, in row order: key -> row title.
MEASURES = {"reward": "reward ± SE", "fidelity": "fidelity ± SE",
            "agreement": "agreement (random pct)", "coverage": "coverage (random pct)",
            "stability": "stability: overlap / z-dist"}


def _read(path: Path) -> tuple[dict[str, Any] | None, str | None]:
    """A JSON document, or ``(None, why)`` when it is missing or unreadable."""
    if not path.exists():
        return None, None
    try:
        doc = json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as e:
        return None, f"{path} is unreadable ({e})"
    if not isinstance(doc, dict):
        return None, f"{path}: expected a JSON object, found {type(doc).__name__}"
    return doc, None


@dataclass
class SourceNumbers:
    """The stored numbers of one source (``None``: not stored) and where they came from."""

    source: str
    set_name: str
    reward: tuple[float, float] | None = None  # (mean, se)
    fidelity: tuple[float, float] | None = None  # (mean, se), fractions
    agreement: float | None = None
    agreement_pct: float | None = None  # among the random draws
    coverage: float | None = None
    coverage_pct: float | None = None  # among the random draws
    stability: tuple[float, float] | None = None  # (overlap, z_distance)
    missing: list[str] = field(default_factory=list)  # "what: command"


def _pair(d: Any, a: str = "mean", b: str = "se") -> tuple[float, float] | None:
    if not isinstance(d, dict) or not isinstance(d.get(a), int | float):
        return None
    return float(d[a]), float(d.get(b) or 0.0)


def source_numbers(run_dir: Path, source: str, set_name: str,
                   quality: dict[str, Any] | None) -> SourceNumbers:
    """What ``RUN/eval/<source>.json`` and the quality document store for ``source``."""
    out = SourceNumbers(source, set_name)
    ev, bad = _read(run_dir / "eval" / f"{source}.json")
    if ev is not None:
        out.reward, out.fidelity = _pair(ev.get("reward")), _pair(ev.get("fidelity"))
    if out.reward is None:
        out.missing.append(bad or f"reward and fidelity of {source}: "
                                  f"`ppa evaluate {run_dir} --method {source}`")
    q = ((quality or {}).get("sources") or {}).get(source)
    if isinstance(q, dict):
        out.agreement = q.get("agreement")
        out.agreement_pct = (q.get("random_percentile") or {}).get("agreement")
        out.coverage = (q.get("coverage") or {}).get("mean")
        out.coverage_pct = (q.get("random_percentile") or {}).get("coverage")
        st = q.get("stability")
        out.stability = _pair(st, "overlap", "z_distance") if st else None
    elif quality is not None:
        out.missing.append(f"quality of {source}: `ppa quality {run_dir} --sources {source}`")
    return out


def compare_numbers(data: RunData) -> tuple[list[SourceNumbers], list[str]]:
    """The numbers of every source the viewer offers, in the dropdown's order, and notes
    (a missing or unreadable quality document)."""
    quality, bad = _read(data.run_dir / "eval" / "quality.json")
    notes = [bad] if bad else []
    if quality is None and not bad:
        notes.append(f"agreement, coverage and stability: `ppa quality {data.run_dir}`")
    rows = [source_numbers(data.run_dir, src, p.name, quality)
            for p in data.prototype_sets.values() for src in (p.source, *p.also)]
    return rows, notes


def _with_pct(v: float | None, pct: float | None) -> str:
    if v is None:
        return "not stored"
    return f"{v:.3f}" + ("" if pct is None else f" ({pct:.2f})")


def cell(n: SourceNumbers, measure: str) -> str:
    """One table cell, as the Compare tab shows it ("not stored" where it is missing)."""
    if measure == "reward":
        return "not stored" if n.reward is None else f"{n.reward[0]:.2f} ± {n.reward[1]:.2f}"
    if measure == "fidelity":
        return ("not stored" if n.fidelity is None else
                f"{100 * n.fidelity[0]:.1f} ± {100 * n.fidelity[1]:.1f} %")
    if measure == "agreement":
        return _with_pct(n.agreement, n.agreement_pct)
    if measure == "coverage":
        return _with_pct(n.coverage, n.coverage_pct)
    if measure == "stability":
        return "not stored" if n.stability is None else f"{n.stability[0]:.2f} / {n.stability[1]:.3f}"
    raise KeyError(f"unknown measure {measure!r}; expected one of {', '.join(MEASURES)}")


def why_same(p: PrototypeSet, discrete: bool, k: int | None) -> str:
    """Why the sources of a merged set ground the very same states."""
    names = {p.source, *p.also}
    if names == {"heuristic", "kmeans"} and discrete and k in (1, None):
        return ("on discrete actions with one prototype per class both take the class mean of "
                "z (k-means with one centre is the mean) and ground it at the nearest training "
                "state, which here is of the class itself: the same rows (their PW-Nets still "
                "differ: k-means compares in raw z, with no learned projection)")
    return "they select the same (class, row) pairs on this run"


def run_k(run_dir: Path) -> int | None:
    """The run's recorded K (``None``: not recorded, or unreadable)."""
    from core.errors import PPAError
    from core.rundir import RunDir

    try:
        rec = RunDir(run_dir).recorded()
    except PPAError:
        return None
    return None if rec is None else int(rec.prototypes_per_class)


def shared_lines(data: RunData) -> list[str]:
    """Markdown lines: merged (identical) sets with why, then the states pairs of sets share."""
    ds = data.ds
    discrete = ds.discretizer.kind != "box"
    sets = list(data.prototype_sets.values())
    k = run_k(data.run_dir)
    out = [f"- **{' and '.join((p.source, *p.also))} are the very same states**: "
           f"{why_same(p, discrete, k)}." for p in sets if p.also]
    for a, p in enumerate(sets):
        for q in sets[a + 1:]:
            both = sorted(set(p.index[p.valid].tolist()) & set(q.index[q.valid].tolist()))
            if both:
                what = ", ".join(f"{ds.class_names[int(ds.labels[i])]} state {i}" for i in both)
                out.append(f"- {p.name} and {q.name} share {len(both)} of "
                           f"{min(len(p), len(q))} states: {what}.")
            else:
                out.append(f"- {p.name} and {q.name} share no state.")
    return out


def compare_markdown(data: RunData) -> str:
    """The Compare tab's text: sources as columns, the stored measures as rows, then the
    shared states and what is not stored yet (with the command that stores it)."""
    if not data.prototype_sets:
        return f"_No prototype sets yet: run `ppa discover {data.run_dir}` or `ppa pwnet`._"
    rows, notes = compare_numbers(data)
    head = "| | " + " | ".join(f"**{n.source}**" for n in rows) + " |"
    lines = [head, "|---|" + "---|" * len(rows)]
    for m, title in MEASURES.items():
        lines.append(f"| {title} | " + " | ".join(cell(n, m) for n in rows) + " |")
    lines += ["", "_reward: standard env return over the evaluation's trainings; fidelity and "
              "agreement on held-out states; in brackets the agreement's percentile among random "
              "sets._", "", "**Shared states**", "", *shared_lines(data)]
    missing = [m for n in rows for m in n.missing] + notes
    if missing:
        lines += ["", "**Not stored yet**", "", *[f"- {m}" for m in missing]]
    return "\n".join(lines)


class CompareTab:
    """The Compare tab of one client: the table, and a button that reads the files again
    (``ppa evaluate`` / ``ppa quality`` run while the viewer is open)."""

    def __init__(self, gui: viser.GuiApi, data: RunData) -> None:
        self.data = data
        self.gui_table = gui.add_markdown(compare_markdown(data))
        self.gui_reload = gui.add_button("Read the stored numbers again", icon=viser.Icon.REFRESH)
        self.gui_reload.on_click(self._on_reload)

    def refresh(self) -> None:
        """Rebuild the table from the stored files (blocking: call off the event loop)."""
        self.gui_table.content = compare_markdown(self.data)

    async def _on_reload(self, _: viser.GuiEvent) -> None:
        loop = asyncio.get_running_loop()
        self.gui_table.content = await loop.run_in_executor(None, compare_markdown, self.data)
