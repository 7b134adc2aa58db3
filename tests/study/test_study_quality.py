"""Issue #28 parts 5 and 6 without a browser: a clip rated only once it played (the server
checks the play-through against the clip's length), replays in the export, speeders and
straight-liners flagged (planted by ``ppa study simulate``), and the ethics: erasure on request
(a real delete, an audit row, the export empty of that participant), the consent text's
version per consent, the export without withdrawn participants by default."""

from __future__ import annotations

import csv
import io
import json
import sqlite3
import time
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from core.errors import PPAError
from core.study.assignment import block_group
from core.study.clips import gif_seconds
from core.study.codebook import PARTICIPANTS, text_version
from core.study.export import export
from core.study.quality import QualitySpec, quality_flags
from core.study.session import InvalidInput, Study, StudyService
from core.study.storage import Storage
from ppa_viewer.cli import main
from tests.study.study_helpers import make_synthetic_study
from tests.study.test_study_postgres import pg_url  # noqa: F401  (the PostgreSQL fixture)

SHIPPED = Path(__file__).resolve().parents[2] / "assets" / "study" / "carracing"


def pil_seconds(data: bytes) -> float:
    """The naive twin of :func:`gif_seconds`: PIL's frame durations, a browser's minimum."""
    im = Image.open(io.BytesIO(data))
    total = 0
    for k in range(im.n_frames):
        im.seek(k)
        ms = im.info.get("duration", 0)
        total += ms if ms >= 20 else 100
    return total / 1000.0


def test_a_clips_length_is_its_frames_delays_as_a_browser_plays_them():
    for clip in sorted((SHIPPED / "clips").glob("*.gif"))[:6]:
        data = clip.read_bytes()
        assert gif_seconds(data) == pytest.approx(pil_seconds(data)), clip
    frames = [Image.fromarray(np.full((8, 8, 3), 40 * k, np.uint8)) for k in range(4)]
    buf = io.BytesIO()
    frames[0].save(buf, format="GIF", save_all=True, append_images=frames[1:],
                   duration=[0, 10, 50, 370])  # 0 and 10 ms: a browser shows 100 ms
    data = buf.getvalue()
    assert gif_seconds(data) == pytest.approx(pil_seconds(data)) == pytest.approx(0.62)
    with pytest.raises(PPAError, match=r"^x\.gif is not a GIF \(it starts b'\\x89PNG"):
        gif_seconds((SHIPPED / "clips" / "s01_last.png").read_bytes(), "x.gif")
    with pytest.raises(PPAError, match="the GIF ends early"):
        gif_seconds(data[:40])


def gated_study(tmp_path: Path) -> Path:
    return make_synthetic_study(tmp_path / "study", practice=True, require_play=True)


def to_first_clip(svc: StudyService):
    s, _ = svc.connect()
    view = s.consent()
    view = s.next(view.item.id)  # the instructions
    assert view.item.kind == "practice"
    return s, view


def test_a_clip_is_rated_only_once_the_page_reported_it_played(tmp_path):
    svc = StudyService(Study(gated_study(tmp_path)), Storage(tmp_path / "db.sqlite"))
    s, view = to_first_clip(svc)
    length = svc.clip_seconds(view.item.data["clip"])
    assert length == pytest.approx(pil_seconds((svc.study.root / "clips/practice.gif")
                                               .read_bytes())) == pytest.approx(1.44)
    assert view.played is False
    with pytest.raises(InvalidInput, match="^please watch the clip to its end before rating$"):
        s.choose("practice", "safety", 4)  # a crafted message: refused, nothing stored
    with pytest.raises(InvalidInput, match=r"^the clip of page 'practice' has not played to "
                                           r"its end yet \(1\.44 s\)$"):
        s.played("practice")  # a report sooner than the clip's length: refused
    assert [e[2] for e in svc.storage.events(s.pid, "practice")] == ["shown"]
    s.replayed("practice")
    with pytest.raises(InvalidInput, match="is not the current page"):
        s.played("s01")
    time.sleep(length)
    assert s.played("practice").played is True
    s.played("practice")  # again (a replay's timer): logged once
    s.replayed("practice")
    for q in ("safety", "confidence"):
        view = s.choose("practice", q, 4)
    view = s.next("practice")
    assert view.item.kind == "scenario" and view.played is False
    kinds = [e[2] for e in svc.storage.events(s.pid, "practice")]
    assert kinds.count("played") == 1 and kinds.count("replay") == 2
    instructions = s.items[0]
    assert instructions.kind == "instructions"
    with pytest.raises(InvalidInput, match="is not the current page"):
        s.replayed(instructions.id)
    rows = [r for r in _export(svc, tmp_path)[0] if r["item"] == "practice"]
    assert {r["replays"] for r in rows} == {"2"}  # on both rows of the page


