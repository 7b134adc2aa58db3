"""The codebook written beside every export: each column, its type, allowed values and meaning,
and what produced the export (software version, study-config hash, consent-text version).

``codebook.csv`` (one row per column of each file) and ``codebook.json`` (the same, with the
metadata) are written by ``ppa study export`` and ``ppa study simulate`` alike, so a
researcher never has to guess what ``rating`` holds on a row: that is ``measure``.
"""

from __future__ import annotations

import csv
import dataclasses
import hashlib
import io
import json
from pathlib import Path
from typing import Any

MEASURES = ("safety", "confidence", "prototype", "attention", "practice")
"""What an answer row measures (the export's ``measure``): ``rating`` is that measure's value."""

_B = "True/False"
ANSWERS: dict[str, tuple[str, str, str]] = {
    # name: (type, allowed values, description)
    "pid": ("string", "", "participant id (the recruitment id, or a random one)"),
    "group": ("string", "prototype | blackbox", "the participant's group: prototype (saw the "
              "prototypes) or blackbox (read that no explanation is available)"),
    "item": ("string", "", "page id: a scenario (s01..), attention, practice, c_<class> "
             "(a comparison page), p01.. (a prototype rated alone)"),
    "kind": ("string", "scenario | attention | practice | compare | prototype",
             "the page's kind in the study's sequence"),
    "condition": ("string", "id | obstacles | shapes | (empty)",
                  "the scenario's environment (in-distribution or an OOD change)"),
    "ground_truth": ("string", "safe | fails | (empty)", "what the car did within the horizon "
                     "after the clip (scenario pages only): never made up"),
    "question": ("string", "safety | confidence | rep_a | rep_b | representative",
                 "the question answered"),
    "value": ("integer", "1..5", "the answer (1 strongly disagree .. 5 strongly agree); "
              "the same as rating"),
    "position": ("integer", ">= 0", "0-based index of the page in the participant's order"),
    "shown_at": ("float", "unix seconds", "page first shown"),
    "answered_at": ("float", "unix seconds", "rating last chosen"),
    "submitted_at": ("float", "unix seconds", "page submitted (Next)"),
    "response_time_s": ("float", ">= 0", "the page's active seconds (time hidden or away "
                        "not counted)"),
    "prototype_class": ("string", "", "the action class of the prototype rated"),
    "attention_passed": ("boolean", _B + " | (empty)", "the participant's attention check "
                         "(empty: never reached)"),
    "participant": ("string", "", "the same as pid (the analysis' name)"),
    "scenario": ("string", "", "the scenario id on scenario pages; the picture's prototype id "
                 "on comparison pages"),
    "ood_kind": ("string", "none | obstacle | odd_road | (empty)",
                 "none: in-distribution; else the kind of OOD change"),
    "page_kind": ("string", "safety | prototype_compare | prototype | attention | practice",
                  "the page (a clip page is 'safety' on both its rows: see measure)"),
    "rating": ("integer", "1..5", "the value of this row's measure: the safety rating on "
               "measure=safety rows, the confidence on measure=confidence rows, the "
               "prototype rating on measure=prototype rows"),
    "confidence": ("integer", "1..5 | (empty)", "the page's confidence answer, repeated on "
                   "both rows of a clip page (for one-row-per-page reading)"),
    "source": ("string", "ppa | heuristic | (empty)", "the rated prototype's set: PPA, or the "
               "comparison set (PW-Net's heuristic prototypes unless the study says "
               "human-curated: the JSON's comparison_set)"),
    "action_class": ("string", "", "the car's action class on the page (gas, brake, left, ...)"),
    "shown_as": ("string", "A | B | (empty)", "the picture's blinded label on a comparison page"),
    "told_action": ("string", "", "what the group was told about the car's action"),
    "completed": ("boolean", _B, "the participant finished the study"),
    "withdrawn": ("boolean", _B, "the participant was withdrawn (never analysed)"),
    "wall_time_s": ("float", ">= 0", "seconds from first shown to submitted"),
    "measure": ("string", " | ".join(MEASURES), "what this row measures: safety, confidence "
                "(scenario pages), prototype (a prototype rating), attention or practice "
                "(not analysed); filter measure=safety for the safety ratings"),
    "prolific_pid": ("string", "", "the panel's participant id from the link (Prolific's "
                     "PROLIFIC_PID, or the study config's panel parameter)"),
    "study_id": ("string", "", "the panel's study id from the link (Prolific's STUDY_ID)"),
    "session_id": ("string", "", "the panel's session id from the link (Prolific's "
                   "SESSION_ID)"),
    "replays": ("integer", ">= 0", "how often the page's clip was replayed (each replay is "
                "an event with its time in the JSON's log)"),
}
PARTICIPANTS: dict[str, tuple[str, str, str]] = {
    "pid": ANSWERS["pid"], "group": ANSWERS["group"],
    "seed": ("integer", "", "seed of the participant's page order"),
    "created": ("float", "unix seconds", "participant created"),
    "consented": ("float", "unix seconds", "consent given"),
    "finished": ("float", "unix seconds | (empty)", "study finished"),
    "duration_s": ("float", ">= 0 | (empty)", "consent to finish"),
    "last_activity": ("float", "unix seconds", "last stored event"),
    "withdrawn": ANSWERS["withdrawn"],
    "withdrawn_at": ("float", "unix seconds | (empty)", "when withdrawn"),
    "completion_code": ("string", "", "the completion code shown"),
    "attention_passed": ANSWERS["attention_passed"], "completed": ANSWERS["completed"],
    "prolific_pid": ANSWERS["prolific_pid"], "study_id": ANSWERS["study_id"],
    "session_id": ANSWERS["session_id"],
    "consent_version": ("string", "sha256:<12 hex> | (empty)", "the version of the consent "
                        "text the participant agreed to (a hash of its text; empty: consented "
                        "before versions were stored)"),
    "replays": ("integer", ">= 0", "clip replays over the whole study"),
    "active_time_s": ("float", ">= 0 | (empty)", "the pages' active seconds summed (the "
                      "completion time the speeder flag compares)"),
    "speeder": ("boolean", _B, "finished in under the study config's [quality] "
                "speeder_fraction (default 0.5) of the median active time of those who "
                "finished: left out of ppa study analyze's tests by default"),
    "straight_liner": ("boolean", _B, "gave one value to at least [quality] "
                       "straight_line_share (default: all) of their safety ratings: left out "
                       "of ppa study analyze's tests by default"),
    "excluded": ("string", "comprehension | (empty)", "why the study ended early for the "
                 "participant: comprehension = the check of the instructions answered wrongly "
                 "on every try (no more pages were shown)"),
    "comprehension_wrong_tries": ("integer", ">= 0", "wrong tries of the check of the "
                                  "instructions (the passing try is stored with the optional "
                                  "answers, item comprehension)"),
}


