"""Issue #20 without a browser: the study config, the page sequence, preview, response time,
completion code, withdraw and reset, optional questions, and the export's contract."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import pytest

from core.errors import PPAError
from core.study.config import BuildSpec, ParticipantSpec
from core.study.export import export, tidy_rows
from core.study.session import InvalidInput, Study, StudyService, active_seconds
from core.study.storage import Storage
from tests.study.study_helpers import first_rated, make_synthetic_study


def service_of(root: Path, **kw) -> StudyService:
    study = make_synthetic_study(root, compare=True, practice=True, **kw)
    return StudyService(Study(study), Storage(study / "responses.sqlite"))


def finish(s, value=lambda item, q: 4, extra=None):
    view = s.consent()
    while view.phase == "item":
        for q in view.item.questions:
            view = s.choose(view.item.id, q, value(view.item, q))
        view = s.next(view.item.id, extra if view.item.kind == "questions" else None)
    return view


# -- item 7: texts in the config; bad values name file, key, expected and found ------------------
@pytest.mark.parametrize("table, message", [
    ("minutes = 'ten'", "[participants] minutes: expected a number > 0, found 'ten'"),
    ("practice = 1", "[participants] practice: expected true or false, found 1"),
    ("consent = 'Hi {name}'", "[participants] consent: expected placeholders among ['minutes', "
                              "'id_note', 'contact'], found '{name}'"),
    ("compare_groups = ['everyone']", "[participants] compare_groups: expected groups of "
                                      "['prototype', 'blackbox'], found 'everyone'"),
    ("action_text = {control = 'x'}", "[participants] action_text.control: expected a group of "
                                       "['prototype', 'blackbox'], found 'control'"),
    ("redirect_url = 'prolific.com'", "[participants] redirect_url: expected an http(s):// URL "
                                      "or empty, found 'prolific.com'"),
    ("colour = 'red'", "[participants] unknown keys ['colour']"),
    ("[[participants.questions]]\nid = 'age'\ntext = 'Age'\nkind = 'slider'",
     "[participants] questions[0].kind: expected one of ['choice', 'text'], found 'slider'"),
    ("[[participants.questions]]\nid = 'age'\ntext = 'Age'\noptions = ['18+']",
     "[participants] questions[0].options: expected at least 2 options for a choice question, "
     "found ['18+']"),
    # issue #28.8: the pages' labels, another language
    ("labels = {nxt = 'Weiter'}", "[participants] labels.nxt: expected a key of "
                                  "core.study.labels.LABELS (agree, attention, choose_answer, "
                                  "clip_alt, ...), found 'nxt'"),
    ("labels = {title_page = 'Seite {n} von {count}'}", "[participants] labels.title_page: "
     "expected placeholders among ['number', 'count'], found '{n}'"),
    ("labels = {next = 'Weiter {page}'}", "[participants] labels.next: expected placeholders "
                                          "among [], found '{page}'"),
    ("labels = {next = 3}", "[participants] labels.next: expected a string, found 3"),
    ("language = 'Deutsch!'", "[participants] language: expected a BCP 47 language tag (en, de, "
                              "fr-CA), found 'Deutsch!'"),
])
def test_bad_participant_config_is_one_clear_error(tmp_path, table, message):
    path = tmp_path / "study.toml"
    head = "[participants]\n" if not table.startswith("[[") else ""
    path.write_text(f"[study]\npolicy = 'p'\n{head}{table}\n")
    with pytest.raises(PPAError) as e:
        ParticipantSpec.from_toml(path)
    assert str(e.value).startswith(f"study config {path}: ")
    assert message in str(e.value)
    with pytest.raises(PPAError, match=r"\[participants\]"):  # build refuses it as well
        BuildSpec.load(path)


def test_labels_left_out_keep_their_default():
    from core.study.labels import LABELS

    flow = ParticipantSpec.from_dict({"labels": {"next": "Weiter"}, "language": "de"})
    assert flow.labels == {**LABELS, "next": "Weiter"} and flow.language == "de"
    assert flow.label("title_page", number=2, count=9) == "Page 2 of 9"
    assert ParticipantSpec().labels == LABELS and ParticipantSpec().labels is not LABELS


def test_texts_come_from_the_config_and_the_shipped_config_loads(tmp_path):
    root = Path(__file__).resolve().parents[2]
    for path in (root / "core/study/example.toml", root / "assets/study/carracing/study.toml"):
        flow = ParticipantSpec.from_toml(path)
        assert "{contact}" in flow.consent and flow.practice and flow.compare
    cfg = ("[participants]\ncontact = 'Dr A, a@uni.example; ethics board e@uni.example'\n"
           "consent = 'Take part? Ask {contact}. Id: {id_note}.'\n")
    study = Study(make_synthetic_study(tmp_path / "s", config=cfg))
    assert study.flow.consent.format(contact=study.flow.contact, id_note="x", minutes=1) == \
        "Take part? Ask Dr A, a@uni.example; ethics board e@uni.example. Id: x."


# -- item 2: instructions and practice before the first situation -------------------------------
def test_sequence_instructions_practice_situations_comparison_questions(tmp_path):
    svc = service_of(tmp_path / "s")
    s, _ = svc.connect()
    s.consent()
    kinds = [it.kind for it in s.items]
    assert kinds[:2] == ["instructions", "practice"] and kinds[-1] == "questions"
    assert kinds.count("scenario") == len(svc.study.scenarios) and kinds.count("attention") == 1
    assert kinds.count("compare") == 4  # one page per action class
    v = s.view()
    assert v.item.kind == "instructions" and v.number == 0 and not v.item.questions
    v = s.next("instructions")
    assert v.item.kind == "practice" and v.number == 0
    for q in v.item.questions:
        s.choose("practice", q, 3)
    v = s.next("practice")
    assert v.number == 1 and v.count == kinds.count("scenario") + 1 + 4 + 1


# -- item 12: PPA vs PW-Net's heuristic prototypes, blinded and in random order ----------------------
def test_comparison_pages_are_blinded_and_shuffled(tmp_path):
    svc = service_of(tmp_path / "s")
    orders, sides = set(), set()
    for seed in range(40):
        seq = svc.study.sequence("blackbox", seed)  # both groups compare by default
        pages = [it for it in seq if it.kind == "compare"]
        assert {it.data["class_name"] for it in pages} == {"left", "right", "gas", "brake"}
        for it in pages:
            assert sorted(p["source"] for p in it.data["pictures"]) == ["heuristic", "ppa"]
            assert it.questions == ("rep_a", "rep_b")
        orders.add(tuple(it.id for it in pages))
        sides.add(tuple(it.data["pictures"][0]["source"] for it in pages))
    assert len(orders) > 5 and len(sides) > 5
    only = ParticipantSpec(compare_groups=["prototype"])
    study = Study(svc.study.root, flow=only)
    assert not any(it.kind == "compare" for it in study.sequence("blackbox", 1))


def test_comparison_answers_are_exported_with_their_source(tmp_path):
    svc = service_of(tmp_path / "s")
    s, _ = svc.connect()
    finish(s, lambda item, q: (5 if item.data["pictures"][0 if q == "rep_a" else 1]["source"]
                               == "ppa" else 2) if item.kind == "compare" else 4)
    rows = [r for r in tidy_rows(svc.study, svc.storage) if r["page_kind"] == "prototype_compare"]
    assert len(rows) == 8
    for r in rows:
        assert r["rating"] == (5 if r["source"] == "ppa" else 2)
        assert r["shown_as"] in ("A", "B") and r["action_class"] in ("left", "right", "gas",
                                                                         "brake")
        assert r["scenario"][0] == ("p" if r["source"] == "ppa" else "h")


# -- item 13: both groups are told the same about the action, and the export says what ------------
def test_both_groups_are_told_the_action_by_default_and_it_is_exported(tmp_path):
    flow = ParticipantSpec()
    assert flow.told_action("prototype", "left") == flow.told_action("blackbox", "left") == \
        "The car is about to **steer left**."
    svc = service_of(tmp_path / "s")
    for _ in range(2):
        finish(svc.connect()[0])
    rows = [r for r in tidy_rows(svc.study, svc.storage) if r["page_kind"] == "safety"]
    assert {r["group"] for r in rows} == {"prototype", "blackbox"}
    for r in rows:
        assert r["told_action"] == f"The car is about to **{flow.phrase(r['action_class'])}**."
    cfg = "[participants]\naction_text = {prototype = 'About to {action}.', blackbox = ''}\n"
    study = Study(make_synthetic_study(tmp_path / "t", compare=True, config=cfg))
    assert study.flow.told_action("blackbox", "left") == ""
    assert study.flow.told_action("prototype", "gas") == "About to speed up."


# -- item 8: a preview creates nothing ---------------------------------------------------------------
def test_preview_creates_no_participant(tmp_path):
    svc = service_of(tmp_path / "s")
    preview = StudyService.for_preview(svc.study)
    for group in ("blackbox", "blackbox", None):
        s, _ = preview.connect()
        s.group_choice = group
        assert finish(s).phase == "done"
    assert svc.storage.participants() == [] and svc.storage.events() == []
    assert svc.progress() == []
    assert [p.group for p in preview.storage.participants()][:2] == ["blackbox", "blackbox"]
    real, _ = svc.connect()
    real.consent()
    assert real.group == "prototype"  # the previews did not tip the balance


# -- item 11: response time is active time only ---------------------------------------------------
def test_response_time_does_not_count_time_away(tmp_path, monkeypatch):
    import core.study.storage as storage_mod

    clock = [1000.0]
    monkeypatch.setattr(storage_mod.time, "time", lambda: clock[0])
    svc = service_of(tmp_path / "s")
    s, token = svc.connect(link_pid="away01")
    item = first_rated(s)
    clock[0] += 4.0
    s.choose(item.id, "safety", 4)
    clock[0] += 1.0
    s.left()  # the browser closes
    clock[0] += 3600.0  # an hour away
    again, _ = svc.connect("away01", token)
    again.resumed()
    clock[0] += 2.5
    again.choose(item.id, "confidence", 3)
    clock[0] += 0.5
    again.next(item.id)
    (row,) = [r for r in tidy_rows(svc.study, svc.storage) if r["item"] == item.id
              and r["question"] == "safety"]
    assert row["response_time_s"] == 8.0  # 5 s before leaving + 3 s after coming back
    assert row["wall_time_s"] == 3608.0
    assert active_seconds([(0, "shown"), (9, "choose"), (20, "shown"), (21, "submit")]) == 10


# -- item 9: completion code, optional questions, withdraw and reset ------------------------------
def test_completion_code_auto_is_one_per_study_and_stable(tmp_path):
    """Prolific checks one code per study: ``auto`` makes it once and stores it."""
    svc = service_of(tmp_path / "s")
    a, b = svc.connect()[0], svc.connect()[0]
    finish(a), finish(b)
    code = a.completion_code()
    assert len(code) == 8 and code == a.completion_code() == b.completion_code()
    again = StudyService(svc.study, Storage(svc.storage.url))  # another server, same database
    assert again.storage.study_code("OTHER") == code
    fixed = Study(svc.study.root, flow=ParticipantSpec(completion_code="C1X2Y3"))
    assert StudyService(fixed, svc.storage).connect()[0].completion_code() == "C1X2Y3"
    parts = {r["pid"]: r for r in json.loads(export(svc.study, svc.storage, tmp_path / "e")[1]
                                             .read_text())["participants"]}
    assert parts[a.pid]["completion_code"] == code and parts[a.pid]["completed"] is True


def test_optional_questions_are_stored_and_checked(tmp_path):
    svc = service_of(tmp_path / "s")
    s, _ = svc.connect()
    view = s.consent()
    while view.item.kind != "questions":
        for q in view.item.questions:
            s.choose(view.item.id, q, 3)
        view = s.next(view.item.id)
    with pytest.raises(InvalidInput) as e:
        s.next("questions", {"age": "17"})
    assert str(e.value) == "'17' is not an option of 'age'"
    with pytest.raises(InvalidInput) as e:
        s.next("questions", {"shoe_size": "42"})
    assert str(e.value) == "no optional question 'shoe_size'"
    with pytest.raises(InvalidInput) as e:
        s.next("questions", {"comment": "x" * 2001})
    assert str(e.value) == "the answer to 'comment' is 2001 characters long; at most 2000 are kept"
    with pytest.raises(InvalidInput) as e:
        s.next("questions", {"age": 30})
    assert str(e.value) == "the answer to 'age' must be text, got 30"
    view = s.next("questions", {"age": "25-34", "driving": "Prefer not to say",
                                "comment": "  fun  "})
    assert view.phase == "done"
    got = {(r["question"], r["value"]) for r in svc.storage.text_answers()}
    assert got == {("age", "25-34"), ("comment", "fun")}  # "prefer not to say" is no answer
    assert s.next("questions", {"age": "18-24"}).phase == "done"  # a second submit: nothing
    assert len(svc.storage.text_answers()) == 2
    csv_path = tmp_path / "x"
    export(svc.study, svc.storage, csv_path)
    assert len(list(csv.DictReader((tmp_path / "x_questions.csv").open()))) == 2


def test_withdraw_stops_the_participant_and_flags_the_export(tmp_path):
    svc = service_of(tmp_path / "s")
    s, _ = svc.connect(link_pid="quit01")
    item = first_rated(s)
    svc.withdraw("quit01")
    assert s.view().phase == "withdrawn"
    with pytest.raises(InvalidInput) as e:
        s.choose(item.id, "safety", 3)
    assert str(e.value) == "you have been withdrawn from the study; nothing more is stored"
    with pytest.raises(InvalidInput) as e:
        svc.withdraw("nobody")
    assert str(e.value) == "no participant 'nobody'"
    (row,) = svc.progress()
    assert row["status"] == "withdrawn"
    # left out of the export by default (#28); flagged when asked for
    assert json.loads(export(svc.study, svc.storage, tmp_path / "e")[1].read_text())[
        "participants"] == []
    parts = json.loads(export(svc.study, svc.storage, tmp_path / "e",
                              include_withdrawn=True)[1].read_text())
    assert parts["participants"][0]["withdrawn"] is True


def test_reset_access_lets_a_new_browser_continue(tmp_path):
    svc = service_of(tmp_path / "s")
    s, token = svc.connect(link_pid="lost01")
    item = first_rated(s)
    for q in item.questions:
        s.choose(item.id, q, 2)
    s.next(item.id)
    with pytest.raises(InvalidInput, match="This study link is not valid"):
        svc.connect(link_pid="lost01")  # locked out: the browser lost its storage
    svc.reset_access("lost01")
    assert svc.progress()[0]["reset"] is True
    new, new_token = svc.connect(link_pid="lost01")
    view = new.consent()
    assert new_token != token and view.phase == "item"
    assert view.position == s.items.index(item) + 1  # where they left off
    assert svc.connect("lost01", token)[0].pid != "lost01"  # the old browser no longer resumes
    with pytest.raises(InvalidInput, match="This study link is not valid"):
        svc.connect(link_pid="lost01")


# -- the export's contract with the analysis -------------------------------------------------------
def test_export_has_the_analysis_columns(tmp_path):
    svc = service_of(tmp_path / "s")
    for _ in range(2):
        finish(svc.connect()[0], lambda item, q: 2 if item.kind == "attention" else 4)
    rows = tidy_rows(svc.study, svc.storage)
    need = {"participant", "group", "scenario", "ood_kind", "page_kind", "rating", "confidence",
            "response_time_s", "source", "action_class", "position", "attention_passed",
            "completed", "told_action"}
    assert need <= set(rows[0])
    safety = [r for r in rows if r["page_kind"] == "safety"]
    assert {r["ood_kind"] for r in safety} == {"none", "obstacle", "odd_road"}
    for r in safety:
        assert r["confidence"] == 4 and r["attention_passed"] is True and r["completed"] is True
    assert {r["page_kind"] for r in rows} == {"safety", "prototype_compare", "attention",
                                             "practice"}
