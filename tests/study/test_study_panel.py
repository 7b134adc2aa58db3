"""Recruitment panels (#28 part 4) and participant links (#29 item 5), through viser's real
websocket protocol: a panel's ids from the link reach the export, one completion code per
study and the automatic redirect, signed links, neutral refusals, an admin-only preview."""

from __future__ import annotations

import asyncio
import csv
import json
import sqlite3
from pathlib import Path

import pytest

from core.errors import PPAError
from core.study.config import ParticipantSpec, StudyLinksConfig
from core.study.export import export
from core.study.links import links_cli, parse_ids
from core.study.session import Study, sign_pid
from core.study.storage import SCHEMA_VERSION, Storage
from ppa_viewer.study.app import StudyApp
from tests.study.study_helpers import SCHEMA_1, make_synthetic_study
from tests.study.study_server import free_port
from tests.study.study_wsclient import Participant

PROLIFIC = """[participants]
panel = "prolific"
redirect_url = "https://app.prolific.com/submissions/complete?cc={code}"
"""
NEUTRAL = "This study link is not valid"


def serve(tmp_path: Path, config: str | None = None, admin: bool = False) -> StudyApp:
    study_dir = make_synthetic_study(tmp_path / "study", config=config)
    if admin:
        (study_dir / "admin_token").write_text("sesame-admin-token\n")
    return StudyApp(Study(study_dir), Storage(study_dir / "responses.sqlite"), "127.0.0.1",
                    free_port(), 0)


def tab(app: StudyApp, link: str | None = None, **query: str) -> Participant:
    return Participant(lambda: f"ws://127.0.0.1:{app.server.get_port()}", link_pid=link,
                       query=query)


def exported(app: StudyApp, tmp_path: Path) -> tuple[list[dict], dict[str, dict]]:
    """The export's answer rows and its participants by pid."""
    csv_path, json_path, _ = export(app.service.study, app.service.storage, tmp_path / "e")
    with open(csv_path, newline="") as f:
        rows = list(csv.DictReader(f))
    parts = {p["pid"]: p for p in json.loads(json_path.read_text())["participants"]}
    return rows, parts


async def refused(p: Participant) -> str:
    await p.open()
    assert await p.pump(lambda: p.title() == "Cannot continue"), p.title()
    text = p.text()
    await p.ws.close()
    return text


# -- #28 part 4: panels ----------------------------------------------------------------------
def test_a_prolific_link_reaches_the_export_with_one_code_and_a_redirect(tmp_path):
    app = serve(tmp_path, PROLIFIC)
    links_cli(StudyLinksConfig(app.service.study.root, count=1))  # a secret: still unsigned
    app.stop()
    app = StudyApp(app.service.study, app.service.storage, "127.0.0.1", free_port(), 0)
    assert not app.service.signed_links  # a panel's ids carry no signature
    try:
        ids = [("5f0c6e1a2b3c4d5e6f708192", "study-A", "sess-1"),
               ("5f0c6e1a2b3c4d5e6f708193", "study-A", "sess-2")]
        parts = [tab(app, PROLIFIC_PID=pid, STUDY_ID=st, SESSION_ID=se) for pid, st, se in ids]

        async def main() -> list[str]:
            await asyncio.gather(*(p.run(120) for p in parts))
            again = tab(app, PROLIFIC_PID=ids[0][0], STUDY_ID="study-A", SESSION_ID="sess-1")
            again.storage = dict(parts[0].storage)  # the same browser comes back
            await again.open()
            assert await again.pump(lambda: any("location.assign" in s for s in again.scripts))
            await again.ws.close()
            return [s for s in again.scripts if "location.assign" in s]

        redirects = asyncio.run(main())
        assert all(p.done and p.error is None for p in parts), [p.error for p in parts]
        rows, by_pid = exported(app, tmp_path)
        code = app.service.storage.study_code("unused")
        assert f"https://app.prolific.com/submissions/complete?cc={code}" in redirects[0]
        for pid, st, se in ids:
            assert by_pid[pid]["prolific_pid"] == pid and by_pid[pid]["study_id"] == st
            assert by_pid[pid]["session_id"] == se
            assert by_pid[pid]["completion_code"] == code  # one code per study
            mine = [r for r in rows if r["pid"] == pid]
            assert mine and all(r["prolific_pid"] == pid and r["session_id"] == se for r in mine)
    finally:
        app.stop()


