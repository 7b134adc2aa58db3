"""Issue #28 part 3: an export a researcher cannot misread — one row per answer with the
``measure`` it holds, a codebook beside it, what made it (software, config hash, consent
version), Holm p values in the CSV, and ``ppa study simulate`` writing exactly that format from
a study's own scenarios."""

from __future__ import annotations

import csv
import json
from pathlib import Path

from core.study.codebook import ANSWERS, PARTICIPANTS, text_version
from core.study.export import COLUMNS, PARTICIPANT_COLUMNS, export
from core.study.session import Study, StudyService
from core.study.storage import Storage
from ppa_viewer.cli import main
from tests.study.study_helpers import make_synthetic_study

SHIPPED = Path(__file__).resolve().parents[2] / "assets" / "study" / "carracing"


def rows_of(path: Path) -> list[dict[str, str]]:
    with path.open(newline="") as f:
        return list(csv.DictReader(f))


def test_export_has_a_measure_per_row_and_a_codebook(tmp_path):
    root = make_synthetic_study(tmp_path / "s", compare=True, practice=True)
    svc = StudyService(Study(root), Storage(root / "responses.sqlite"))
    for n in range(2):
        s, _ = svc.connect(link_pid=f"P{n}")
        view = s.consent()
        while view.phase == "item":
            for q in view.item.questions:  # safety 4, confidence 2: distinguishable
                view = s.choose(view.item.id, q, 2 if q == "confidence" else 4)
            view = s.next(view.item.id)
    csv_path, json_path, _ = export(svc.study, svc.storage, tmp_path / "ex" / "responses")
    rows = rows_of(csv_path)
    by = {}
    for r in rows:
        by.setdefault(r["measure"], []).append(r)
    assert set(by) == {"safety", "confidence", "prototype", "attention", "practice"}
    assert {r["rating"] for r in by["safety"]} == {"4"}  # rating over safety rows: safety only
    assert {r["rating"] for r in by["confidence"]} == {"2"}
    assert all(r["page_kind"] == "safety" and r["kind"] == "scenario"
               for r in by["safety"] + by["confidence"])
    book = rows_of(csv_path.parent / "codebook.csv")
    assert [b["column"] for b in book if b["file"] == "responses.csv"] == list(COLUMNS)
    assert [b["column"] for b in book if b["file"] == "responses_participants.csv"] == \
        list(PARTICIPANT_COLUMNS)
    assert all(b["type"] and b["description"] for b in book)
    meta = json.loads((csv_path.parent / "codebook.json").read_text())["meta"]
    assert meta == json.loads(json_path.read_text())["meta"]
    assert meta["software_version"].startswith("ppa-viewer ")
    assert meta["consent_version"] == text_version(svc.study.flow.consent)
    assert meta["study_file_sha256"].startswith("sha256:")
    assert set(COLUMNS) <= set(ANSWERS) and set(PARTICIPANT_COLUMNS) <= set(PARTICIPANTS)


def test_simulate_writes_the_export_format_from_a_studys_scenarios(tmp_path, capsys):
    out = tmp_path / "sim"
    assert main(["study", "simulate", "--out", str(out), "--study", str(SHIPPED),
                 "--participants", "16", "--calibration-effect", "0.5"]) == 0
    assert (out / "responses.csv").read_text().splitlines()[0] == ",".join(COLUMNS)
    assert (out / "responses_participants.csv").read_text().splitlines()[0] == \
        ",".join(PARTICIPANT_COLUMNS)
    study = Study(SHIPPED, check_files=False)
    truth = {s["id"]: s["ground_truth"] for s in study.scenarios}
    rows = rows_of(out / "responses.csv")
    safety = [r for r in rows if r["measure"] == "safety"]
    assert {r["item"] for r in safety} == set(truth)
    assert all(r["ground_truth"] == truth[r["item"]] for r in safety)
    ids = {p["id"] for p in study.prototypes + study.heuristic}
    assert {r["scenario"] for r in rows if r["measure"] == "prototype"} <= ids
    assert {r["measure"] for r in rows} == {"safety", "confidence", "prototype", "attention"}
    meta = json.loads((out / "codebook.json").read_text())["meta"]
    assert meta["simulated"] is True and meta["study_config_sha256"].startswith("sha256:")
    an = tmp_path / "an"
    assert main(["study", "analyze", str(out), "--out", str(an), "--no-plots",
                 "--no-mixed-model"]) == 0
    res = json.loads((an / "analysis.json").read_text())
    assert res["input"]["format"] == "export" and res["calibration"]["available"]
    assert res["n"]["ratings"]["safety"] == len(safety) - sum(
        r["attention_passed"] == "False" or r["completed"] == "False" for r in safety)
    summary = rows_of(an / "analysis.csv")
    holm = [r for r in summary if r["contrast"].startswith("ppa - heuristic, class ")]
    assert holm and all(float(r["p_holm"]) >= float(r["p"]) for r in holm)
    assert all(r["p_holm"] == "" for r in summary if r["comparison"] == "A")