def test_the_shipped_study_asks_for_the_play_through():
    assert Study(SHIPPED).flow.require_play is True


def _export(svc: StudyService, tmp_path: Path, **kw) -> tuple[list[dict], list[dict], dict]:
    csv_path, json_path, _ = export(svc.study, svc.storage, tmp_path / "export" / "r", **kw)
    with csv_path.open(newline="") as f:
        rows = list(csv.DictReader(f))
    with csv_path.with_name("r_participants.csv").open(newline="") as f:
        parts = list(csv.DictReader(f))
    return rows, parts, json.loads(json_path.read_text())


def finish(svc: StudyService, value: int = 3):
    """A participant through every page (ratings ``value``, one optional answer)."""
    s, _ = svc.connect()
    view = s.consent()
    while view.phase == "item":
        for q in view.item.questions:
            s.choose(view.item.id, q, value)
        extra = {"comment": "mine"} if view.item.kind == "questions" else \
            RIGHT if view.item.kind == "comprehension" else None
        view = s.next(view.item.id, extra)
    assert view.phase == "done"
    return s


def check_erasure(svc: StudyService, tmp_path: Path) -> None:
    """Four participants finish; the second erases themself from the debrief and the third is
    erased by the organiser: nothing of them is left but the audit rows."""
    store = svc.storage
    done = [finish(svc, v) for v in (2, 3, 4, 5)]
    kept_answers = [r for r in store.responses() if r["pid"] not in (done[1].pid, done[2].pid)]
    assert done[1].erase().phase == "erased"
    t = time.time()
    svc.erase(done[2].pid)
    with pytest.raises(InvalidInput, match=rf"^no participant '{done[2].pid}'$"):
        svc.erase(done[2].pid)  # once
    gone = {done[1].pid, done[2].pid}
    assert [e["pid"] for e in store.erasures()] == [done[1].pid, done[2].pid]
    assert [e["requested_by"] for e in store.erasures()] == ["participant", "organiser"]
    assert store.erasures()[1]["erased"] == pytest.approx(t, abs=5)
    assert store.responses() == kept_answers
    assert not gone & {p.pid for p in store.participants()}
    assert not gone & {e[0] for e in store.events()}
    assert not gone & {a["pid"] for a in store.text_answers()}
    assert done[1].view().phase == "erased" and done[2].view().phase == "erased"
    with pytest.raises(InvalidInput):
        done[1].choose(done[1].items[1].id, "safety", 1)
    rows, parts, doc = _export(svc, tmp_path, include_withdrawn=True)
    assert rows and not gone & {r["pid"] for r in rows}
    assert not gone & {p["pid"] for p in parts}
    assert not any(g in json.dumps(doc["responses"]) + json.dumps(doc["participants"])
                   + json.dumps(doc["optional_answers"]) for g in gone)
    assert doc["meta"]["erased"] == 2
    # their own browser (its token) is told; anyone else learns nothing of the id
    assert svc.connect(done[1].pid, done[1].token)[0].view().phase == "erased"
    assert svc.connect(done[1].pid, "forged-token")[0].view().phase == "consent"
    # the erased ids are taken for good; the schedule keeps their places
    again, _ = svc.connect(link_pid=done[1].pid)
    with pytest.raises(InvalidInput):
        again.consent()
    nxt = finish(svc)
    seed = store.assignment()["seed"]
    assert nxt.group == block_group(4, ("prototype", "blackbox"), seed)
    # deleting anyone else's answers is refused by the database itself
    with pytest.raises(Exception, match="immutable"):
        with store.transaction() as cur:
            cur.execute(store._q("DELETE FROM responses WHERE pid = ?"), (done[0].pid,))
    assert len(store.responses()) > len(kept_answers)


def test_erasure_deletes_a_participant_for_good_on_sqlite(tmp_path):
    svc = StudyService(Study(make_synthetic_study(tmp_path / "study")),
                       Storage(tmp_path / "db.sqlite"))
    check_erasure(svc, tmp_path)
    with sqlite3.connect(tmp_path / "db.sqlite") as c, pytest.raises(sqlite3.DatabaseError,
                                                                     match="immutable"):
        c.execute("DELETE FROM text_answers")