def test_the_mturk_preset_reads_worker_hit_and_assignment(tmp_path):
    app = serve(tmp_path, '[participants]\npanel = "mturk"\n')
    try:
        p = tab(app, workerId="A1B2C3D4E5", hitId="HIT9", assignmentId="ASG7",
                pid="ignored01")  # ?pid= is not this study's parameter
        asyncio.run(p.run(120))
        assert p.done and p.pid == "A1B2C3D4E5"
        _, by_pid = exported(app, tmp_path)
        assert {k: by_pid["A1B2C3D4E5"][k] for k in ("prolific_pid", "study_id", "session_id")} \
            == {"prolific_pid": "A1B2C3D4E5", "study_id": "HIT9", "session_id": "ASG7"}
    finally:
        app.stop()


@pytest.mark.parametrize("table, error", [
    ({"panel": "qualtrics"}, "[participants] panel: expected one of ['mturk', 'prolific', "
                             "'sona'] or empty, found 'qualtrics'"),
    ({"id_params": {"study": "STUDY_ID"}}, "[participants] id_params: expected a table with a "
                                           "pid key"),
    ({"id_params": {"pid": "PROLIFIC_PID", "worker": "x"}}, "[participants] id_params.worker: "
                                                            "expected keys among"),
    ({"id_params": {"pid": "a b"}}, "[participants] id_params.pid: expected a URL parameter "
                                    "name"),
    ({"id_params": {"pid": "sig"}}, "[participants] id_params.pid: expected a URL parameter"),
    ({"id_params": {"pid": "x", "study": "x"}}, "[participants] id_params: expected a "
                                                "different parameter for each id"),
    ({"signed_links": "yes"}, "[participants] signed_links: expected true, false or \"auto\""),
])
def test_a_bad_panel_config_is_refused_with_one_clear_error(table, error):
    with pytest.raises(PPAError) as e:
        ParticipantSpec.from_dict(table, "study.toml")
    assert error in str(e.value) and str(e.value).count("expected") == 1


def test_custom_id_params_override_the_preset():
    spec = ParticipantSpec.from_dict({"panel": "prolific", "id_params": {"pid": "uid"}})
    assert spec.link_params() == {"pid": "uid"}
    assert ParticipantSpec.from_dict({"panel": "sona"}).link_params() == {"pid": "id"}


def test_a_schema_1_database_is_migrated(tmp_path):
    db = tmp_path / "old.sqlite"
    with sqlite3.connect(db) as c:  # what a schema-1 server wrote
        for sql in SCHEMA_1:
            c.execute(sql)
    s = Storage(db)
    assert s.participant("old01").panel == ""
    s.create_participant("new01", ("prototype",), 2, "h2", panel='{"pid": "new01"}')
    assert s.participant("new01").panel == '{"pid": "new01"}'
    s.close()
    with sqlite3.connect(db) as c:
        assert c.execute("SELECT value FROM meta WHERE key='schema'").fetchone()[0] \
            == str(SCHEMA_VERSION)


