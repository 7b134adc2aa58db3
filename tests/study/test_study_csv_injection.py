"""Exports never hold a live spreadsheet formula (core.csvsafe); the JSON keeps the exact text."""

from __future__ import annotations

import csv
import io
import json

from core.csvsafe import TRIGGERS, csv_text, dict_writer, safe_cell, writer
from core.study.export import export
from core.study.session import Study, StudyService
from core.study.storage import Storage
from tests.study.study_helpers import make_synthetic_study

PAYLOADS = ['=HYPERLINK("http://127.0.0.1/x","click")', "+cmd|' /C calc'!A0", "@SUM(1+1)*cmd|' /C calc'!A0",
            "-2+3+cmd|' /C calc'!A0", "=1+1\tnext", "a plain comment, with =signs inside"]


def _live(cell: str) -> bool:
    """Whether a spreadsheet would read ``cell`` as a formula."""
    if not cell.startswith(TRIGGERS):
        return False
    try:
        float(cell)
        return False
    except ValueError:
        return True


def _take_part(svc: StudyService, pid: str, comment: str) -> None:
    s, _ = svc.connect(link_pid=pid)
    view = s.consent()
    while view.phase == "item":
        item = view.item
        for q in item.questions:
            view = s.choose(item.id, q, item.data["value"] if item.kind == "attention" else 3)
        view = s.next(item.id, {"comment": comment} if item.kind == "questions" else None)
    assert view.phase == "done"


def test_free_text_answers_are_exported_as_text_not_formulas(tmp_path):
    study_dir = make_synthetic_study(tmp_path / "study", n_id=1, n_ood=1)
    svc = StudyService(Study(study_dir), Storage(study_dir / "responses.sqlite"))
    for i, text in enumerate(PAYLOADS):
        _take_part(svc, f"p{i:02d}", text)
    out = tmp_path / "export" / "responses"
    csv_path, json_path, _ = export(svc.study, svc.storage, out)
    svc.storage.close()
    for path in sorted(out.parent.glob("*.csv")):
        with path.open(newline="") as f:
            cells = [c for row in csv.reader(f) for c in row]
        assert cells and not [c for c in cells if _live(c)], path
    with out.with_name("responses_questions.csv").open(newline="") as f:
        values = sorted(r["value"] for r in csv.DictReader(f))
    assert values == sorted(("'" + p if _live(p) else p) for p in PAYLOADS)
    doc = json.loads(json_path.read_text())
    assert sorted(a["value"] for a in doc["optional_answers"]) == sorted(PAYLOADS)  # exact


def test_numbers_are_not_mangled_only_formula_text_is():
    assert safe_cell(-0.5) == -0.5 and safe_cell(-3) == -3
    for number in ("-0.5", "-3", "+1e-3", "-inf", "+0.25"):
        assert safe_cell(number) == number
    for text in ("=1+1", "-1+cmd|' /C calc'!A0", "@SUM(A1)", "\tx", "\rx", "+x"):
        assert safe_cell(text) == "'" + text
    buf = io.StringIO()
    w = dict_writer(buf, ["estimate", "note"], lineterminator="\n")
    w.writeheader()
    w.writerow({"estimate": -1.25, "note": "=evil()"})
    writer(buf, lineterminator="\n").writerow([-7, "-7", "@x"])
    assert buf.getvalue() == "estimate,note\n-1.25,'=evil()\n-7,-7,'@x\n"
    assert csv_text([["a", "b"], ["-0.1", "=x"]]) == "a,b\n-0.1,'=x\n"
