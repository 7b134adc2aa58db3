"""The analysis input: one long-format table of answers, read from any export, checked once.

One row per rated page (participant × page; a ``prototype_compare`` page, which shows a PPA and
a heuristic prototype side by side, gives one row per source), with the columns of
:data:`COLUMNS`:

============== ===========================================================================
``participant`` recruitment id (the unit of every test)
``group``       ``prototype`` (saw the prototype explanation) or ``blackbox`` (read that no
                explanation is available)
``scenario``    the page's item id (a scenario id on ``safety`` pages, a prototype id on
                ``prototype_compare`` pages)
``ood_kind``    ``none`` (in-distribution) or the kind of OOD change (``obstacle``,
                ``odd_road``, ...); empty on ``prototype_compare`` pages
``page_kind``   ``safety`` ("The car will drive safely in this situation.") or
                ``prototype_compare`` ("This prototype represents the action well.")
``rating``      1–5 (strongly disagree … strongly agree)
``confidence``  1–5 or empty ("I am confident in my answer."); the only optional column
``response_time_s`` seconds from the page shown to the page submitted
``source``      ``ppa`` or ``heuristic`` (the comparison set: PW-Net's heuristic prototypes, or a ``curated`` set) on ``prototype_compare`` pages
``action_class`` the car's action class on the page (``gas``, ``brake``, ``left``, ...)
``position``    0-based index of the page in that participant's order
``attention_passed`` ``True``/``False`` (empty: the participant never reached the check)
``completed``   ``True`` when the participant finished the study
``told_action`` what the participant's group was told about the car's action on the page
``ground_truth`` ``safe`` or ``fails`` on ``safety`` pages (what the car then did); optional:
                without it (an old export) the calibration analysis is not available
============== ===========================================================================

:func:`load_answers` reads that table from a CSV that has one row per page (``ppa study
simulate`` writes it), from ``ppa study export``'s files (one row per answer, with a ``question``
column, and the participants file beside it: :mod:`core.study.answers_export`), from a STUDY
directory's database (through the same export), and, only when the export's ``page_kind`` and
``question`` columns are absent, from what ``ppa study export`` wrote before (one row per
question: ``pid``, ``item``, ``kind``, ``condition``, ``question``, ``value``, ...:
:func:`from_tidy_rows`).
"""

from __future__ import annotations

import csv
import json
from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from core.errors import PPAError
from core.study.answers_export import from_export, is_export, roster_from_rows, roster_path

COLUMNS = ("participant", "group", "scenario", "ood_kind", "page_kind", "rating", "confidence",
           "response_time_s", "source", "action_class", "position", "attention_passed",
           "completed", "told_action", "ground_truth")
OPTIONAL = ("confidence", "ground_truth")
GROUND_TRUTHS = ("safe", "fails")
PAGE_KINDS = ("safety", "prototype_compare")
#: Pages an export may carry that the analysis skips (a prototype rated alone has no pair).
OTHER_PAGE_KINDS = ("attention", "practice", "prototype", "questions", "instructions")
SOURCES = ("ppa", "heuristic")
ID_KIND = "none"
#: Old export ``condition`` -> ``ood_kind``.
LEGACY_OOD = {"id": ID_KIND, "obstacles": "obstacle", "shapes": "odd_road"}
LEGACY_COLUMNS = ("pid", "group", "item", "kind", "question", "value")
_BOOLS: dict[str, bool | None] = {"true": True, "1": True, "yes": True, "false": False, "0": False,
                                  "no": False, "": None}


@dataclass
class Answers:
    """A checked answer table and where it came from.

    Attributes
    ----------
    table:
        One row per rated page, columns :data:`COLUMNS` (``rating`` int, ``confidence`` float
        with NaN when not asked, ``attention_passed`` True/False/None, ``completed`` bool).
    source:
        The file or directory read.
    format:
        ``long`` (the table itself), ``export`` / ``export-json`` (``ppa study export``'s CSV
        or JSON), ``study`` (a STUDY directory's database, through the export), ``legacy-csv``
        or ``legacy-json`` (an export written before the analysis' columns).
    notes:
        What the mapping had to assume (e.g. completion inferred).
    roster:
        One row per participant (index ``participant``; ``group``, ``completed``,
        ``withdrawn``, ``attention_passed``), also those with no analysed answer (from the
        export's participants file); ``None``: derived from ``table`` by :func:`exclude`.
    skipped:
        Pages read but in no comparison (``attention``, ``practice``, ...), by page kind.
    """

    table: pd.DataFrame
    source: str
    format: str
    notes: list[str] = field(default_factory=list)
    roster: pd.DataFrame | None = None
    skipped: dict[str, int] = field(default_factory=dict)


