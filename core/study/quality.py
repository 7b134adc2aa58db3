"""Quality flags of the study's participants: speeders and straight-liners.

A **speeder** finished the study in under ``speeder_fraction`` of the median completion time
of those who finished (default one half). The completion time is the sum of the pages'
active seconds (``response_time_s``: time away or in a hidden tab not counted), so a
participant who left the tab open does not look slow, nor one who came back look fast. Half
the median is the usual cut of survey research (a page read at twice the typical speed is
not read): it scales with the study and needs no guess of a "reasonable" time per page. Where honest
participants take the shipped study's announced 10 minutes, the scripted runs of issue #28
(0:49–2:15: under a quarter of that) fall under it. Being relative, it cannot flag a sample in which (nearly) everyone rushes: the
median itself is then fast.

A **straight-liner** gave one value to at least ``straight_line_share`` of their safety
ratings (default 1.0: every one the same), judged only with ``min_pages`` ratings or more.

Both are columns of the export's participants file and of ``ppa study analyze``'s exclusion
(left out of the tests by default, counted).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, fields
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from core.errors import PPAError


@dataclass
class QualitySpec:
    """The thresholds of the quality flags: the ``[quality]`` table of the study config."""

    speeder_fraction: float = 0.5
    """A participant who finished in under this fraction of the median completion time (of
    the participants who finished) is flagged a speeder; 0: nobody."""
    straight_line_share: float = 1.0
    """A participant who gave one value to at least this share of their safety ratings is
    flagged a straight-liner (1.0: every rating the same); 0: nobody."""
    min_pages: int = 5
    """Straight-lining is judged only for participants with at least this many safety
    ratings."""

    @classmethod
    def from_dict(cls, table: Any, where: str = "study config") -> QualitySpec:
        """Validate the ``[quality]`` table: known keys, numbers in range."""
        if not isinstance(table, dict):
            raise PPAError(f"{where}: [quality] must be a table, found {type(table).__name__}")
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(table) - known)
        if unknown:
            raise PPAError(f"{where}: [quality] unknown keys {unknown}; known: {sorted(known)}")
        for key, value in table.items():
            if isinstance(value, bool) or not isinstance(value, (int, float)):
                raise PPAError(f"{where}: [quality] {key}: expected a number, found {value!r}")
        spec = cls(**{k: type(getattr(cls, k))(v) for k, v in table.items()})
        if not 0 <= spec.speeder_fraction < 1:
            raise PPAError(f"{where}: [quality] speeder_fraction: expected a number in [0, 1), "
                           f"found {spec.speeder_fraction!r}")
        if not 0 <= spec.straight_line_share <= 1:
            raise PPAError(f"{where}: [quality] straight_line_share: expected a number in "
                           f"[0, 1], found {spec.straight_line_share!r}")
        if spec.min_pages < 2:
            raise PPAError(f"{where}: [quality] min_pages: expected a whole number >= 2, "
                           f"found {spec.min_pages!r}")
        return spec

    @classmethod
    def from_toml(cls, path: str | Path) -> QualitySpec:
        """The ``[quality]`` table of a study config; defaults when it has none."""
        from core.study.config import read_toml

        return cls.from_dict(read_toml(Path(path)).get("quality", {}), str(path))


def recorded(export: str | Path) -> tuple[dict[str, Any], str] | None:
    """The ``[quality]`` thresholds an export was flagged with, and where they were read: the
    ``meta`` of the export's JSON or of the ``codebook.json`` beside its CSV, or a STUDY
    directory's config; ``None`` for an export that records none (older, or not ours)."""
    import json

    path = Path(export)
    if path.is_dir() and (path / "study.json").is_file():
        from core.study.studydir import CONFIG_FILE

        cfg = path / CONFIG_FILE
        return asdict(QualitySpec.from_toml(cfg) if cfg.is_file() else QualitySpec()), str(cfg)
    if path.is_dir():
        path = path / "responses.csv" if (path / "responses.csv").is_file() \
            else path / "export" / "responses.csv"
    where = path if path.suffix.lower() == ".json" else path.parent / "codebook.json"
    try:
        meta = json.loads(where.read_text(encoding="utf-8")).get("meta", {})
    except (OSError, ValueError, AttributeError):
        return None
    q = meta.get("quality") if isinstance(meta, dict) else None
    return (q, str(where)) if isinstance(q, dict) else None


