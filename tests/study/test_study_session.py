"""The study protocol without a browser: sessions, storage, refusals, export and analysis."""

from __future__ import annotations

import csv
import json
import sqlite3
from pathlib import Path

import numpy as np
import pytest

from core.study.export import export
from core.study.session import (
    InvalidInput,
    Study,
    StudyFileError,
    StudyService,
    check_admin_token,
    parse_rating,
)
from core.study.storage import Storage, StorageError
from tests.study.study_helpers import first_rated


@pytest.fixture
def service(synthetic_study: Path) -> StudyService:
    return StudyService(Study(synthetic_study), Storage(synthetic_study / "responses.sqlite"))


def finish(session, value=lambda pos, q: 4):
    """Answer every page of a session; returns the final view."""
    view = session.consent()
    while view.phase == "item":
        for q in view.item.questions:
            view = session.choose(view.item.id, q, value(view.position, q))
        view = session.next(view.item.id)
    return view


def stored(service: StudyService) -> list[dict]:
    return service.storage.responses()


# -- the happy path ------------------------------------------------------------------------------
def test_participant_completes_and_every_answer_is_stored_once(service):
    s, _ = service.connect()
    assert s.view().phase == "consent"
    view = finish(s, lambda pos, q: 1 + (pos + len(q)) % 5)
    assert view.phase == "done"
    rows = stored(service)
    assert len(rows) == sum(len(it.questions) for it in s.items)
    assert len({(r["item"], r["question"]) for r in rows}) == len(rows)
    for r in rows:
        assert r["value"] == 1 + (r["position"] + len(r["question"])) % 5
        assert r["shown_at"] <= r["answered_at"] <= r["submitted_at"]
    assert service.storage.participant(s.pid).finished is not None


def test_groups_are_balanced_and_orders_seeded_per_participant(service):
    sessions = [service.connect()[0] for _ in range(10)]
    for s in sessions:  # a group is assigned at consent
        s.consent()
    groups = [s.group for s in sessions]
    assert groups.count("prototype") == groups.count("blackbox") == 5
    orders = {tuple(it.id for it in s.items if it.kind == "scenario") for s in sessions}
    assert len(orders) > 1  # participants see different orders
    for s in sessions:  # ... and each participant's order is reproducible
        again = service.study.sequence(s.group, s.participant.seed)
        assert [it.id for it in again] == [it.id for it in s.items]
        kinds = [it.kind for it in s.items]
        assert kinds.count("attention") == 1
        assert ("prototype" in kinds) == (s.group == "prototype")


def test_reload_resumes_at_next_unanswered_item_with_draft(service):
    s, token = service.connect(link_pid="alice")
    first = first_rated(s)
    for q in first.questions:
        s.choose(first.id, q, 3)
    s.next(first.id)
    second = s.view().item
    s.choose(second.id, second.questions[0], 5)  # a draft, then the tab reloads
    again, token2 = service.connect("alice", token)
    assert token2 == token and again.pid == "alice"
    view = again.view()
    assert view.item.id == second.id and view.position == s.items.index(second)
    assert view.answers == {second.questions[0]: 5} and not view.can_next


def test_changing_a_rating_before_next_is_a_new_logged_row(service):
    s, _ = service.connect()
    item = first_rated(s)
    s.choose(item.id, "safety", 2)
    s.choose(item.id, "safety", 4)
    s.choose(item.id, "confidence", 3)
    s.next(item.id)
    chooses = [e for e in service.storage.events(s.pid, item.id) if e[2] == "choose"]
    assert [(e[4], e[5]) for e in chooses] == [("safety", 2), ("safety", 4), ("confidence", 3)]
    assert {(r["question"], r["value"]) for r in stored(service)} == {("safety", 4),
                                                                       ("confidence", 3)}


def test_submitted_responses_are_immutable(service, synthetic_study):
    s, _ = service.connect()
    finish(s)
    conn = sqlite3.connect(synthetic_study / "responses.sqlite")
    with pytest.raises(sqlite3.DatabaseError, match="immutable"):
        conn.execute("UPDATE responses SET value = 1")
    with pytest.raises(sqlite3.DatabaseError, match="immutable"):
        conn.execute("DELETE FROM responses")
    # a second submission of the same page stores nothing
    n = len(stored(service))
    assert service.storage.submit(s.pid, s.items[0].id, 0, {"safety": 1, "confidence": 1},
                                  0.0, {"safety": 0.0, "confidence": 0.0}) is False
    assert len(stored(service)) == n


def test_sqlite_is_wal_with_full_sync(synthetic_study):
    st = Storage(synthetic_study / "responses.sqlite")
    assert st._conn.execute("PRAGMA journal_mode").fetchone()[0] == "wal"
    assert st._conn.execute("PRAGMA synchronous").fetchone()[0] == 2  # FULL


# -- refusals: one test per invalid input ----------------------------------------------------------
@pytest.mark.parametrize("raw", [0, 6, -1, 10**9])
def test_out_of_range_rating_refused(service, raw):
    s, _ = service.connect()
    item = first_rated(s)
    with pytest.raises(InvalidInput, match="between 1 and 5"):
        s.choose(item.id, "safety", raw)
    assert s.view().answers == {}
    assert not [e for e in service.storage.events(s.pid) if e[2] == "choose"]