def _text(value: Any) -> str:
    """A cell as stripped text ('' for None and NaN)."""
    if value is None or (isinstance(value, float) and np.isnan(value)):
        return ""
    return str(value).strip()


def check_kinds(kinds: pd.Series, where: str) -> pd.Series:
    """``kinds`` (a ``page_kind`` column as text) if every value is known, else :class:`PPAError`
    naming the row (the index + 1)."""
    unknown = ~kinds.isin(PAGE_KINDS + OTHER_PAGE_KINDS)
    if unknown.any():
        i = int(np.flatnonzero(unknown.to_numpy())[0])
        raise PPAError(f"{where}: row {kinds.index[i] + 1}, column 'page_kind' holds "
                       f"{kinds.iloc[i]!r}; expected {' or '.join(PAGE_KINDS)} (or a page the "
                       f"analysis skips: {', '.join(OTHER_PAGE_KINDS)})")
    return kinds


def check_table(raw: pd.DataFrame, where: str) -> pd.DataFrame:
    """Validate a long-format table (all values as read) and return it typed.

    Rows of pages the analysis skips (:data:`OTHER_PAGE_KINDS`) are dropped first. Raises
    :class:`PPAError` naming ``where``, the column and, for a bad value, the row (1-based
    data row of the file, as a spreadsheet shows it after the header).
    """
    missing = [c for c in COLUMNS if c not in raw.columns and c not in OPTIONAL]
    if missing:
        raise PPAError(f"{where}: column {missing[0]!r} is missing; expected the columns "
                       f"{', '.join(COLUMNS)} (confidence may be absent)")
    if raw.empty:
        raise PPAError(f"{where}: no answers (the table has a header only)")
    kinds = check_kinds(raw["page_kind"].map(_text), where)
    raw = raw[kinds.isin(PAGE_KINDS).to_numpy()]
    orig = raw.index.to_numpy()  # row numbers of the file, for messages
    raw = raw.reset_index(drop=True)
    if raw.empty:
        raise PPAError(f"{where}: no safety or prototype_compare answers (only "
                       f"{', '.join(sorted(set(kinds)))} pages)")
    df = raw.loc[:, [c for c in COLUMNS if c in raw.columns]].copy()
    if "confidence" not in df.columns:
        df["confidence"] = np.nan
    if "ground_truth" not in df.columns:
        df["ground_truth"] = ""
    for col in ("participant", "group", "scenario", "ood_kind", "page_kind", "source",
                "action_class", "told_action", "ground_truth"):
        df[col] = df[col].map(_text).astype(object)

    def bad(i: int, col: str, value: Any, expected: str) -> PPAError:
        return PPAError(f"{where}: row {orig[i] + 1}, column {col!r} holds {value!r}; expected "
                        f"{expected}")

    def numbers(col: str, expected: str, whole: bool, allow_empty: bool) -> pd.Series:
        text = raw[col].map(_text) if col in raw.columns else pd.Series([""] * len(raw))
        empty = text.isin(["", "nan"]).to_numpy()
        vals = pd.to_numeric(text.where(~empty), errors="coerce").astype(float)
        wrong = (~empty & vals.isna().to_numpy()) | (empty & (not allow_empty))
        if whole:
            v = vals.to_numpy()
            wrong |= ~empty & ((v != np.round(v)) | (v < 1) | (v > 5))
        if wrong.any():
            k = int(np.flatnonzero(wrong)[0])
            raise bad(k, col, raw[col].iloc[k], expected)
        return vals

    df["rating"] = numbers("rating", "a whole number 1-5", True, False).astype(np.int64)
    df["confidence"] = numbers("confidence", "a whole number 1-5 or empty", True, True)
    for col in ("response_time_s", "position"):
        df[col] = numbers(col, "a number (or empty)", False, True)
    for col, allow_empty in (("attention_passed", True), ("completed", False)):
        flags = raw[col].map(lambda v: _BOOLS.get(_text(v).lower(), "?"))
        wrong = (flags == "?").to_numpy() | (flags.isna().to_numpy() & (not allow_empty))
        if wrong.any():
            k = int(np.flatnonzero(wrong)[0])
            raise bad(k, col, raw[col].iloc[k],
                      "True or False" + (" (or empty)" if allow_empty else ""))
        df[col] = flags.astype(object) if allow_empty else flags.astype(bool)
    for col, expected in (("participant", "a participant id"),
                          ("group", "a group name (prototype or blackbox)")):
        empty = (df[col] == "").to_numpy()
        if empty.any():
            k = int(np.flatnonzero(empty)[0])
            raise bad(k, col, "", expected)
    safety = (df["page_kind"] == "safety").to_numpy()
    for i in np.flatnonzero(safety & (df["ood_kind"] == "").to_numpy()):
        raise bad(int(i), "ood_kind", "", f"{ID_KIND!r} or an OOD kind on a safety page")
    for i in np.flatnonzero(safety & ~df["ground_truth"].isin((*GROUND_TRUTHS, "")).to_numpy()):
        raise bad(int(i), "ground_truth", df["ground_truth"].iloc[i],
                  " or ".join(GROUND_TRUTHS) + " (or empty) on a safety page")
    for i in np.flatnonzero(~safety & ~df["source"].isin(SOURCES).to_numpy()):
        raise bad(int(i), "source", df["source"].iloc[i],
                  " or ".join(SOURCES) + " on a prototype_compare page")
    groups = df.groupby("participant")["group"].nunique()
    if (groups > 1).any():
        p = groups.index[groups.to_numpy() > 1][0]
        raise PPAError(f"{where}: participant {p!r} appears in several groups; expected one")
    dup = df.duplicated(["participant", "page_kind", "scenario", "source"], keep=False)
    if dup.any():
        i = int(np.flatnonzero(dup.to_numpy())[0])
        raise PPAError(f"{where}: row {orig[i] + 1}: participant {df['participant'].iloc[i]!r} rated "
                       f"page {df['scenario'].iloc[i]!r} twice; expected one row per page "
                       "(per source on a prototype_compare page)")
    return df.reset_index(drop=True)