@pytest.mark.slow
def test_erasure_deletes_a_participant_for_good_on_postgres(pg_url, tmp_path):  # noqa: F811
    import psycopg

    with psycopg.connect(pg_url, autocommit=True) as c:
        c.execute("DROP TABLE IF EXISTS responses, events, text_answers, status, erasures, "
                  "participants, meta CASCADE")
    svc = StudyService(Study(make_synthetic_study(tmp_path / "study")), Storage(pg_url))
    check_erasure(svc, tmp_path)
    with psycopg.connect(pg_url) as c, pytest.raises(psycopg.Error, match="immutable"):
        c.execute("DELETE FROM text_answers")


def test_a_schema_2_database_gains_consent_versions_and_erasures(tmp_path):
    path = tmp_path / "old.sqlite"
    with sqlite3.connect(path) as c:  # what a schema-2 server wrote (no erasures, old triggers)
        c.executescript("""
          CREATE TABLE meta (key TEXT PRIMARY KEY, value TEXT NOT NULL);
          INSERT INTO meta VALUES ('schema', '2');
          CREATE TABLE participants (pid TEXT PRIMARY KEY, grp TEXT NOT NULL,
            seed BIGINT NOT NULL, token_hash TEXT NOT NULL, created DOUBLE PRECISION NOT NULL,
            consented DOUBLE PRECISION, finished DOUBLE PRECISION,
            panel TEXT NOT NULL DEFAULT '');
          INSERT INTO participants VALUES ('old01', 'blackbox', 1, 'h', 1.0, 1.0, NULL, '');
          CREATE TABLE responses (id INTEGER PRIMARY KEY AUTOINCREMENT, pid TEXT NOT NULL
            REFERENCES participants(pid), item TEXT NOT NULL, question TEXT NOT NULL,
            value INTEGER NOT NULL, position INTEGER NOT NULL, shown_at DOUBLE PRECISION
            NOT NULL, answered_at DOUBLE PRECISION NOT NULL, submitted_at DOUBLE PRECISION
            NOT NULL, UNIQUE (pid, item, question));
          INSERT INTO responses VALUES (1, 'old01', 's01', 'safety', 3, 0, 1, 1, 1);
          CREATE TRIGGER responses_no_delete BEFORE DELETE ON responses
            BEGIN SELECT RAISE(ABORT, 'responses are immutable'); END;""")
    store = Storage(path)
    assert store.participant("old01").consent_version == ""
    assert store.erase("old01", "organiser") is True
    assert store.responses() == [] and [e["pid"] for e in store.erasures()] == ["old01"]


def test_the_consent_texts_version_is_stored_with_each_consent(tmp_path):
    root = make_synthetic_study(tmp_path / "study")
    store = Storage(tmp_path / "db.sqlite")
    first = finish(StudyService(Study(root), store))
    (root / "study.toml").write_text('[participants]\nrequire_play = false\ncomprehension = []\n'
                                     'consent = "A new consent text, {minutes} minutes."\n')
    study = Study(root)
    second = finish(StudyService(study, store))
    v1, v2 = text_version(Study(SHIPPED).flow.consent), text_version(study.flow.consent)
    assert v1 != v2 and v2 == text_version("A new consent text, {minutes} minutes.")
    assert store.participant(first.pid).consent_version == v1
    assert store.participant(second.pid).consent_version == v2
    _, parts, doc = _export(StudyService(study, store), tmp_path)
    assert {p["pid"]: p["consent_version"] for p in parts} == {first.pid: v1, second.pid: v2}
    assert doc["meta"]["consent_version"] == v2  # the text in force at export
    assert "consent_version" in PARTICIPANTS


def test_the_export_leaves_withdrawn_participants_out_unless_asked(tmp_path, capsys):
    root = make_synthetic_study(tmp_path / "study")
    svc = StudyService(Study(root), Storage(root / "responses.sqlite"))
    a, b = finish(svc), finish(svc)
    svc.withdraw(b.pid)
    rows, parts, doc = _export(svc, tmp_path)
    assert {r["pid"] for r in rows} == {p["pid"] for p in parts} == {a.pid}
    assert doc["meta"]["withdrawn_left_out"] == 1 and doc["meta"]["withdrawn_included"] is False
    rows, parts, _ = _export(svc, tmp_path, include_withdrawn=True)
    assert {r["pid"] for r in rows} == {a.pid, b.pid}
    assert {p["pid"]: p["withdrawn"] for p in parts} == {a.pid: "False", b.pid: "True"}
    assert main(["study", "export", str(root)]) == 0
    with (root / "export" / "responses_participants.csv").open(newline="") as f:
        assert [p["pid"] for p in csv.DictReader(f)] == [a.pid]
    assert main(["study", "export", str(root), "--include-withdrawn"]) == 0
    with (root / "export" / "responses_participants.csv").open(newline="") as f:
        assert sorted(p["pid"] for p in csv.DictReader(f)) == sorted([a.pid, b.pid])