@pytest.mark.parametrize("raw", ["abc", "3.5", "", None, 3.0, True, [3], "٣"])
def test_non_numeric_rating_refused(service, raw):
    s, _ = service.connect()
    item = first_rated(s)
    with pytest.raises(InvalidInput, match="number 1-5"):
        s.choose(item.id, "safety", raw)
    assert s.view().answers == {}


def test_next_before_answering_refused(service):
    s, _ = service.connect()
    item = first_rated(s)
    with pytest.raises(InvalidInput, match="answer every question"):
        s.next(item.id)
    s.choose(item.id, "safety", 4)
    with pytest.raises(InvalidInput, match="missing: confidence"):
        s.next(item.id)
    assert stored(service) == []
    assert s.view().item.id == item.id


def test_answer_before_consent_refused(service):
    s, _ = service.connect()
    with pytest.raises(InvalidInput, match="consent"):
        s.choose(service.study.scenarios[0]["id"], "safety", 3)
    with pytest.raises(InvalidInput, match="consent"):
        s.next(service.study.scenarios[0]["id"])


def test_answer_for_another_page_refused(service):
    s, _ = service.connect()
    item = first_rated(s)
    other = next(it for it in s.items if it.id != item.id)
    with pytest.raises(InvalidInput, match="not the current page"):
        s.choose(other.id, "safety", 3)
    for q in item.questions:
        s.choose(item.id, q, 3)
    s.next(item.id)
    with pytest.raises(InvalidInput, match="not the current page"):  # answered: immutable
        s.choose(item.id, "safety", 1)
    n = len(stored(service))
    assert s.next(item.id).position == s.items.index(item) + 1  # a second Next changes nothing
    assert len(stored(service)) == n
    with pytest.raises(InvalidInput, match="not the current page"):  # a later page: refused
        s.next(s.items[s.items.index(item) + 2].id)


def test_question_not_on_page_refused(service):
    s, _ = service.connect()
    item = first_rated(s)
    with pytest.raises(InvalidInput, match="asks no question"):
        s.choose(item.id, "representative", 3)


def test_other_participants_id_without_token_refused(service):
    a, token = service.connect(link_pid="bob")
    finish(a)
    n = len(stored(service))
    with pytest.raises(InvalidInput, match="This study link is not valid"):
        service.connect(link_pid="bob")
    with pytest.raises(InvalidInput, match="This study link is not valid"):
        service.connect("bob", "forged-token", link_pid="bob")
    # a stored id with a wrong token is a fresh participant, never bob
    fresh, _ = service.connect("bob", "forged-token")
    assert fresh.pid != "bob"
    assert len(stored(service)) == n


@pytest.mark.parametrize("pid", ["a b", "x" * 65, "<script>", "../etc", "é"])
def test_malformed_link_pid_refused(service, pid):
    # item 6: the participant reads what to do, not the id's grammar
    with pytest.raises(InvalidInput) as e:
        service.connect(link_pid=pid)
    assert str(e.value) == ("This study link is not valid. Please open the link exactly as you "
                            "received it, or contact the study team (the organiser has not named "
                            "a researcher or an ethics contact: set `contact` in the study "
                            "config).")
    assert service.storage.participants() == []


def test_admin_without_or_with_wrong_token_refused(synthetic_study):
    token = (synthetic_study / "admin_token").read_text().strip()
    check_admin_token(synthetic_study, token)
    for bad in (None, "", "wrong", token + "x", token[:-1]):
        with pytest.raises(InvalidInput, match="admin token"):
            check_admin_token(synthetic_study, bad)


@pytest.mark.parametrize("content, match", [
    ("{not json", "corrupt"),
    ('{"version": 99, "scenarios": []}', "version"),
    ('{"version": 1, "scenarios": []}', "non-empty"),
    ('{"version": 1, "scenarios": [{"id": "s1"}]}', "has no 'condition'"),
    ('[1, 2]', "JSON object"),
])
def test_corrupt_study_file_refused(synthetic_study, content, match):
    (synthetic_study / "study.json").write_text(content)
    with pytest.raises(StudyFileError, match=match):
        Study(synthetic_study)


def test_missing_study_file_refused(tmp_path):
    with pytest.raises(StudyFileError, match="not a study directory"):
        Study(tmp_path)


def test_corrupt_database_refused(synthetic_study):
    (synthetic_study / "responses.sqlite").write_bytes(b"this is not a database" * 200)
    with pytest.raises(StorageError, match="cannot open study database"):
        Storage(synthetic_study / "responses.sqlite")


def test_study_file_reference_outside_study_refused(synthetic_study):
    doc = json.loads((synthetic_study / "study.json").read_text())
    doc["scenarios"][0]["clip"] = "../../etc/passwd"
    (synthetic_study / "study.json").write_text(json.dumps(doc))
    with pytest.raises(StudyFileError, match="leaves"):
        Study(synthetic_study).file(doc["scenarios"][0]["clip"])


