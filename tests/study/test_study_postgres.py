"""The study on a real PostgreSQL server that the test starts itself (initdb + pg_ctl)."""

from __future__ import annotations

import asyncio
import collections
import glob
import os
import shutil
import subprocess
import tempfile
from pathlib import Path

import pytest

from core.study.session import Study, StudyService
from core.study.storage import Storage
from tests.study.study_helpers import SCHEMA_1, make_synthetic_study
from tests.study.study_server import Server, free_port
from tests.study.study_wsclient import Participant
from tests.study.test_study_websocket import check_export_exact


def _pg_bin() -> Path | None:
    for cand in sorted(glob.glob("/usr/lib/postgresql/*/bin"), reverse=True):
        if Path(cand, "initdb").exists():
            return Path(cand)
    found = shutil.which("initdb")
    return Path(found).parent if found else None


@pytest.fixture(scope="module")
def pg_url():
    bindir = _pg_bin()
    if bindir is None:
        pytest.skip("PostgreSQL binaries (initdb, pg_ctl) are not installed: "
                    "apt-get install postgresql")
    try:
        import psycopg  # noqa: F401
    except ImportError:
        pytest.skip("psycopg is not installed: pip install 'psycopg[binary]'")
    as_root = os.geteuid() == 0
    prefix: list[str] = []
    if as_root:  # postgres refuses to run as root
        if shutil.which("runuser") is None:
            pytest.skip("running as root without runuser: cannot start postgres")
        prefix = ["runuser", "-u", "postgres", "--"]
    base = Path(tempfile.mkdtemp(prefix="ppa-pg-"))
    data = base / "data"
    if as_root:
        shutil.chown(base, "postgres")
    port = free_port()
    subprocess.run(prefix + [str(bindir / "initdb"), "-D", str(data), "-A", "trust", "-U",
                             "postgres", "--no-sync"], check=True, capture_output=True)
    subprocess.run(prefix + [str(bindir / "pg_ctl"), "-D", str(data), "-l", str(base / "log"),
                             "-w", "-o", f"-p {port} -k {base} -c listen_addresses=127.0.0.1",
                             "start"], check=True, capture_output=True)
    try:
        yield f"postgresql://postgres@127.0.0.1:{port}/postgres"
    finally:
        subprocess.run(prefix + [str(bindir / "pg_ctl"), "-D", str(data), "-m", "immediate",
                                 "stop"], capture_output=True)
        shutil.rmtree(base, ignore_errors=True)


def _reset(url: str) -> None:
    import psycopg

    with psycopg.connect(url, autocommit=True) as c:
        c.execute("DROP TABLE IF EXISTS responses, events, participants, meta CASCADE")


@pytest.mark.slow
def test_two_services_share_one_postgres(pg_url, synthetic_study):
    _reset(pg_url)
    study = Study(synthetic_study)
    a, b = StudyService(study, Storage(pg_url)), StudyService(study, Storage(pg_url))
    sessions = [(a if i % 2 else b).connect()[0] for i in range(10)]
    for s in sessions:  # a group is assigned at consent
        s.consent()
    groups = collections.Counter(s.group for s in sessions)
    assert groups["prototype"] == groups["blackbox"] == 5
    for s in sessions:
        view = s.consent()
        while view.phase == "item":
            for q in view.item.questions:
                view = s.choose(view.item.id, q, 1 + (view.position % 5))
            view = s.next(view.item.id)
    rows = a.storage.responses()
    assert len(rows) == sum(sum(len(it.questions) for it in s.items) for s in sessions)
    assert len({(r["pid"], r["item"], r["question"]) for r in rows}) == len(rows)
    # resumed through the *other* service: same place (done), nothing duplicated
    s0 = sessions[0]
    other = b if s0.service is a else a
    assert other.connect(s0.pid, "wrong")[0].pid != s0.pid
    import psycopg

    with psycopg.connect(pg_url) as c, pytest.raises(psycopg.Error, match="immutable"):
        c.execute("UPDATE responses SET value = 1")
    assert a.storage.submit(s0.pid, s0.items[0].id, 0, {"safety": 5, "confidence": 5}, 0.0,
                            {"safety": 0.0, "confidence": 0.0}) is False
    assert len(a.storage.responses()) == len(rows)


@pytest.mark.slow
def test_two_servers_on_postgres_through_websockets(pg_url, tmp_path):
    _reset(pg_url)
    study_dir = make_synthetic_study(tmp_path / "study")
    s1 = Server(study_dir, free_port(), db=pg_url).start()
    s2 = Server(study_dir, free_port(), db=pg_url).start()
    try:
        parts = [Participant(lambda s=(s1 if i % 2 else s2): s.url, seed=i) for i in range(8)]

        async def main():
            await asyncio.gather(*(p.run(timeout=120) for p in parts))

        asyncio.run(main())
    finally:
        s1.stop()
        s2.stop()
    assert all(p.done and p.error is None for p in parts)
    check_export_exact(study_dir, parts, db=pg_url)
    groups = collections.Counter(p.group for p in Storage(pg_url).participants())
    assert groups["prototype"] == groups["blackbox"] == 4


@pytest.mark.slow
def test_a_schema_1_postgres_database_is_migrated_and_shares_one_code(pg_url):
    import psycopg

    _reset(pg_url)
    with psycopg.connect(pg_url, autocommit=True) as c:  # what a schema-1 server wrote
        c.execute("DROP TABLE IF EXISTS text_answers, status CASCADE")
        for sql in SCHEMA_1:
            c.execute(sql)
    a, b = Storage(pg_url), Storage(pg_url)
    assert a.participant("old01").panel == ""
    a.create_participant("new01", ("prototype",), 2, "h2", panel='{"pid": "new01"}')
    assert b.participant("new01").panel == '{"pid": "new01"}'
    assert a.study_code("FIRST") == b.study_code("SECOND") == "FIRST"