def from_tidy_rows(rows: Iterable[dict[str, Any]], finished: dict[str, bool] | None,
                   where: str) -> tuple[pd.DataFrame, list[str]]:
    """Map the old export's rows (one per question) onto :data:`COLUMNS`.

    Parameters
    ----------
    rows:
        Dicts with ``pid, group, item, kind, condition, question, value, position,
        response_time_s, prototype_class, attention_passed`` (:func:`core.study.export.
        tidy_rows`, or its CSV/JSON).
    finished:
        Participant -> finished the study; ``None`` infers it: a participant is complete
        when they answered every scenario page and the attention check that anyone answered.
    where:
        Named in errors.

    Returns
    -------
    The long table (values as strings/Python objects, for :func:`check_table`) and notes.
    Mapping: ``pid`` -> participant; ``kind`` scenario -> page_kind ``safety`` (rating =
    the ``safety`` answer, confidence = the ``confidence`` answer); ``kind`` prototype ->
    ``prototype_compare`` with source ``ppa`` (every prototype of these studies came from
    PPA), rating = the ``representative`` answer; ``condition`` id/obstacles/shapes ->
    ood_kind none/obstacle/odd_road; the attention page is not a row (it gives
    ``attention_passed``), nor is a page of any other kind (a practice page, or a comparison
    page, whose picture sources these rows do not say): such pages are counted in a note.
    """
    rows = list(rows)
    missing = [c for c in LEGACY_COLUMNS if rows and c not in rows[0]]
    if missing:
        raise PPAError(f"{where}: column {missing[0]!r} is missing; expected the columns "
                       f"{', '.join(COLUMNS)} (or an older export's {', '.join(LEGACY_COLUMNS)})")
    notes = []
    pages: dict[tuple[str, str], dict[str, Any]] = {}
    seen_items: dict[str, set[str]] = {}
    items_of_all: set[str] = set()
    skipped: dict[str, set[tuple[str, str]]] = {}
    for r in rows:
        pid, item, kind = str(r["pid"]), str(r["item"]), str(r["kind"])
        seen_items.setdefault(pid, set()).add(item)
        if kind in ("scenario", "attention"):
            items_of_all.add(item)
        if kind not in ("scenario", "prototype"):
            if kind != "attention":
                skipped.setdefault(kind, set()).add((pid, item))
            continue
        page = pages.setdefault((pid, item), {
            "participant": pid, "group": r["group"], "scenario": item,
            "ood_kind": LEGACY_OOD.get(str(r.get("condition", "")), str(r.get("condition", "")))
            if kind == "scenario" else "",
            "page_kind": "safety" if kind == "scenario" else "prototype_compare",
            "rating": "", "confidence": "", "response_time_s": r.get("response_time_s", ""),
            "source": "" if kind == "scenario" else "ppa",
            "action_class": r.get("prototype_class", "") if kind != "scenario" else "",
            "position": r.get("position", ""), "attention_passed": r.get("attention_passed", ""),
            "completed": "", "told_action": "",
            "ground_truth": r.get("ground_truth", "") if kind == "scenario" else ""})
        q = str(r["question"])
        if q in ("safety", "representative"):
            page["rating"] = r["value"]
        elif q == "confidence":
            page["confidence"] = r["value"]
    if skipped:
        notes.append("pages in no comparison left out: " + ", ".join(
            f"{len(v)} {k}" for k, v in sorted(skipped.items())))
    if finished is None:
        notes.append("completion inferred: a participant is complete when they answered every "
                     f"scenario page and the attention check ({len(items_of_all)} pages)")
        finished = {p: items_of_all <= s for p, s in seen_items.items()}
    out = []
    for page in pages.values():
        page["completed"] = bool(finished.get(page["participant"], False))
        out.append(page)
    if not out:
        raise PPAError(f"{where}: no rated pages (only attention checks or nothing stored)")
    return pd.DataFrame(out, columns=list(COLUMNS)), notes


