"""Faults a study server meets (issue #18): a full disk, a read-only database, missing or
escaping study files, a read-only study folder, exports without a database, shared
recruitment links. Storage faults are injected at the connection, since tests run as root
(where chmod does not stop writes) and a tiny tmpfs is not available."""

from __future__ import annotations

import itertools
import json
import os
import sqlite3
import stat
from collections.abc import Callable
from pathlib import Path

import pytest

from core.study.session import InvalidInput, Study, StudyFileError, StudyService
from core.study.storage import Storage, StorageError
from tests.study.study_helpers import first_rated

FULL = "database or disk is full"


class FaultyConnection:
    """An sqlite3 connection whose statements fail, as on a full disk, while ``fail(sql)``."""

    def __init__(self, conn: sqlite3.Connection):
        self._conn = conn
        self.fail: Callable[[str], bool] | None = None

    def cursor(self) -> _FaultyCursor:
        return _FaultyCursor(self._conn.cursor(), self)

    def __getattr__(self, name: str):
        return getattr(self._conn, name)


class _FaultyCursor:
    def __init__(self, cur: sqlite3.Cursor, owner: FaultyConnection):
        self._cur, self._owner = cur, owner

    def execute(self, sql: str, params=()):
        if self._owner.fail is not None and self._owner.fail(sql.strip()):
            raise sqlite3.OperationalError(FULL)
        self._cur.execute(sql, params)
        return self

    def __getattr__(self, name: str):
        return getattr(self._cur, name)


def writes(sql: str) -> bool:
    return sql.upper().startswith(("INSERT", "UPDATE", "DELETE"))


def nth_response_insert(n: int) -> Callable[[str], bool]:
    """Fail the ``n``-th (0-based) INSERT INTO responses and every later one."""
    count = itertools.count()
    return lambda sql: sql.startswith("INSERT INTO responses") and next(count) >= n


def faulty_service(study_dir: Path) -> tuple[StudyService, FaultyConnection]:
    storage = Storage(study_dir / "responses.sqlite")
    conn = FaultyConnection(storage._conn)
    storage._conn = conn  # type: ignore[assignment]
    return StudyService(Study(study_dir), storage), conn


def serve_main(*args: str) -> int:
    from ppa_viewer.study.__main__ import main

    return main(["serve", *args, "--port", "0", "--admin-port", "0"])


def one_line_error(capsys) -> str:
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "Traceback" not in err[0], err
    return err[0]


# -- finding 3: storage failures are errors, whole transactions or nothing -------------------------
def test_full_disk_is_a_storage_error_and_nothing_is_half_written(synthetic_study):
    service, conn = faulty_service(synthetic_study)
    s, _ = service.connect(link_pid="disk")
    conn.fail = writes
    with pytest.raises(StorageError, match=FULL):  # consent on a full disk: no participant
        s.consent()
    assert service.storage.participants() == []
    conn.fail = None
    item = first_rated(s)
    conn.fail = writes
    with pytest.raises(StorageError, match=FULL):
        s.choose(item.id, "safety", 4)
    conn.fail = None
    assert [e for e in service.storage.events("disk") if e[2] == "choose"] == []
    s.choose(item.id, "safety", 4)
    s.choose(item.id, "confidence", 2)
    for fail in (nth_response_insert(1), lambda sql: sql == "COMMIT"):
        conn.fail = fail  # the second answer of the page, then the commit itself, fail
        with pytest.raises(StorageError, match=FULL):
            s.next(item.id)
        conn.fail = None
        assert service.storage.responses() == []  # the first answer was rolled back too
        assert s.view().item.id == item.id  # still on the page, drafts kept
    assert s.next(item.id).position == s.items.index(item) + 1  # the retry stores it once
    assert [(r["question"], r["value"]) for r in service.storage.responses()] == [
        ("safety", 4), ("confidence", 2)]


def test_failed_reads_are_storage_errors_too(synthetic_study):
    service, conn = faulty_service(synthetic_study)
    conn.fail = lambda sql: True
    with pytest.raises(StorageError):
        service.connect(link_pid="reader")
    with pytest.raises(StorageError):
        service.progress()


def test_read_only_database_refused_at_start(synthetic_study, capsys):
    db = synthetic_study / "responses.sqlite"
    Storage(db).close()
    assert serve_main(str(synthetic_study), "--db", f"file:{db}?mode=ro") == 2
    assert "read-only" in one_line_error(capsys)
    with pytest.raises(StorageError, match="read-only"):
        Storage(f"file:{db}?mode=ro", writable=True)
    Storage(f"file:{db}?mode=ro").close()  # reading (export, analyze) still works
    if os.geteuid() != 0:  # where permissions bind (CI as a user): the file itself
        db.chmod(0o444)
        assert serve_main(str(synthetic_study)) == 2
        assert "read-only" in one_line_error(capsys)


