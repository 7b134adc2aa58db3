"""``ppa study export``'s files mapped onto the analysis table (:mod:`core.study.answers`).

The export (:func:`core.study.export.tidy_rows`) has one row per *answer*, with the analysis'
columns beside its own, and a ``question`` column:

* ``page_kind`` ``safety``: two rows per page, ``question`` ``safety`` (the rating) and
  ``confidence``; ``confidence`` is filled on both, so only the ``safety`` row is kept;
* ``page_kind`` ``prototype_compare``: two rows per page, ``question`` ``rep_a`` and
  ``rep_b``, one per picture; ``scenario`` is that picture's prototype id (``p03``, ``h03``)
  and ``source`` ``ppa`` or ``heuristic``: both rows are kept, one per source;
* ``attention``, ``practice`` (and ``prototype``, a prototype rated alone in a study without
  heuristic prototypes): never an answer of either comparison; counted, then dropped.

Who finished, withdrew or failed the attention check comes from the participants file that
the export writes beside its CSV (``<name>_participants.csv``, one row per participant, also
those who consented and answered nothing) or the JSON's ``participants``; without one, from the
answers' ``completed``, ``withdrawn`` and ``attention_passed`` columns.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from core.errors import PPAError

QUESTIONS_OF = {"safety": ("safety", "confidence"), "prototype_compare": ("rep_a", "rep_b")}
"""The export's ``question`` values per analysed ``page_kind``."""
KEPT_QUESTION = {"safety": ("safety",), "prototype_compare": ("rep_a", "rep_b")}
ROSTER_COLUMNS = ("pid", "group", "completed", "withdrawn", "attention_passed")
"""Columns of the export's participants file that the analysis reads."""


def is_export(columns: Any) -> bool:
    """Whether a table with ``columns`` is the export (one row per answer), not one row per page."""
    return {"page_kind", "question"} <= set(columns)


def roster_path(csv_path: Path) -> Path:
    """The participants file the export writes beside ``csv_path``."""
    return csv_path.with_name(csv_path.stem + "_participants.csv")


def _text(value: Any) -> str:
    from core.study.answers import _text as text

    return text(value)


def flags(values: pd.Series, where: str, col: str, allow_empty: bool) -> pd.Series:
    """``True``/``False`` (``None`` for empty where ``allow_empty``) from a column as read.

    Raises :class:`PPAError` naming ``where``, the row (the index + 1, the file's data row)
    and the column for anything else.
    """
    from core.study.answers import _BOOLS

    out = values.map(lambda v: _BOOLS.get(_text(v).lower(), "?"))
    wrong = (out == "?").to_numpy() | (out.isna().to_numpy() & (not allow_empty))
    if wrong.any():
        k = int(np.flatnonzero(wrong)[0])
        raise PPAError(f"{where}: row {values.index[k] + 1}, column {col!r} holds "
                       f"{values.iloc[k]!r}; expected True or False"
                       + (" (or empty)" if allow_empty else ""))
    return out.astype(object)


def _roster(per_row: pd.DataFrame) -> pd.DataFrame:
    """One row per participant from per-row flags (``participant, group, completed,
    withdrawn, attention_passed``): completed when every row says so, withdrawn when any
    does, attention failed when any row says False, passed when one says True."""
    out = []
    for pid, rows in per_row.groupby("participant", sort=True):
        att = list(rows["attention_passed"])
        out.append({"participant": pid, "group": rows["group"].iloc[0],
                    "completed": all(v is True for v in rows["completed"]),
                    "withdrawn": any(v is True for v in rows["withdrawn"]),
                    "attention_passed": False if any(v is False for v in att)
                    else True if any(v is True for v in att) else None})
    return pd.DataFrame(out, columns=["participant", "group", "completed", "withdrawn",
                                      "attention_passed"]).set_index("participant")


def roster_from_rows(raw: pd.DataFrame, where: str) -> pd.DataFrame:
    """The participants of an answer table (every row, whatever its page)."""
    per = pd.DataFrame({"participant": raw["participant"].map(_text),
                        "group": raw["group"].map(_text),
                        "completed": flags(raw["completed"], where, "completed", False),
                        "attention_passed": flags(raw["attention_passed"], where,
                                                  "attention_passed", True)})
    per["withdrawn"] = flags(raw["withdrawn"], where, "withdrawn", True) \
        if "withdrawn" in raw.columns else pd.Series([False] * len(raw), index=raw.index,
                                                     dtype=object)
    return _roster(per)