def _read_csv(path: Path) -> list[dict[str, str]]:
    try:
        with path.open(newline="", encoding="utf-8") as f:
            reader = csv.DictReader(f)
            rows = list(reader)
            header = reader.fieldnames or []
    except UnicodeDecodeError as e:
        raise PPAError(f"{path} is not a UTF-8 CSV file: {e}") from e
    except csv.Error as e:
        raise PPAError(f"{path} is not a valid CSV file: {e}") from e
    if not header:
        raise PPAError(f"{path} is empty; expected a CSV with the columns {', '.join(COLUMNS)}")
    if not rows:
        _header_only(path, header)
    return rows


def _header_only(path: Path, header: list[str]) -> None:
    """Raise the error of a CSV with a header and no rows (a missing column first)."""
    missing = [c for c in COLUMNS if c not in header and c not in OPTIONAL]
    if missing and not set(LEGACY_COLUMNS) <= set(header):
        raise PPAError(f"{path}: column {missing[0]!r} is missing; expected the columns "
                       f"{', '.join(COLUMNS)} (confidence may be absent)")
    raise PPAError(f"{path}: no answers (the table has a header only)")


def load_answers(path: str | Path, db: str = "") -> Answers:
    """Read the answers at ``path``: a CSV/JSON export, a folder holding ``responses.csv``, or
    a STUDY directory (its database; ``db`` as for ``ppa study serve``).

    Raises :class:`PPAError` for a missing file, an unknown format, a missing column or a
    bad value, naming the file and what was expected.
    """
    path = Path(path)
    if path.is_dir():
        if (path / "study.json").is_file():
            return _load_study(path, db)
        for name in ("responses.csv", "export/responses.csv"):
            if (path / name).is_file():
                return load_answers(path / name)
        raise PPAError(f"{path} holds no answers: expected a STUDY directory (study.json), "
                       "an export CSV, or a folder with responses.csv")
    if not path.is_file():
        raise PPAError(f"no export {path}: the file does not exist (make one with `ppa study "
                       "export STUDY` or `ppa study simulate --out DIR`)")
    if path.suffix.lower() == ".json":
        try:
            doc = json.loads(path.read_text(encoding="utf-8"))
        except (json.JSONDecodeError, UnicodeDecodeError) as e:
            raise PPAError(f"{path} is not valid JSON: {e}") from e
        if not isinstance(doc, dict) or not isinstance(doc.get("responses"), list):
            raise PPAError(f"{path}: expected the JSON of `ppa study export` (an object with "
                           "'responses' and 'participants')")
        responses, parts = doc["responses"], doc.get("participants")
        if responses and isinstance(responses[0], dict) and is_export(responses[0]):
            roster = pd.DataFrame(parts, dtype=object) if isinstance(parts, list) else None
            return _from_rows(pd.DataFrame(responses, dtype=object), roster, str(path),
                              f"{path} ('participants')", "export-json")
        finished = {str(p["pid"]): p.get("finished") is not None
                    for p in parts or [] if isinstance(p, dict) and "pid" in p}
        raw, notes = from_tidy_rows(responses, finished or None, str(path))
        return Answers(check_table(raw, str(path)), str(path), "legacy-json", notes)
    rows = _read_csv(path)
    header = set(rows[0])
    if is_export(header):
        side = roster_path(path)
        roster = pd.DataFrame(_read_csv(side), dtype=object) if side.is_file() else None
        return _from_rows(pd.DataFrame(rows, dtype=object), roster, str(path), str(side),
                          "export")
    if {c for c in COLUMNS if c not in OPTIONAL} <= header or not set(LEGACY_COLUMNS) <= header:
        return _from_rows(pd.DataFrame(rows, dtype=object), None, str(path), "", "long")
    raw, notes = from_tidy_rows(rows, None, str(path))
    return Answers(check_table(raw, str(path)), str(path), "legacy-csv", notes)