# -- finding 4: the study is validated whole before a port opens -----------------------------------
def _edit(study_dir: Path, fn) -> None:
    doc = json.loads((study_dir / "study.json").read_text())
    fn(doc)
    (study_dir / "study.json").write_text(json.dumps(doc))


@pytest.mark.parametrize("case", ["missing clip", "missing prototype", "outside", "absolute",
                                  "symlink out", "directory"])
def test_study_files_checked_at_start(synthetic_study, tmp_path, capsys, case):
    outside = tmp_path / "outside.gif"
    outside.write_bytes((synthetic_study / "clips" / "s01.gif").read_bytes())
    if case == "missing clip":
        (synthetic_study / "clips" / "s02.gif").unlink()
        name = "clips/s02.gif"
    elif case == "missing prototype":
        (synthetic_study / "prototypes" / "p02.jpg").unlink()
        name = "prototypes/p02.jpg"
    elif case == "outside":
        name = "../outside.gif"
        _edit(synthetic_study, lambda d: d["scenarios"][1].update(clip=name))
    elif case == "absolute":
        name = str(outside)
        _edit(synthetic_study, lambda d: d["scenarios"][1].update(clip=name))
    elif case == "symlink out":
        (synthetic_study / "clips" / "s02.gif").unlink()
        (synthetic_study / "clips" / "s02.gif").symlink_to(outside)
        name = "clips/s02.gif"
    else:
        (synthetic_study / "clips" / "s02.gif").unlink()
        (synthetic_study / "clips" / "s02.gif").mkdir()
        name = "clips/s02.gif"
    with pytest.raises(StudyFileError, match="does not exist|leaves"):
        Study(synthetic_study)
    assert serve_main(str(synthetic_study)) == 2
    line = one_line_error(capsys)
    assert repr(name) in line and ("does not exist" in line or "leaves" in line)
    assert not (synthetic_study / "responses.sqlite").exists()  # refused before anything
    Study(synthetic_study, check_files=False)  # export and analyze do not need the clips


# -- finding 6: no participant before consent ------------------------------------------------------
def test_connections_create_no_participants(synthetic_study):
    service = StudyService(Study(synthetic_study), Storage(synthetic_study / "responses.sqlite"))
    sessions = [service.connect(link_pid=f"v{i}" if i % 2 else None)[0] for i in range(50)]
    assert service.storage.participants() == [] and service.progress() == []
    assert service.storage.events() == []
    sessions[3].consent()
    (p,) = service.storage.participants()
    assert p.pid == "v3" and p.consented is not None and p.consented == p.created
    assert [e[2] for e in service.storage.events("v3")][:2] == ["created", "consented"]


# -- finding 7 ------------------------------------------------------------------------------------
def test_recruitment_pid_belongs_to_the_first_browser_that_consents(synthetic_study):
    service = StudyService(Study(synthetic_study), Storage(synthetic_study / "responses.sqlite"))
    first, token = service.connect(link_pid="rec01")
    second, _ = service.connect(link_pid="rec01")  # the link opened on another browser
    first.consent()
    with pytest.raises(InvalidInput, match="This study link is not valid"):
        second.consent()
    assert second.participant is None and second.items == []
    with pytest.raises(InvalidInput, match="This study link is not valid"):
        service.connect(link_pid="rec01")
    with pytest.raises(InvalidInput, match="This study link is not valid"):
        service.connect("rec01", "guessed-token", link_pid="rec01")
    again, _ = service.connect("rec01", token, link_pid="rec01")  # the first browser resumes
    assert again.participant is not None and again.view().phase == "item"
    (p,) = service.storage.participants()
    assert p.pid == "rec01"


def test_read_only_study_folder_without_admin_token(synthetic_study, capsys, monkeypatch):
    (synthetic_study / "admin_token").unlink()
    real_open = os.open

    def read_only_open(path, flags, *args, **kw):
        if "admin_token" in str(path) and flags & os.O_CREAT:
            raise PermissionError(13, "Permission denied", str(path))
        return real_open(path, flags, *args, **kw)

    monkeypatch.setattr(os, "open", read_only_open)  # root ignores chmod: refuse the create
    assert serve_main(str(synthetic_study)) == 2
    line = one_line_error(capsys)
    assert "admin token" in line and str(synthetic_study / "admin_token") in line


def test_export_refuses_a_study_without_database(synthetic_study, capsys):
    from ppa_viewer.study.__main__ import main

    for command in ("export", "analyze"):
        assert main([command, str(synthetic_study)]) == 2
        assert "no study database" in one_line_error(capsys)
    assert not (synthetic_study / "responses.sqlite").exists()
    assert not (synthetic_study / "export").exists()


def test_database_files_are_private(synthetic_study):
    storage = Storage(synthetic_study / "responses.sqlite")
    service = StudyService(Study(synthetic_study), storage)
    service.connect()[0].consent()
    for name in ("responses.sqlite", "responses.sqlite-wal", "responses.sqlite-shm"):
        path = synthetic_study / name
        assert path.exists(), name
        assert stat.S_IMODE(path.stat().st_mode) == 0o600, name