def read_roster(raw: pd.DataFrame, where: str) -> pd.DataFrame:
    """The export's participants file (:data:`ROSTER_COLUMNS`), checked."""
    missing = [c for c in ROSTER_COLUMNS if c not in raw.columns]
    if missing:
        raise PPAError(f"{where}: column {missing[0]!r} is missing; expected the participants "
                       f"file of `ppa study export` (columns {', '.join(ROSTER_COLUMNS)})")
    pid = raw["pid"].map(_text)
    if (pid == "").any():
        k = int(np.flatnonzero((pid == "").to_numpy())[0])
        raise PPAError(f"{where}: row {raw.index[k] + 1}, column 'pid' holds ''; expected a "
                       "participant id")
    dup = pid.duplicated()
    if dup.any():
        k = int(np.flatnonzero(dup.to_numpy())[0])
        raise PPAError(f"{where}: row {raw.index[k] + 1}, column 'pid': participant "
                       f"{pid.iloc[k]!r} is listed twice; expected one row per participant")
    per = pd.DataFrame({"participant": pid, "group": raw["group"].map(_text),
                        "completed": flags(raw["completed"], where, "completed", False),
                        "withdrawn": flags(raw["withdrawn"], where, "withdrawn", False),
                        "attention_passed": flags(raw["attention_passed"], where,
                                                  "attention_passed", True)})
    roster = _roster(per)
    if "excluded" in raw.columns:  # why the study ended early (e.g. comprehension)
        roster["excluded"] = pd.Series(raw["excluded"].map(_text).to_numpy(),
                                       index=pid.to_numpy()).reindex(roster.index)
    return roster


def from_export(raw: pd.DataFrame, roster_raw: pd.DataFrame | None, where: str,
                roster_where: str) -> tuple[pd.DataFrame, pd.DataFrame, list[str],
                                            dict[str, int]]:
    """The export's rows (values as read; the index numbers the file's rows from 0) as the
    analysis' rows, for :func:`core.study.answers.check_table`.

    Returns the rows kept (one per ``safety`` page, one per source of a ``prototype_compare``
    page; withdrawn participants' never), the roster (``roster_raw``: the participants file,
    or ``None`` to read the answers' columns), notes and the pages dropped, by kind.
    """
    from core.study.answers import COLUMNS, OPTIONAL, check_kinds

    missing = [c for c in (*COLUMNS, "question") if c not in raw.columns and c not in OPTIONAL]
    if missing:
        raise PPAError(f"{where}: column {missing[0]!r} is missing; expected the columns of "
                       f"`ppa study export` ({', '.join(COLUMNS)}, question)")
    if raw.empty:
        raise PPAError(f"{where}: no answers (the table has a header only)")
    kinds = check_kinds(raw["page_kind"].map(_text), where)
    question = raw["question"].map(_text)
    for kind, allowed in QUESTIONS_OF.items():
        bad = ((kinds == kind) & ~question.isin(allowed)).to_numpy()
        if bad.any():
            k = int(np.flatnonzero(bad)[0])
            raise PPAError(f"{where}: row {raw.index[k] + 1}, column 'question' holds "
                           f"{raw['question'].iloc[k]!r}; expected {' or '.join(allowed)} on "
                           f"a {kind} page")
    pid = raw["participant"].map(_text)
    analysed = kinds.isin(list(QUESTIONS_OF))
    pages = pd.DataFrame({"participant": pid, "kind": kinds,
                          "page": raw["scenario"].map(_text)})[~analysed.to_numpy()]
    skipped = {k: int(n) for k, n in pages.drop_duplicates().groupby("kind").size().items()}
    notes = []
    if skipped:
        notes.append("pages in no comparison left out: " + ", ".join(
            f"{n} {k}" for k, n in sorted(skipped.items())))
    if roster_raw is None:
        roster = roster_from_rows(raw, where)
        notes.append(f"no participants file {roster_where}: completion, withdrawal and "
                     "attention read from the answers (participants who answered nothing are "
                     "not counted)")
    else:
        roster = read_roster(roster_raw, roster_where)
        groups = raw["group"].map(_text)
        for p, g in zip(pid, groups):
            if p not in roster.index:
                raise PPAError(f"{where}: participant {p!r} is not in {roster_where} (column "
                               "'pid'); expected the participants file of the same export")
            if roster.at[p, "group"] != g:
                raise PPAError(f"{where}: participant {p!r} is in group {g!r}, but "
                               f"{roster_where} (column 'group') says "
                               f"{roster.at[p, 'group']!r}")
    gone = set(roster.index[roster["withdrawn"].to_numpy(bool)])
    if gone:
        notes.insert(0, f"{len(gone)} withdrawn participant(s) left out (always, exclusion or "
                        "not)")
    keep = np.zeros(len(raw), bool)
    for kind, qs in KEPT_QUESTION.items():
        keep |= ((kinds == kind) & question.isin(qs)).to_numpy()
    if "measure" in raw.columns:  # the export since #28: each row says what rating holds
        measure = raw["measure"].map(_text)
        wrong = keep & ~measure.isin(("safety", "prototype")).to_numpy()
        if wrong.any():
            k = int(np.flatnonzero(wrong)[0])
            raise PPAError(f"{where}: row {raw.index[k] + 1}, column 'measure' holds "
                           f"{raw['measure'].iloc[k]!r}; expected safety or prototype for a "
                           f"{question.iloc[k]} answer")
    keep &= ~pid.isin(gone).to_numpy()
    rows = raw[keep].copy()
    kept_pid = pid[keep]
    rows["completed"] = kept_pid.map(roster["completed"]).astype(object)
    rows["attention_passed"] = kept_pid.map(roster["attention_passed"]).astype(object)
    if rows.empty:
        raise PPAError(f"{where}: no safety or prototype_compare answers"
                       + (f" of a participant who did not withdraw ({len(gone)} withdrew)"
                          if gone else f" (only {', '.join(sorted(skipped))} pages)"))
    return rows, roster, notes, skipped