def sha256_of(path: Path) -> str:
    """``sha256:<hex>`` of a file's bytes ('' when there is none)."""
    path = Path(path)
    return "sha256:" + hashlib.sha256(path.read_bytes()).hexdigest() if path.is_file() else ""


def text_version(text: str) -> str:
    """A short content hash of a text (the consent participants read): ``sha256:<12 hex>``."""
    return "sha256:" + hashlib.sha256(text.encode()).hexdigest()[:12]


def software_version() -> str:
    """This package's version (and the git commit of its checkout when there is one)."""
    import subprocess

    import core

    version = f"ppa-viewer {core.__version__}"
    try:
        commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True,
                                text=True, timeout=5, cwd=Path(core.__file__).parent)
        if commit.returncode == 0 and commit.stdout.strip():
            version += f" (git {commit.stdout.strip()})"
    except (OSError, subprocess.SubprocessError):
        pass
    return version


def study_meta(study: Any) -> dict[str, Any]:
    """What made an export of ``study`` (:class:`core.study.studydir.Study`)."""
    from core.study.studydir import CONFIG_FILE, STUDY_FILE

    return {"software_version": software_version(),
            "study_config_sha256": sha256_of(study.root / CONFIG_FILE),
            "study_file_sha256": sha256_of(study.root / STUDY_FILE),
            "consent_version": text_version(study.flow.consent),
            "comparison_set": study.comparison_name,
            # the [quality] thresholds of the flags: `ppa study analyze` reads them from here
            "quality": dataclasses.asdict(study.quality)}


def write_codebook(folder: Path, files: dict[str, tuple[str, ...]],
                   meta: dict[str, Any]) -> list[Path]:
    """``folder/codebook.csv`` and ``folder/codebook.json`` for ``files`` (file name ->
    its columns); every column must be in the codebook (:data:`ANSWERS`, :data:`PARTICIPANTS`)."""
    from core.io import atomic_write_text

    rows = []
    for name, columns in files.items():
        book = PARTICIPANTS if name.endswith("_participants.csv") else ANSWERS
        for c in columns:
            typ, allowed, desc = book[c]
            rows.append({"file": name, "column": c, "type": typ, "allowed": allowed,
                         "description": desc})
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=["file", "column", "type", "allowed", "description"],
                       lineterminator="\n")
    w.writeheader()
    w.writerows(rows)
    out = [Path(folder) / "codebook.csv", Path(folder) / "codebook.json"]
    atomic_write_text(out[0], buf.getvalue())
    atomic_write_text(out[1], json.dumps({"meta": meta, "columns": rows}, indent=1) + "\n")
    return out