@pytest.mark.parametrize("host, warns", [("127.0.0.1", False), ("localhost", False),
                                         ("::1", False), ("127.0.0.2", False),
                                         ("0.0.0.0", True), ("::", True), ("192.168.1.5", True),
                                         ("study.example.org", True)])
def test_non_loopback_bind_warns(host, warns):
    from ppa_viewer.study.app import bind_warning

    text = bind_warning(host)
    assert (text is not None) == warns
    if warns:
        assert "TLS" in text and "cleartext" in text


def test_serve_prints_the_bind_warning(synthetic_study, capsys, monkeypatch):
    import ppa_viewer.study.app as app_mod
    from core.study.config import StudyServeConfig

    class NoBind:  # the warning without opening a port beyond loopback in a test
        def __init__(self, study, storage, host, port, admin_port, *_rest):
            self.port, self.admin_port = port, admin_port

    monkeypatch.setattr(app_mod, "StudyApp", NoBind)
    app_mod.serve(StudyServeConfig(study=synthetic_study, host="0.0.0.0"), block=False)
    out = capsys.readouterr()
    assert "warning: --host 0.0.0.0" in out.err and "ready" in out.out


def test_a_participant_row_of_an_earlier_version_still_asks_for_consent(synthetic_study):
    from core.study.session import GROUPS, _hash_token

    service = StudyService(Study(synthetic_study), Storage(synthetic_study / "responses.sqlite"))
    service.storage.create_participant("legacy", GROUPS, 7, _hash_token("tok"))  # no consent
    s, _ = service.connect("legacy", "tok")
    assert s.view().phase == "consent"
    with pytest.raises(InvalidInput, match="consent"):
        s.choose(service.study.scenarios[0]["id"], "safety", 3)
    assert s.consent().phase == "item"
    assert service.storage.participant("legacy").consented is not None


def test_a_transaction_left_open_by_a_failed_rollback_does_not_block_the_next(tmp_path):
    """The disk refuses the INSERT and then the ROLLBACK statement too (a fault that began
    mid-transaction): the next transaction must still start, not fail for ever with "cannot
    start a transaction within a transaction"."""

    storage = Storage(tmp_path / "r.sqlite")
    conn = FaultyConnection(storage._conn)
    storage._conn = conn  # type: ignore[assignment]
    conn.fail = lambda sql: sql.startswith(("INSERT", "ROLLBACK"))
    with pytest.raises(StorageError, match="database or disk is full"):
        with storage.transaction() as cur:
            cur.execute("INSERT INTO events (pid, t, kind, item) VALUES (?, ?, ?, ?)", ("x", 1.0, "k", "i"))
    conn.fail = None
    with storage.transaction() as cur:
        cur.execute("INSERT INTO events (pid, t, kind, item) VALUES (?, ?, ?, ?)", ("y", 2.0, "k", "i"))
    with storage.transaction() as cur:
        rows = cur.execute("SELECT pid FROM events").fetchall()
    assert [r[0] for r in rows] == ["y"]  # the failed one stored nothing


# -- issue #29 (b): a full disk at `study serve` start leaves no empty database behind -------------
def _file_size_limit(limit: int) -> Callable[[], None]:
    """``preexec_fn`` of a child that may write files of at most ``limit`` bytes: a longer
    write fails with EFBIG (SIGXFSZ ignored, so the write returns the error instead of killing
    the process), as on a disk that fills during the start."""
    import resource
    import signal

    def limit_files() -> None:
        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
        resource.setrlimit(resource.RLIMIT_FSIZE, (limit, limit))

    return limit_files


def test_full_disk_at_serve_start_leaves_no_database(synthetic_study):
    import subprocess
    import sys

    from tests.study.study_server import ROOT, free_port

    db = synthetic_study / "new.sqlite"
    cmd = [sys.executable, "-m", "ppa_viewer.study", "serve", str(synthetic_study), "--db",
           str(db), "--port", str(free_port()), "--admin-port", "0"]
    proc = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=120,
                          preexec_fn=_file_size_limit(8192))
    err = proc.stderr.strip().splitlines()
    assert proc.returncode == 2, proc.stderr[-2000:]
    assert len(err) == 1, err
    assert err[0] == (f"ppa study serve: error: cannot create study database {db}: disk I/O "
                      "error (is the disk full?); nothing was written")
    assert "ready" not in proc.stdout
    left = sorted(p.name for p in synthetic_study.iterdir() if p.name.startswith("new.sqlite"))
    assert left == []  # neither an empty new.sqlite nor its temp file
    # the same start with room to write makes a whole database (the schema, the check write)
    Storage(db, writable=True).close()
    with sqlite3.connect(db) as conn:
        assert conn.execute("SELECT value FROM meta WHERE key = 'schema'").fetchone() is not None
    assert stat.S_IMODE(db.stat().st_mode) == 0o600
