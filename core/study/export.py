"""``ppa study export``: every stored answer as tidy data.

The export has one row per participant × page × question, with the group, the page's
position in that participant's order, the scenario's condition and ground truth, the
timestamps (page first shown, rating last chosen, page submitted), the response time and the
analysis' columns (:data:`COLUMNS`), and one row per participant in a file beside it
(:data:`PARTICIPANT_COLUMNS`). ``ppa study analyze`` (:mod:`core.study.analysis`) reads both
(:mod:`core.study.answers_export`).
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from core import csvsafe
from core.errors import PPAError
from core.io import atomic_write_bytes
from core.study.codebook import study_meta, write_codebook
from core.study.config import StudyExportConfig, db_url
from core.study.session import GROUPS, Study
from core.study.storage import Storage
from core.study.studydir import PAGE_KIND

COLUMNS = ("pid", "group", "item", "kind", "condition", "ground_truth", "question", "value",
           "position", "shown_at", "answered_at", "submitted_at", "response_time_s",
           "prototype_class", "attention_passed",
           # the analysis' names (one per answer; core.study.answers reads them)
           "participant", "scenario", "ood_kind", "page_kind", "rating", "confidence",
           "source", "action_class", "shown_as", "told_action", "completed", "withdrawn",
           "wall_time_s", "measure", "prolific_pid", "study_id", "session_id", "replays")
"""Export columns, one row per answer. ``response_time_s`` is the page's *active* time
(:func:`core.study.session.active_seconds`: time away after a reload or a resume, or while
the tab was hidden, is not counted); ``wall_time_s`` is first shown to submitted. ``page_kind``: ``safety`` (a situation's
ratings, ID or OOD), ``prototype_compare`` (the paper's second comparison), ``attention``,
``practice`` (and ``prototype``: a PPA prototype rated alone, in a study without heuristic
prototypes; in no comparison). ``source`` (``ppa``/``heuristic``) and ``shown_as`` (``A``/``B``) say which
prototype a comparison answer rated; ``told_action`` what the participant's group was told
about the car's action on that page. ``measure`` says what the row's ``rating`` is
(:data:`core.study.codebook.MEASURES`): a clip page has a ``safety`` and a ``confidence``
row. Every column is described in the codebook written beside the export."""
OOD_KIND = {"id": "none", "obstacles": "obstacle", "shapes": "odd_road"}
QUESTION_COLUMNS = ("pid", "item", "question", "value", "position", "shown_at", "submitted_at")
"""Columns of the optional answers' file (``<name>_questions.csv``)."""
PARTICIPANT_COLUMNS = ("pid", "group", "seed", "created", "consented", "finished",
                       "duration_s", "last_activity", "withdrawn", "withdrawn_at",
                       "completion_code", "attention_passed", "completed", "prolific_pid",
                       "study_id", "session_id", "consent_version", "replays", "active_time_s",
                       "speeder", "straight_liner", "excluded", "comprehension_wrong_tries")
PANEL_COLUMNS = {"prolific_pid": "pid", "study_id": "study", "session_id": "session"}
"""Export column -> the key of the panel's ids stored with the participant."""


def panel_ids(panel: str) -> dict[str, str]:
    """The export's panel columns from a participant's stored ``panel`` (JSON text or '')."""
    try:
        ids = json.loads(panel) if panel else {}
    except ValueError:
        ids = {}
    if not isinstance(ids, dict):
        ids = {}
    return {col: str(ids.get(key, "")) for col, key in PANEL_COLUMNS.items()}


def _active_times(storage: Storage) -> tuple[dict[tuple[str, str], float],
                                             dict[tuple[str, str], int]]:
    """Per ``(pid, item)``: the page's active seconds and how often its clip was replayed."""
    from core.study.session import active_seconds

    per: dict[tuple[str, str], list[tuple[float, str]]] = {}
    replays: dict[tuple[str, str], int] = {}
    for pid, t, kind, item, _q, _v in storage.events():
        if item:
            per.setdefault((pid, item), []).append((t, kind))
            if kind == "replay":
                replays[(pid, item)] = replays.get((pid, item), 0) + 1
    return {k: active_seconds(v) for k, v in per.items()}, replays


def _kept(storage: Storage, include_withdrawn: bool) -> set[str]:
    """The participants an export holds: all, or (default) those not withdrawn."""
    status = storage.statuses()
    return {p.pid for p in storage.participants()
            if include_withdrawn or status.get(p.pid, {}).get("withdrawn") is None}


def _attention(study: Study, responses: list[dict[str, Any]]) -> dict[str, bool]:
    attention: dict[str, bool] = {}
    for r in responses:
        if r["item"] == "attention":
            ok = r["value"] == study.attention_value
            attention[r["pid"]] = attention.get(r["pid"], True) and ok
    return attention


def tidy_rows(study: Study, storage: Storage,
              include_withdrawn: bool = False) -> list[dict[str, Any]]:
    """Every stored answer, joined with what the page was (:data:`COLUMNS`); withdrawn
    participants' only with ``include_withdrawn``."""
    scen = {s["id"]: s for s in study.scenarios}
    protos = {p["id"]: p for p in study.prototypes}
    parts = {p.pid: p for p in storage.participants()}
    items = {pid: {it.id: it for it in study.sequence(p.group, p.seed)}
             for pid, p in parts.items()}
    status = storage.statuses()
    kept = _kept(storage, include_withdrawn)
    responses = [r for r in storage.responses() if r["pid"] in kept]
    attention = _attention(study, responses)
    active, replays = _active_times(storage)
    pages: dict[tuple[str, str], dict[str, int]] = {}
    for r in responses:
        pages.setdefault((r["pid"], r["item"]), {})[r["question"]] = r["value"]
    flow = study.flow
    rows = []
    for r in responses:
        pid, item, q = r["pid"], r["item"], r["question"]
        part = parts[pid]
        it = items[pid].get(item)
        source = shown_as = action = told = ood = ""
        if item in scen:
            kind, cond, gt = "scenario", scen[item]["condition"], scen[item]["ground_truth"]
            action = scen[item].get("action_name", "")
            told = flow.told_action(part.group, action)
            ood = OOD_KIND.get(cond, cond)
        elif item == "attention":
            kind, cond, gt = "attention", "", ""
        elif it is not None and it.kind in ("compare", "practice"):
            kind, cond, gt = it.kind, "", ""
            if it.kind == "compare":
                pic = it.data["pictures"][0 if q == "rep_a" else 1]
                source, shown_as, action = pic["source"], "A" if q == "rep_a" else "B", \
                    it.data["class_name"]
        else:
            kind, cond, gt = "prototype", "", ""
            source = "ppa"
            action = protos[item]["class_name"] if item in protos else ""
        page_kind = PAGE_KIND[kind]
        measure = q if kind == "scenario" else "prototype" if kind in ("compare", "prototype") \
            else kind
        rows.append({
            "pid": pid, "group": part.group, "item": item, "kind": kind,
            "condition": cond, "ground_truth": gt, "question": q,
            "value": r["value"], "position": r["position"], "shown_at": r["shown_at"],
            "answered_at": r["answered_at"], "submitted_at": r["submitted_at"],
            "response_time_s": round(active.get((pid, item), r["submitted_at"] - r["shown_at"]),
                                     3),
            "prototype_class": protos[item]["class_name"] if item in protos else action
            if kind == "compare" else "",
            "attention_passed": attention.get(pid, ""),
            "participant": pid,
            "scenario": pic["id"] if kind == "compare" else item,
            "ood_kind": ood, "page_kind": page_kind, "rating": r["value"],
            "confidence": pages[(pid, item)].get("confidence", "") if kind == "scenario" else "",
            "source": source, "action_class": action, "shown_as": shown_as, "told_action": told,
            "completed": part.finished is not None,
            "withdrawn": status.get(pid, {}).get("withdrawn") is not None,
            "wall_time_s": round(r["submitted_at"] - r["shown_at"], 3),
            "measure": measure,
            **panel_ids(part.panel),
            "replays": replays.get((pid, item), 0),
        })
    return rows


def participant_rows(study: Study, storage: Storage, include_withdrawn: bool = False,
                     rows: list[dict[str, Any]] | None = None) -> list[dict[str, Any]]:
    """One row per participant (:data:`PARTICIPANT_COLUMNS`): consent and finish times,
    duration, last activity, withdrawal, completion code, attention result, the consent
    text's version, replays, and the quality flags (:mod:`core.study.quality`, thresholds
    from the study config's ``[quality]``) of their answer ``rows`` (default: :func:`tidy_rows`)."""
    from core.study.quality import flags_of_export

    status = storage.statuses()
    last = storage.last_activity()
    kept = _kept(storage, include_withdrawn)
    attention = _attention(study, [r for r in storage.responses() if r["pid"] in kept])
    if rows is None:
        rows = tidy_rows(study, storage, include_withdrawn)
    flags = flags_of_export(rows, study.quality)
    _, replays = _active_times(storage)
    tries: dict[str, int] = {}
    for pid, _t, kind, _item, _q, _v in storage.events():
        if kind == "comprehension":
            tries[pid] = tries.get(pid, 0) + 1
    out = []
    for p in storage.participants():
        if p.pid not in kept:
            continue
        f = flags.loc[p.pid] if p.pid in flags.index else None
        st = status.get(p.pid, {})
        start = p.consented or p.created
        out.append({"pid": p.pid, "group": p.group, "seed": p.seed, "created": p.created,
                    "consented": p.consented, "finished": p.finished,
                    "duration_s": round(p.finished - start, 3) if p.finished else None,
                    "last_activity": last.get(p.pid, p.created),
                    "withdrawn": st.get("withdrawn") is not None,
                    "withdrawn_at": st.get("withdrawn"),
                    "completion_code": st.get("completion_code") or "",
                    "attention_passed": attention.get(p.pid, ""),
                    "completed": p.finished is not None, **panel_ids(p.panel),
                    "consent_version": p.consent_version,
                    "replays": sum(n for (pid, _), n in replays.items() if pid == p.pid),
                    "active_time_s": "" if f is None else float(f["active_time_s"]),
                    "speeder": False if f is None else bool(f["speeder"]),
                    "straight_liner": False if f is None else bool(f["straight_liner"]),
                    "excluded": st.get("excluded") or "",
                    "comprehension_wrong_tries": tries.get(p.pid, 0)})
    return out


def _csv(rows: list[dict[str, Any]], columns: tuple[str, ...]) -> bytes:
    import io

    buf = io.StringIO()
    w = csvsafe.dict_writer(buf, columns, lineterminator="\n")
    w.writeheader()
    w.writerows(rows)
    return buf.getvalue().encode()


def export(study: Study, storage: Storage, out: Path,
           include_withdrawn: bool = False) -> tuple[Path, Path, int]:
    """Write ``out.csv`` (answers), ``out_participants.csv``, ``out_questions.csv`` (the
    optional answers) and ``out.json`` (all of it, with what each group was told); returns
    the answers' CSV, the JSON and the answer count. Withdrawn participants are left out
    unless ``include_withdrawn`` (erased ones are gone from the database)."""
    rows = tidy_rows(study, storage, include_withdrawn)
    out = Path(out)
    csv_path, json_path = out.with_suffix(".csv"), out.with_suffix(".json")
    atomic_write_bytes(csv_path, _csv(rows, COLUMNS))
    parts = participant_rows(study, storage, include_withdrawn, rows)
    atomic_write_bytes(out.with_name(out.name + "_participants.csv"),
                       _csv(parts, PARTICIPANT_COLUMNS))
    kept = _kept(storage, include_withdrawn)
    optional = [a for a in storage.text_answers() if a["pid"] in kept]
    atomic_write_bytes(out.with_name(out.name + "_questions.csv"),
                       _csv(optional, QUESTION_COLUMNS))
    flow = study.flow
    meta = {**study_meta(study), "assignment": storage.assignment(),
            "withdrawn_included": include_withdrawn,
            "withdrawn_left_out": len(storage.participants()) - len(kept),
            "erased": len(storage.erasures())}
    doc = {"meta": meta, "participants": parts, "responses": rows, "optional_answers": optional,
           "told_action": {g: flow.action_text.get(g, "") for g in GROUPS},
           "agent_description": {g: study.agent_text(g) for g in GROUPS},
           "scenarios": study.scenarios, "prototypes": study.prototypes,
           "heuristic_prototypes": study.heuristic}
    atomic_write_bytes(json_path, json.dumps(doc, indent=1).encode())
    write_codebook(csv_path.parent, {csv_path.name: COLUMNS,
                                     out.name + "_participants.csv": PARTICIPANT_COLUMNS}, meta)
    return csv_path, json_path, len(rows)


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
    csv_path, json_path, n = export(study, storage, out, cfg.include_withdrawn)
    return f"{n} answers written to {csv_path} and {json_path}"