def naive_flags(pages: list[dict], spec: QualitySpec) -> dict[str, tuple[bool, bool]]:
    """The flags from their definitions, one participant at a time."""
    time_of: dict[str, dict[float, float]] = {}
    safety: dict[str, list[float]] = {}
    done: dict[str, bool] = {}
    for r in pages:
        time_of.setdefault(r["participant"], {})[r["position"]] = r["response_time_s"]
        done[r["participant"]] = done.get(r["participant"], True) and r["completed"]
        if r["safety"] == r["safety"]:  # not NaN
            safety.setdefault(r["participant"], []).append(r["safety"])
    total = {p: sum(t.values()) for p, t in time_of.items()}
    median = float(np.median([total[p] for p in total if done[p]]))
    out = {}
    for p in total:
        vals = safety.get(p, [])
        top = max((vals.count(v) for v in set(vals)), default=0)
        liner = len(vals) >= spec.min_pages and top / len(vals) >= spec.straight_line_share
        out[p] = (done[p] and total[p] < spec.speeder_fraction * median, liner)
    return out


def test_speeders_and_straight_liners_planted_by_simulate_are_flagged_and_left_out(tmp_path):
    sim = tmp_path / "sim"
    assert main(["study", "simulate", "--out", str(sim), "--participants", "60", "--seed", "3",
                 "--speeders", "0.1", "--straight-liners", "0.1", "--incomplete", "0",
                 "--attention-fail", "0"]) == 0
    planted = json.loads((sim / "truth.json").read_text())["planted"]
    assert len(planted["speeders"]) >= 3 and len(planted["straight_liners"]) >= 3
    out = tmp_path / "a"
    assert main(["study", "analyze", str(sim / "responses.csv"), "--out", str(out),
                 "--no-plots", "--no-mixed-model"]) == 0
    ex = json.loads((out / "analysis.json").read_text())["exclusion"]
    assert ex["excluded_ids"]["speeders"] == sorted(planted["speeders"])
    assert ex["excluded_ids"]["straight_liners"] == sorted(planted["straight_liners"])
    both = set(planted["speeders"]) | set(planted["straight_liners"])
    assert ex["excluded"] == len(both) and ex["analysed"] == 60 - len(both)
    assert ex["quality"]["speeder_fraction"] == 0.5
    assert ex["reasons"][planted["speeders"][0]][-1 if planted["speeders"][0] not in
                                                 planted["straight_liners"] else 0] == "speeder"
    # the vectorised flags equal the naive ones
    import pandas as pd

    table = pd.read_csv(sim / "responses.csv")
    pages = table[["participant", "position", "response_time_s", "completed"]].copy()
    pages["safety"] = table["rating"].where(table["page_kind"] == "safety").astype(float)
    spec = QualitySpec(straight_line_share=0.8)
    got = quality_flags(pages, spec)
    want = naive_flags(pages.to_dict("records"), spec)
    assert {p: (bool(r.speeder), bool(r.straight_liner)) for p, r in got.iterrows()} == want
    # --no-exclude analyses them
    assert main(["study", "analyze", str(sim / "responses.csv"), "--out", str(out),
                 "--no-plots", "--no-mixed-model", "--no-exclude"]) == 0
    assert json.loads((out / "analysis.json").read_text())["exclusion"]["analysed"] == 60


def test_quality_thresholds_are_checked_with_a_clear_error(tmp_path):
    with pytest.raises(PPAError, match=r"^x\.toml: \[quality\] speeder_fraction: expected a "
                                       r"number in \[0, 1\), found 1\.5$"):
        QualitySpec.from_dict({"speeder_fraction": 1.5}, "x.toml")
    with pytest.raises(PPAError, match=r"^x\.toml: \[quality\] unknown keys \['speed'\]"):
        QualitySpec.from_dict({"speed": 1}, "x.toml")
    root = make_synthetic_study(tmp_path / "study",
                                config="[quality]\nstraight_line_share = 0.9\n")
    assert Study(root).quality.straight_line_share == 0.9


def comprehension_study(tmp_path: Path, retries: int = 1) -> StudyService:
    root = make_synthetic_study(tmp_path / "study", comprehension=True,
                                config=f"[participants]\ncomprehension_retries = {retries}\n")
    return StudyService(Study(root), Storage(tmp_path / "db.sqlite"))


RIGHT = {"what_to_rate": "Whether the car will drive safely in the next few seconds",
         "safely_means": "The car stays on the grey road and hits nothing"}


