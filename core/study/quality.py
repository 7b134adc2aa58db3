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

from dataclasses import dataclass, fields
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