# -- #29 item 5: signed links ----------------------------------------------------------------
def test_links_cli_writes_signed_links_and_keeps_the_secret_out_of_the_export(tmp_path):
    study_dir = make_synthetic_study(tmp_path / "study")
    msg = links_cli(StudyLinksConfig(study_dir, ids="P001..P040",
                                     base_url="https://study.example.org/"))
    assert "40 signed links" in msg
    secret_file = study_dir / "link_secret"
    assert secret_file.stat().st_mode & 0o077 == 0
    secret = secret_file.read_bytes().strip()
    with open(study_dir / "links.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    assert [r["pid"] for r in rows] == [f"P{i:03d}" for i in range(1, 41)]
    assert rows[2]["link"] == f"https://study.example.org/?pid=P003&sig={sign_pid(secret, 'P003')}"
    links_cli(StudyLinksConfig(study_dir, count=3, out=tmp_path / "r.csv"))
    assert len((tmp_path / "r.csv").read_text().splitlines()) == 4
    assert secret_file.read_bytes().strip() == secret  # made once
    csv_path, json_path, _ = export(Study(study_dir), Storage(study_dir / "responses.sqlite"),
                                    tmp_path / "e")
    written = list(tmp_path.glob("e*"))
    assert csv_path in written and json_path in written
    for out in written:
        assert secret.decode() not in out.read_text()
    with pytest.raises(PPAError, match="--ids"):
        parse_ids("", 0)
    with pytest.raises(PPAError, match="is not 1-64"):
        parse_ids("P1,a b")


def test_signed_links_refuse_unsigned_forged_and_taken_ids_neutrally(tmp_path):
    app = serve(tmp_path)
    study_dir = app.service.study.root
    links_cli(StudyLinksConfig(study_dir, ids="P001..P004"))
    app.stop()
    app = StudyApp(Study(study_dir), Storage(study_dir / "responses.sqlite"), "127.0.0.1",
                   free_port(), 0)  # a restart: the study now signs its links
    secret = (study_dir / "link_secret").read_bytes().strip()
    assert app.service.signed_links
    try:
        async def main() -> list[str]:
            good = tab(app, "P003", sig=sign_pid(secret, "P003"))
            await good.open()
            assert await good.pump(lambda: good.title() == "Welcome" and good.button("I agree"))
            await good.click(good.button("I agree")["uuid"])
            assert await good.pump(lambda: good.title() == "Instructions")
            texts = [await refused(tab(app, "P003")),  # no signature
                     await refused(tab(app, "P003", sig="0" * 32)),  # forged
                     await refused(tab(app, "victim01", sig=sign_pid(secret, "P003"))),
                     await refused(tab(app, "P003", sig=sign_pid(secret, "P003")))]  # taken
            again = tab(app, "P003", sig=sign_pid(secret, "P003"))  # the same browser
            again.storage = dict(good.storage)
            await again.open()
            assert await again.pump(lambda: again.title() == "Instructions")
            for p in (good, again):
                await p.ws.close()
            return texts

        texts = asyncio.run(main())
        assert len(set(texts)) == 1 and NEUTRAL in texts[0]  # one text for every refusal
        assert "P003" not in texts[0] and "victim01" not in texts[0]
        assert [p.pid for p in app.service.storage.participants()] == ["P003"]
    finally:
        app.stop()


def test_an_unsigned_study_never_names_a_taken_id(tmp_path):
    app = serve(tmp_path)
    assert not app.service.signed_links  # no link_secret: ?pid= as before
    try:
        async def main() -> str:
            first = tab(app, "victim01")
            await first.open()
            assert await first.pump(lambda: first.title() == "Welcome" and first.button("I agree"))
            await first.click(first.button("I agree")["uuid"])
            assert await first.pump(lambda: first.title() == "Instructions")
            text = await refused(tab(app, "victim01"))
            await first.ws.close()
            return text

        text = asyncio.run(main())
        assert NEUTRAL in text and "victim01" not in text and "started" not in text
    finally:
        app.stop()


def test_signed_links_true_makes_the_secret_and_refuses_unsigned(tmp_path):
    app = serve(tmp_path, "[participants]\nsigned_links = true\n")
    try:
        assert (app.service.study.root / "link_secret").is_file() and app.service.signed_links
        assert NEUTRAL in asyncio.run(refused(tab(app, "P001")))
    finally:
        app.stop()


def test_a_preview_needs_the_admin_token(tmp_path):
    app = serve(tmp_path, admin=True)
    try:
        async def main() -> tuple[str, str, str]:
            out = []
            for query in ({"preview": "prototype"}, {"preview": "prototype", "admin": "wrong"},
                          {"preview": "prototype", "admin": "sesame-admin-token"}):
                p = tab(app, **query)
                await p.open()
                assert await p.pump(lambda p=p: p.title() in ("Preview", "Welcome — preview"))
                out.append(p.title() + "\n" + p.text())
                await p.ws.close()
            return tuple(out)

        none, wrong, right = asyncio.run(main())
        assert none.startswith("Preview\n") and "admin token" in none and wrong == none
        assert right.startswith("Welcome — preview")
    finally:
        app.stop()