def to_check(svc: StudyService):
    s, _ = svc.connect()
    view = s.next(s.consent().item.id)  # the instructions
    assert view.item.kind == "comprehension" and view.attempts == 0
    return s


def test_the_comprehension_check_passes_right_answers_and_stores_them(tmp_path):
    svc = comprehension_study(tmp_path)
    s = to_check(svc)
    with pytest.raises(InvalidInput, match=r"^please answer every question before Next "
                                           r"\(missing: safely_means\)$"):
        s.next("comprehension", {"what_to_rate": RIGHT["what_to_rate"]})
    with pytest.raises(InvalidInput, match="^'Fast' is not an option of 'what_to_rate'$"):
        s.next("comprehension", {**RIGHT, "what_to_rate": "Fast"})
    assert [e[2] for e in svc.storage.events(s.pid, "comprehension")] == ["shown"]  # no try
    view = s.next("comprehension", RIGHT)
    assert view.item.kind == "scenario"
    assert {(a["item"], a["question"], a["value"]) for a in svc.storage.text_answers()} == {
        ("comprehension", q, v) for q, v in RIGHT.items()}


def test_a_wrong_comprehension_try_comes_back_once_then_the_participant_is_excluded(tmp_path):
    svc = comprehension_study(tmp_path)
    a = to_check(svc)
    view = a.next("comprehension", {**RIGHT, "safely_means": "The car goes as fast as it can"})
    assert view.item.kind == "comprehension" and view.attempts == 1  # retry, once
    assert a.next("comprehension", RIGHT).item.kind == "scenario"  # passed on the retry
    b = to_check(svc)
    wrong = {"what_to_rate": "How realistic the pictures look",
             "safely_means": "The car stops before every turn"}
    assert b.next("comprehension", wrong).attempts == 1
    view = b.next("comprehension", wrong)
    assert view.phase == "excluded" and view.item is None
    with pytest.raises(InvalidInput, match="^the study has ended for you"):
        b.choose(b.items[2].id, "safety", 3)
    assert svc.storage.status(b.pid)["excluded"] == "comprehension"
    tries = [e[5] for e in svc.storage.events(b.pid, "comprehension") if e[2] == "comprehension"]
    assert tries == [2, 2]  # each try logged with its count of wrong answers
    _, parts, _ = _export(svc, tmp_path)
    got = {p["pid"]: (p["excluded"], p["comprehension_wrong_tries"]) for p in parts}
    assert got == {a.pid: ("", "1"), b.pid: ("comprehension", "2")}
    # two retries allowed: the same two wrong tries do not exclude
    svc2 = comprehension_study(tmp_path / "two", retries=2)
    c = to_check(svc2)
    c.next("comprehension", wrong)
    assert c.next("comprehension", wrong).phase == "item"


def test_comprehension_questions_in_the_config_are_checked_with_a_clear_error(tmp_path):
    from core.study.config import ParticipantSpec

    bad = [{"id": "q", "text": "Which?", "options": ["a", "b"], "answer": 2}]
    with pytest.raises(PPAError, match=r"^study config x\.toml: \[participants\] "
                                       r"comprehension\[0\]\.answer: expected the index of the "
                                       r"right option, 0\.\.1, found 2$"):
        ParticipantSpec.from_dict({"comprehension": bad}, "x.toml")
    spec = ParticipantSpec.from_dict({"comprehension": [dict(bad[0], answer=1)]})
    assert spec.comprehension[0].options[spec.comprehension[0].answer] == "b"
    assert len(ParticipantSpec().comprehension) == 2  # on by default


def test_ppa_study_analyze_counts_who_failed_the_comprehension_check(tmp_path, capsys):
    svc = comprehension_study(tmp_path)
    for _ in range(4):
        finish(svc, 2)  # (2: the attention check's answer)
    b = to_check(svc)
    wrong = {"what_to_rate": "How realistic the pictures look",
             "safely_means": "The car stops before every turn"}
    b.next("comprehension", wrong)
    assert b.next("comprehension", wrong).phase == "excluded"
    out = tmp_path / "analysis"
    assert main(["study", "analyze", str(svc.study.root), "--db", str(tmp_path / "db.sqlite"),
                 "--out", str(out), "--no-plots", "--no-mixed-model"]) == 0
    assert "1 failed the check of the instructions" in capsys.readouterr().out
    ex = json.loads((out / "analysis.json").read_text())["exclusion"]
    assert ex["reasons"] == {b.pid: ["failed_comprehension"]}
    assert (ex["participants_in_export"], ex["excluded"], ex["analysed"]) == (5, 1, 4)