# -- export and analysis ---------------------------------------------------------------------------
def test_parse_rating_accepts_digit_strings():
    assert [parse_rating(x) for x in ("1", " 5 ", 3)] == [1, 5, 3]


def test_export_and_analysis(service, synthetic_study, tmp_path):
    """The export's files, read by ``ppa study analyze``'s loader: one row per page, the
    attention check and the lone prototype pages in no comparison, n = participants."""
    from core.study.analysis import analyze
    from core.study.answers import load_answers

    def id_rating(k):
        return 4 + (k % 3 == 0)

    def ood_rating(k, group):  # the prototype group rates the failures lower, by 2 or 1
        return 2 + k % 2 if group == "prototype" else id_rating(k)

    groups = {}
    for k in range(6):
        s, _ = service.connect()

        def rate(pos, q, s=s, k=k):
            item = s.items[pos]
            if item.kind == "attention":
                return 2 if k != 5 else 5  # the last participant fails the attention check
            if item.kind == "prototype":
                return 1
            fails = item.data.get("ground_truth") == "fails"
            return ood_rating(k, s.group) if fails else id_rating(k)

        finish(s, rate)
        groups[s.pid] = (k, s.group)
    csv_path, json_path, n = export(service.study, service.storage, tmp_path / "out")
    rows = list(csv.DictReader(csv_path.open()))
    assert len(rows) == n == len(stored(service))
    assert {"pid", "group", "item", "question", "value", "position", "shown_at",
            "submitted_at", "response_time_s"} <= set(rows[0])
    assert json.loads(json_path.read_text())["responses"][0]["pid"] == rows[0]["pid"]
    assert {r["page_kind"] for r in rows} == {"safety", "attention", "prototype"}
    failed = [p for p, (k, _) in groups.items() if k == 5]
    n_scen = len(service.study.scenarios)
    for path in (csv_path, json_path, synthetic_study):
        a = load_answers(path)
        assert a.format == {csv_path: "export", json_path: "export-json",
                            synthetic_study: "study"}[path]
        assert len(a.table) == 6 * n_scen  # one row per safety page, nothing else
        assert a.skipped == {"attention": 6, "prototype": 3 * len(service.study.prototypes)}
        res = analyze(a, mixed=False)
        ex = res["exclusion"]
        assert ex["reasons"] == {failed[0]: ["failed_attention"]} and ex["analysed"] == 5
        kept = {p: kg for p, kg in groups.items() if p not in failed}
        assert res["n"]["participants"] == {g: sum(1 for _, gg in kept.values() if gg == g)
                                            for g in ("prototype", "blackbox")}
        assert res["n"]["ratings"] == {"safety": 5 * n_scen}
        d = {g: [ood_rating(k, g) - id_rating(k) for k, gg in kept.values() if gg == g]
             for g in ("prototype", "blackbox")}
        inter = res["comparison_a"]["interaction"]["ood"]
        assert inter["estimate"] == pytest.approx(np.mean(d["prototype"])
                                                  - np.mean(d["blackbox"]))
        assert inter["estimate"] < 0 and inter["n_prototype"] + inter["n_blackbox"] == 5
        assert not res["comparison_b"]["available"]  # lone prototypes are no comparison


def test_credentials_reach_the_browser_before_the_participant_is_stored(service):
    seen = []

    def remember(pid, token):
        seen.append((pid, token))
        assert service.storage.participant(pid) is None  # not stored yet

    s, token = service.connect(remember=remember)
    assert seen == [] and service.storage.participants() == []  # nothing before consent
    s.consent()
    assert seen == [(s.pid, token)]
    # a crash right after remember(): the browser's credentials still resume (are created)
    again, _ = service.connect("fromcrash", "tok")
    assert again.pid == "fromcrash"
    assert service.connect("fromcrash", "tok")[0].pid == "fromcrash"


def test_export_and_analyze_commands(service, synthetic_study):
    from ppa_viewer.study.__main__ import main

    for _ in range(4):
        s = service.connect()[0]
        finish(s, lambda pos, q, s=s: 2 if s.items[pos].kind == "attention" else 2 + pos % 3)
    assert main(["export", str(synthetic_study)]) == 0
    out = synthetic_study / "export" / "responses.csv"
    assert len(out.read_text().splitlines()) == 1 + len(stored(service))
    assert main(["analyze", str(synthetic_study)]) == 0
    assert (synthetic_study / "analysis" / "analysis.png").stat().st_size > 10_000
    res = json.loads((synthetic_study / "analysis" / "analysis.json").read_text())
    assert {"id", "ood"} <= set(res["tests"])
    (synthetic_study / "study.json").write_text("{broken")
    assert main(["export", str(synthetic_study)]) == 2  # a clear error, exit 2


def test_ensure_admin_token_creates_a_private_token_once(tmp_path):
    import stat

    from core.study.session import check_admin_token, ensure_admin_token

    path = ensure_admin_token(tmp_path)
    token = path.read_text().strip()
    assert len(token) >= 24 and stat.S_IMODE(path.stat().st_mode) == 0o600
    assert ensure_admin_token(tmp_path).read_text().strip() == token  # kept, not replaced
    check_admin_token(tmp_path, token)