def _from_rows(raw: pd.DataFrame, roster_raw: pd.DataFrame | None, where: str,
               roster_where: str, fmt: str) -> Answers:
    """Answers from a table with the analysis' columns: the export (one row per answer, with
    a ``question`` column; :func:`core.study.answers_export.from_export`) or one row per page."""
    if is_export(raw.columns):
        rows, roster, notes, skipped = from_export(raw, roster_raw, where, roster_where)
        return Answers(check_table(rows, where), where, fmt, notes, roster, skipped)
    missing = [c for c in COLUMNS if c not in raw.columns and c not in OPTIONAL]
    if missing or raw.empty:
        check_table(raw, where)  # its error
    roster = roster_from_rows(raw, where)
    gone = list(roster.index[roster["withdrawn"].to_numpy(bool)])
    notes = [f"{len(gone)} withdrawn participant(s) left out (always, exclusion or not)"] \
        if gone else []
    raw = raw[~raw["participant"].map(_text).isin(gone).to_numpy()]
    return Answers(check_table(raw, where), where, fmt, notes, roster)


def _load_study(study_dir: Path, db: str) -> Answers:
    from core.study.export import open_existing, participant_rows, tidy_rows
    from core.study.session import Study

    study = Study(study_dir, check_files=False)
    storage = open_existing(study_dir, db, "analyze")
    try:
        # withdrawn participants read too: always left out, and counted (erased ones are gone)
        rows = tidy_rows(study, storage, include_withdrawn=True)
        parts = participant_rows(study, storage, include_withdrawn=True, rows=rows)
    finally:
        storage.close()
    if not rows:
        raise PPAError(f"study {study_dir}: the database holds no answers yet")
    return _from_rows(pd.DataFrame(rows, dtype=object), pd.DataFrame(parts, dtype=object),
                      str(study_dir), f"{study_dir}'s participants", "study")


@dataclass
class Exclusion:
    """Who was left out and why (participants, not rows).

    Withdrawn participants are always left out (they asked for it) and have that reason only;
    of the others, the incomplete ones and those who failed the attention check are left out
    when ``applied``.
    """

    applied: bool
    n_total: int
    incomplete: list[str]
    failed_attention: list[str]
    withdrawn: list[str] = field(default_factory=list)
    analysed: int | None = None
    speeders: list[str] = field(default_factory=list)
    """Finished in under the speeder fraction of the median active time (:mod:`core.study.quality`)."""
    straight_liners: list[str] = field(default_factory=list)
    """Gave one value to (nearly) every safety rating."""
    quality: dict[str, Any] = field(default_factory=dict)
    """The flags' thresholds and the median active time they were judged against."""
    failed_comprehension: list[str] = field(default_factory=list)
    """Excluded by the check of the instructions (the study ended for them there)."""

    @property
    def excluded(self) -> list[str]:
        """Participants left out (withdrawn; incomplete, failed the attention check, speeders
        or straight-liners)."""
        dropped = set(self.withdrawn) | set(self.failed_comprehension)  # no answer to analyse
        if self.applied:
            dropped |= set(self.incomplete) | set(self.failed_attention) | set(self.speeders) \
                | set(self.straight_liners)
        return sorted(dropped)

    def reasons(self) -> dict[str, list[str]]:
        """Each excluded participant's reasons (``withdrawn``, ``incomplete``,
        ``failed_attention``, ``speeder``, ``straight_liner``)."""
        out: dict[str, list[str]] = {p: ["withdrawn"] for p in self.withdrawn}
        out.update({p: ["failed_comprehension"] for p in self.failed_comprehension})
        if self.applied:
            for why, ids in (("incomplete", self.incomplete),
                             ("failed_attention", self.failed_attention),
                             ("speeder", self.speeders), ("straight_liner", self.straight_liners)):
                for p in ids:
                    out.setdefault(p, []).append(why)
        return dict(sorted(out.items()))

    def as_dict(self) -> dict[str, Any]:
        """JSON form."""
        both = sorted(set(self.incomplete) & set(self.failed_attention))
        analysed = self.n_total - len(self.excluded) if self.analysed is None else self.analysed
        return {"applied": self.applied, "participants_in_export": self.n_total,
                "withdrawn": len(self.withdrawn),
                "incomplete": len(self.incomplete), "failed_attention": len(self.failed_attention),
                "both": len(both), "excluded": len(self.excluded), "analysed": analysed,
                "speeders": len(self.speeders), "straight_liners": len(self.straight_liners),
                "failed_comprehension": len(self.failed_comprehension),
                "excluded_ids": {"withdrawn": self.withdrawn, "incomplete": self.incomplete,
                                 "failed_attention": self.failed_attention,
                                 "speeders": self.speeders,
                                 "straight_liners": self.straight_liners,
                                 "failed_comprehension": self.failed_comprehension},
                "quality": self.quality, "reasons": self.reasons()}