def resolve(export: str | Path, given: dict[str, float | None]) -> QualitySpec:
    """The thresholds to analyse ``export`` with: those it records (one truth: the study
    config's ``[quality]``, written into every export), with ``given`` filling only what it
    does not record. A given value that disagrees with a recorded one is refused."""
    rec = recorded(export)
    table = dict(rec[0]) if rec else {}
    for key, value in given.items():
        if value is None:
            continue
        if key in table and not np.isclose(float(table[key]), float(value)):
            raise PPAError(f"--{key.replace('_', '-')} {value} disagrees with the {table[key]} the "
                           f"export was flagged with ({rec[1]}, from the study config's "
                           f"[quality]): leave it out, or change [quality] and export again")
        table[key] = value
    return QualitySpec.from_dict(table, rec[1] if rec else "ppa study analyze")


def quality_flags(pages: pd.DataFrame, spec: QualitySpec) -> pd.DataFrame:
    """Per participant: ``active_time_s``, ``identical_share``, ``speeder``,
    ``straight_liner``.

    ``pages``: one row per answered page or safety rating with the columns ``participant``,
    ``position`` (the page; rows of one page count its time once), ``response_time_s``,
    ``completed`` and ``safety`` (the safety rating; NaN on other rows).
    """
    per_page = pages.drop_duplicates(["participant", "position"])
    time = per_page.groupby("participant")["response_time_s"].sum()
    completed = pages.groupby("participant")["completed"].all()
    done = time[completed.reindex(time.index).to_numpy(bool)]
    median = float(done.median()) if len(done) else np.nan
    speeder = completed & (time < spec.speeder_fraction * median) if np.isfinite(median) \
        else completed & False
    safety = pages.dropna(subset=["safety"]).groupby("participant")["safety"]
    n = safety.size()
    share = safety.agg(lambda s: s.value_counts().iloc[0] / len(s))
    out = pd.DataFrame({"active_time_s": time.round(3)})
    out["identical_share"] = share.reindex(out.index)
    out["speeder"] = speeder.reindex(out.index).fillna(False).astype(bool)
    liner = (share >= spec.straight_line_share - 1e-9) & (n >= spec.min_pages) \
        & (spec.straight_line_share > 0)
    out["straight_liner"] = liner.reindex(out.index).fillna(False).astype(bool)
    out.attrs["median_active_time_s"] = median
    return out


def flags_of_table(table: pd.DataFrame, spec: QualitySpec) -> pd.DataFrame:
    """:func:`quality_flags` of an analysis table (:data:`core.study.answers.COLUMNS`)."""
    pages = table[["participant", "position", "response_time_s", "completed"]].copy()
    pages["safety"] = table["rating"].where(table["page_kind"] == "safety").astype(float)
    return quality_flags(pages, spec)


def flags_of_export(rows: list[dict[str, Any]], spec: QualitySpec) -> pd.DataFrame:
    """:func:`quality_flags` of the export's answer rows (:func:`core.study.export.tidy_rows`)."""
    if not rows:
        return quality_flags(pd.DataFrame(columns=["participant", "position",
                                                   "response_time_s", "completed", "safety"]),
                             spec)
    df = pd.DataFrame(rows)
    pages = df[["participant", "position", "response_time_s", "completed"]].copy()
    pages["safety"] = df["rating"].where(df["measure"] == "safety").astype(float)
    return quality_flags(pages, spec)