def roster_of_table(table: pd.DataFrame) -> pd.DataFrame:
    """The participants of a checked table (:func:`check_table`): completed when every row
    says so, failed the attention check when any row says False; nobody withdrawn."""
    per = table.groupby("participant", sort=True)
    att = per["attention_passed"].agg(
        lambda s: False if any(v is False for v in s) else True if any(v is True for v in s)
        else None)
    return pd.DataFrame({"group": per["group"].first(), "completed": per["completed"].all(),
                         "withdrawn": False, "attention_passed": att.astype(object)})


def exclude(table: pd.DataFrame, apply: bool, where: str,
            roster: pd.DataFrame | None = None,
            quality: Any = None) -> tuple[pd.DataFrame, Exclusion]:
    """Drop withdrawn participants (always) and, when ``apply``, incomplete ones, those who
    failed the attention check, and the speeders and straight-liners of ``quality``
    (:class:`core.study.quality.QualitySpec`; default thresholds when ``None``), judged on
    the participants not withdrawn.

    ``roster`` (:attr:`Answers.roster`) says who is which, and counts participants without
    an analysed answer too; ``None`` reads it from ``table`` (:func:`roster_of_table`).
    Raises :class:`PPAError` when nobody is left.
    """
    if roster is None:
        roster = roster_of_table(table)
    gone = roster["withdrawn"].to_numpy(bool)
    active = roster[~gone]
    withdrawn = sorted(roster.index[gone])
    if "excluded" in active.columns:  # the check of the instructions: its own reason
        failed_check = sorted(active.index[(active["excluded"] == "comprehension").to_numpy()])
        active = active.drop(index=failed_check)
    else:
        failed_check = []
    incomplete = sorted(active.index[~active["completed"].to_numpy(bool)])
    failed = sorted(p for p, v in active["attention_passed"].items() if v is False)
    from dataclasses import asdict

    from core.study.quality import QualitySpec, flags_of_table

    quality = quality or QualitySpec()
    rows = table[~table["participant"].isin(withdrawn)]
    flags = flags_of_table(rows, quality)
    ex = Exclusion(apply, int(len(roster)), incomplete, failed, withdrawn,
                   speeders=sorted(flags.index[flags["speeder"].to_numpy(bool)]),
                   straight_liners=sorted(flags.index[flags["straight_liner"].to_numpy(bool)]),
                   failed_comprehension=failed_check,
                   quality={**asdict(quality), "median_active_time_s": None if np.isnan(
                       flags.attrs["median_active_time_s"]) else round(
                       flags.attrs["median_active_time_s"], 3)})
    kept = table[~table["participant"].isin(ex.excluded)].reset_index(drop=True)
    ex.analysed = int(kept["participant"].nunique())
    if kept.empty:
        w = f"{len(withdrawn)} withdrawn, " if withdrawn else ""
        raise PPAError(f"{where}: no participants left after exclusion ({ex.n_total} in the "
                       f"export: {w}{len(incomplete)} incomplete, {len(failed)} failed the "
                       "attention check); pass --no-exclude to analyse them anyway")
    return kept, ex
