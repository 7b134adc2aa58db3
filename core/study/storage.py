"""Durable storage of participants, their answers and an append-only event log.

Two backends behind one small interface: SQLite (a file in the study directory; WAL mode,
``synchronous=FULL`` by default, so a committed answer survives a power cut) and PostgreSQL
(a ``postgresql://`` URL, through psycopg 3, so several servers can share one database).

Tables
------
``participants``
    One row per participant: id, group, order seed, a hash of the resume token, timestamps.
``responses``
    One row per submitted answer (participant × item × question). Immutable: a trigger
    refuses UPDATE and DELETE, and ``UNIQUE(pid, item, question)`` makes a resubmission a
    no-op, so an answer can never be stored twice or changed.
``events``
    Append-only log of everything a participant did (an item shown, a rating chosen and
    re-chosen before Next, consent, a page left when the browser went away). Changing a
    rating before Next is a new logged row.
``text_answers``
    The optional questions' answers (text), immutable like ``responses``.
``status``
    Per participant, what the organiser or the last page set: withdrawn (a time) and the
    completion code.
``erasures``
    The audit of erased participants (:meth:`Storage.erase`): the id, when, and who asked
    (``participant`` or ``organiser``); none of their answers. An erasure is the one real
    DELETE the database allows: the triggers refuse deleting a row of ``responses`` or
    ``text_answers`` unless its participant is in ``erasures``.
"""

from __future__ import annotations

import os
import sqlite3
import threading
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager, suppress
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from core.errors import PPAError
from core.study.assignment import AssignmentStore
from core.study.dbfile import create_whole, new_sqlite_path
from core.study.schema import (  # noqa: F401  (SCHEMA_VERSION: re-exported)
    _PCOLS,
    _PG_TRIGGERS,
    _SQLITE_TRIGGERS,
    _TABLES,
    SCHEMA_VERSION,
    SQLITE_ERASABLE,
)
from core.study.storage_qc import ExclusionStore


class StorageError(PPAError):
    """The study database is unreachable, corrupt, read-only, full, or of another schema.

    Every database failure of a :class:`Storage` method is raised as this error, after the
    transaction it happened in was rolled back: nothing of that call was stored.
    """


def _db_errors() -> tuple[type[BaseException], ...]:
    """The exception classes of the database drivers (psycopg only when it is installed)."""
    errors: tuple[type[BaseException], ...] = (sqlite3.Error,)
    try:
        import psycopg
    except ImportError:
        return errors
    return errors + (psycopg.Error,)


_READ_ONLY = ("readonly", "read-only", "read only")


@dataclass(frozen=True)
class Participant:
    """A participant's row."""

    pid: str
    group: str
    seed: int
    token_hash: str
    created: float
    consented: float | None
    finished: float | None
    panel: str = ""
    """The recruitment panel's ids from the link (JSON: ``{"pid": ..., "study": ...,
    "session": ...}``); '' when none."""
    consent_version: str = ""
    """The version of the consent text agreed to (:func:`core.study.codebook.text_version`);
    '' for a participant of a database older than schema 3."""


RESPONSE_COLUMNS = ("pid", "item", "question", "value", "position", "shown_at", "answered_at",
                    "submitted_at")


class Storage(AssignmentStore, ExclusionStore):
    """Thread-safe access to the study database.

    Parameters
    ----------
    url:
        A path to an SQLite file, ``sqlite:///path``, or ``postgresql://...``.
    synchronous:
        SQLite ``synchronous`` pragma: ``FULL`` (default: every commit is fsynced) or
        ``NORMAL``.
    writable:
        Check at opening that the database takes writes (a server must store answers; an
        export only reads), so a read-only file is refused at start, not at the first answer.

    A new SQLite file is created with mode 0600 (its WAL and shared-memory files follow).
    """

    def __init__(self, url: str | Path, synchronous: str = "FULL", writable: bool = False):
        self.url = str(url)
        self.is_postgres = self.url.startswith(("postgresql://", "postgres://"))
        self._lock = threading.RLock()
        self._ph = "%s" if self.is_postgres else "?"
        self._errors = _db_errors()
        if synchronous.upper() not in ("FULL", "NORMAL", "EXTRA"):
            raise StorageError(f"synchronous must be FULL, NORMAL or EXTRA, got {synchronous!r}")
        self._synchronous = synchronous.upper()
        try:
            path = None if self.is_postgres else new_sqlite_path(self.url)
            if path is not None:  # a new file: made whole in a temp file, or not at all
                create_whole(path, lambda tmp: self._make_at(tmp, writable))
            self._conn = self._connect(self._synchronous)
            self._create_schema()
            if writable:
                self._check_writable()
        except StorageError:
            raise
        except Exception as e:  # sqlite3.DatabaseError, psycopg.Error, OSError
            if any(w in str(e).lower() for w in _READ_ONLY):
                raise StorageError(self._read_only_message(e)) from e
            raise StorageError(f"cannot open study database {self._where()}: {e}") from e

    def _make_at(self, tmp: str, writable: bool) -> None:
        """Write the schema (and try a write) in the new SQLite file ``tmp``, then close it."""
        url, self.url = self.url, tmp
        try:
            self._conn = self._connect(self._synchronous)
            self._create_schema()
            if writable:
                self._check_writable()
        finally:
            self.url = url
            with suppress(Exception):
                self._conn.close()  # the last connection: the WAL is checkpointed into tmp

    def _read_only_message(self, e: BaseException) -> str:
        return (f"study database {self._where()} is read-only ({e}); the server must store "
                "answers: make the file and its folder writable, or pass another --db")

    def _check_writable(self) -> None:
        """Raise :class:`StorageError` unless a write goes through (then rolled back)."""
        with self._lock:
            cur = self._conn.cursor()
            try:
                if not self.is_postgres:
                    cur.execute("BEGIN IMMEDIATE")
                cur.execute(self._q("UPDATE meta SET value = value WHERE key = ?"), ("schema",))
            except self._errors as e:
                raise StorageError(self._read_only_message(e)) from e
            finally:
                self._rollback(cur)
                cur.close()

    def _where(self) -> str:
        if self.is_postgres:
            return self.url.split("@")[-1]  # no password in messages
        return self.url

    def _connect(self, synchronous: str):
        if self.is_postgres:
            try:
                import psycopg
            except ImportError as e:
                raise StorageError("a PostgreSQL URL needs psycopg: pip install 'psycopg[binary]'") \
                    from e
            return psycopg.connect(self.url, autocommit=False)
        path = self.url.removeprefix("sqlite:///")
        uri = path.startswith("file:")  # e.g. file:x.sqlite?mode=ro (read-only, for tests)
        if not uri and path not in ("", ":memory:") and not os.path.exists(path):
            # private from the start: no window in which the file is 0644
            os.close(os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600))
        conn = sqlite3.connect(path, check_same_thread=False, isolation_level=None, timeout=30,
                               uri=uri)
        conn.execute("PRAGMA journal_mode=WAL")
        conn.execute(f"PRAGMA synchronous={synchronous}")
        conn.execute("PRAGMA foreign_keys=ON")
        conn.execute("PRAGMA busy_timeout=30000")
        return conn

    def _create_schema(self) -> None:
        serial = "BIGSERIAL PRIMARY KEY" if self.is_postgres else "INTEGER PRIMARY KEY AUTOINCREMENT"
        with self.transaction() as cur:
            if self.is_postgres:  # servers starting together create the schema one at a time
                cur.execute("SELECT pg_advisory_xact_lock(720451)")
            else:
                check = cur.execute("PRAGMA quick_check").fetchone()[0]
                if check != "ok":
                    raise StorageError(f"study database {self.url} is corrupt: {check}")
            for sql in _TABLES:
                cur.execute(sql.format(serial=serial))
            if not self.is_postgres:
                for name in SQLITE_ERASABLE:  # schema 2's, which refused an erasure too
                    row = cur.execute("SELECT sql FROM sqlite_master WHERE type = 'trigger' "
                                      "AND name = ?", (name,)).fetchone()
                    if row and "erasures" not in row[0]:
                        cur.execute(f"DROP TRIGGER {name}")
            for sql in (_PG_TRIGGERS if self.is_postgres else _SQLITE_TRIGGERS):
                cur.execute(sql)
            row = cur.execute(self._q("SELECT value FROM meta WHERE key = ?"), ("schema",)).fetchone()
            if row is None:
                cur.execute(self._q("INSERT INTO meta (key, value) VALUES (?, ?)"),
                            ("schema", str(SCHEMA_VERSION)))
            elif int(row[0]) in (1, 2):
                if int(row[0]) == 1:  # 1 -> 2: the panel's ids of each participant
                    cur.execute("ALTER TABLE participants ADD COLUMN panel TEXT NOT NULL "
                                "DEFAULT ''")
                # 2 -> 3: the consent text's version, an exclusion's reason (erasures: created
                # above; a status table made above has its column already)
                cur.execute("ALTER TABLE participants ADD COLUMN consent_version TEXT NOT NULL "
                            "DEFAULT ''")
                if not self._has_column(cur, "status", "excluded"):
                    cur.execute("ALTER TABLE status ADD COLUMN excluded TEXT")
                cur.execute(self._q("UPDATE meta SET value = ? WHERE key = ?"),
                            (str(SCHEMA_VERSION), "schema"))
            elif int(row[0]) != SCHEMA_VERSION:
                raise StorageError(f"study database {self._where()} has schema {row[0]}, "
                                   f"this version reads {SCHEMA_VERSION}")

    def _has_column(self, cur: Any, table: str, column: str) -> bool:
        if self.is_postgres:
            return cur.execute("SELECT 1 FROM information_schema.columns WHERE table_name = %s "
                               "AND column_name = %s", (table, column)).fetchone() is not None
        return any(r[1] == column for r in cur.execute(f"PRAGMA table_info({table})"))

    def _q(self, sql: str) -> str:
        return sql.replace("?", self._ph) if self.is_postgres else sql

    @contextmanager
    def transaction(self, exclusive: bool = False) -> Iterator[Any]:
        """A cursor in one transaction, committed (durably) on exit, rolled back on error.

        ``exclusive`` serialises writers (SQLite ``BEGIN IMMEDIATE``; PostgreSQL a table lock
        on ``participants``), for read-then-write decisions such as group assignment.

        Any database failure (a full disk, a read-only file, a lost PostgreSQL connection) is
        raised as :class:`StorageError` after the rollback: a transaction is stored whole or
        not at all.
        """
        with self._lock:
            try:
                conn = self._live_connection()
                cur = conn.cursor()
            except self._errors as e:
                raise StorageError(f"study database {self._where()} is unavailable: {e}") from e
            try:
                if self.is_postgres:
                    if exclusive:
                        cur.execute("LOCK TABLE participants IN SHARE ROW EXCLUSIVE MODE")
                else:
                    if conn.in_transaction:  # left open by an earlier rollback that failed
                        self._rollback(cur)
                    cur.execute("BEGIN IMMEDIATE" if exclusive else "BEGIN")
                yield cur
                if self.is_postgres:
                    conn.commit()
                else:
                    cur.execute("COMMIT")
            except BaseException as e:
                self._rollback(cur)
                if isinstance(e, self._errors):
                    if any(w in str(e).lower() for w in _READ_ONLY):
                        raise StorageError(self._read_only_message(e)) from e
                    raise StorageError(f"study database {self._where()}: {e}") from e
                raise
            finally:
                try:
                    cur.close()
                except self._errors:
                    pass

    def _live_connection(self) -> Any:
        """The connection, reopened when PostgreSQL dropped it (SQLite's is never lost)."""
        if self.is_postgres and self._conn.closed:
            self._conn = self._connect(self._synchronous)
        return self._conn

    def _rollback(self, cur: Any) -> None:
        """Roll back whatever is open; a failing rollback (no transaction left) is ignored."""
        try:
            if self.is_postgres:
                self._conn.rollback()
            elif self._conn.in_transaction:
                cur.execute("ROLLBACK")
        except self._errors:
            try:  # the statement failed (the disk refuses it): the driver's own rollback
                self._conn.rollback()
            except self._errors:
                pass  # still open: the next transaction rolls it back first

    # -- participants -------------------------------------------------------------------------
    def participant(self, pid: str) -> Participant | None:
        """The participant ``pid``, or ``None``."""
        with self.transaction() as cur:
            row = cur.execute(self._q(
                f"SELECT {_PCOLS} FROM participants WHERE pid = ?"), (pid,)).fetchone()
        return Participant(*row) if row else None

    def create_participant(self, pid: str, groups: tuple[str, ...], seed: int,
                           token_hash: str, consented: bool = False,
                           panel: str = "", consent_version: str = "") -> Participant | None:
        """Insert ``pid`` into its group by seeded permuted-block randomisation
        (:func:`core.study.assignment.block_group`: the n-th participant to consent, drop-outs
        counted, gets position n of the study's schedule; the seed is drawn once per study and
        kept in ``meta``).

        Returns ``None`` (and stores nothing) when ``pid`` exists already: the first to
        create an id keeps it, whichever server or thread comes second. ``consented`` records
        consent in the same transaction (participants are created when they consent).
        ``panel``: the recruitment panel's ids from the link (JSON text); ``consent_version``:
        the version of the consent text agreed to. An erased id (:meth:`erase`) is taken for
        good, and erased participants keep their places in the schedule.
        """
        with self.transaction(exclusive=True) as cur:
            taken = cur.execute(self._q("SELECT 1 FROM participants WHERE pid = ? UNION ALL "
                                        "SELECT 1 FROM erasures WHERE pid = ?"),
                                (pid, pid)).fetchone()
            if taken:
                return None
            group = self._draw_group(cur, groups)
            now = time.time()
            cur.execute(self._q(
                "INSERT INTO participants (pid, grp, seed, token_hash, created, consented, panel, "
                "consent_version) VALUES (?, ?, ?, ?, ?, ?, ?, ?)"),
                (pid, group, seed, token_hash, now, now if consented else None, panel,
                 consent_version))
            cur.execute(self._q("INSERT INTO events (pid, t, kind) VALUES (?, ?, ?)"),
                        (pid, now, "created"))
            if consented:
                cur.execute(self._q("INSERT INTO events (pid, t, kind) VALUES (?, ?, ?)"),
                            (pid, now, "consented"))
        return Participant(pid, group, seed, token_hash, now, now if consented else None, None,
                           panel, consent_version)

    def set_timestamp(self, pid: str, column: str, consent_version: str = "") -> None:
        """Set ``consented`` (with the consent text's version) or ``finished`` once (a later
        call keeps the first time, logs nothing)."""
        assert column in ("consented", "finished")
        now = time.time()
        with self.transaction() as cur:
            if column == "consented":
                cur.execute(self._q("UPDATE participants SET consented = ?, consent_version = ? "
                                    "WHERE pid = ? AND consented IS NULL"),
                            (now, consent_version, pid))
            else:
                cur.execute(self._q("UPDATE participants SET finished = ? "
                                    "WHERE pid = ? AND finished IS NULL"), (now, pid))
            if cur.rowcount != 1:
                return
            cur.execute(self._q("INSERT INTO events (pid, t, kind) VALUES (?, ?, ?)"),
                        (pid, now, column))

    def participants(self) -> list[Participant]:
        """All participants, oldest first."""
        with self.transaction() as cur:
            rows = cur.execute(f"SELECT {_PCOLS} FROM participants "
                               "ORDER BY created, pid").fetchall()
        return [Participant(*r) for r in rows]

    # -- events and responses -------------------------------------------------------------------
    def log_event(self, pid: str, kind: str, item: str = "", question: str = "",
                  value: int | None = None) -> float:
        """Append an event; returns its time."""
        now = time.time()
        with self.transaction() as cur:
            cur.execute(self._q("INSERT INTO events (pid, t, kind, item, question, value) "
                                "VALUES (?, ?, ?, ?, ?, ?)"),
                        (pid, now, kind, item, question, value))
        return now

    def events(self, pid: str | None = None, item: str | None = None) -> list[tuple]:
        """``(pid, t, kind, item, question, value)`` rows in insertion order."""
        sql = "SELECT pid, t, kind, item, question, value FROM events"
        cond, params = [], []
        if pid is not None:
            cond.append("pid = ?")
            params.append(pid)
        if item is not None:
            cond.append("item = ?")
            params.append(item)
        if cond:
            sql += " WHERE " + " AND ".join(cond)
        with self.transaction() as cur:
            return cur.execute(self._q(sql + " ORDER BY id"), tuple(params)).fetchall()

    def submit(self, pid: str, item: str, position: int, answers: dict[str, int],
               shown_at: float, answered_at: dict[str, float]) -> bool:
        """Store one item's answers in one durable transaction.

        Returns False (and stores nothing) when this item was already submitted: a
        resubmission after a reconnect is a no-op, never a duplicate or a change.
        """
        return self._submit_once(
            pid, item, "INSERT INTO responses (pid, item, question, value, position, shown_at, "
            "answered_at, submitted_at) VALUES (?, ?, ?, ?, ?, ?, ?, ?)",
            lambda now: [(pid, item, q, int(v), position, shown_at, answered_at[q], now)
                         for q, v in answers.items()])

    def _submit_once(self, pid: str, item: str, sql: str,
                     rows: Callable[[float], list[tuple[Any, ...]]]) -> bool:
        """Insert ``rows(now)`` with ``sql`` and the item's submit event in one transaction,
        unless ``item`` was already submitted (then store nothing and return False)."""
        now = time.time()
        with self.transaction() as cur:
            if self._submitted(cur, pid, item):
                return False
            for row in rows(now):
                cur.execute(self._q(sql), row)
            cur.execute(self._q("INSERT INTO events (pid, t, kind, item) VALUES (?, ?, ?, ?)"),
                        (pid, now, "submit", item))
        return True

    def _submitted(self, cur: Any, pid: str, item: str) -> bool:
        return cur.execute(self._q(
            "SELECT 1 FROM responses WHERE pid = ? AND item = ? UNION ALL "
            "SELECT 1 FROM events WHERE pid = ? AND item = ? AND kind = 'submit'"),
            (pid, item, pid, item)).fetchone() is not None

    def submit_text(self, pid: str, item: str, position: int, answers: dict[str, str],
                    shown_at: float) -> bool:
        """Store a page of text answers (possibly none) in one transaction, once (as
        :meth:`submit`)."""
        return self._submit_once(
            pid, item, "INSERT INTO text_answers (pid, item, question, value, position, shown_at, "
            "submitted_at) VALUES (?, ?, ?, ?, ?, ?, ?)",
            lambda now: [(pid, item, q, str(v), position, shown_at, now) for q, v in answers.items()])

    def submitted_items(self, pid: str) -> set[str]:
        """Items ``pid`` has submitted (rated pages and pages without ratings)."""
        with self.transaction() as cur:
            rows = cur.execute(self._q(
                "SELECT DISTINCT item FROM responses WHERE pid = ? UNION "
                "SELECT DISTINCT item FROM events WHERE pid = ? AND kind = 'submit'"),
                (pid, pid)).fetchall()
        return {r[0] for r in rows}

    def submitted_pairs(self) -> list[tuple[str, str]]:
        """``(pid, item)`` of every submitted page, of every participant."""
        with self.transaction() as cur:
            return [tuple(r) for r in cur.execute(
                "SELECT DISTINCT pid, item FROM events WHERE kind = 'submit'").fetchall()]

    def text_answers(self) -> list[dict[str, Any]]:
        """Every optional answer: ``pid, item, question, value, position, shown_at,
        submitted_at``."""
        cols = ("pid", "item", "question", "value", "position", "shown_at", "submitted_at")
        with self.transaction() as cur:
            rows = cur.execute(f"SELECT {', '.join(cols)} FROM text_answers ORDER BY id").fetchall()
        return [dict(zip(cols, r)) for r in rows]

    def last_activity(self) -> dict[str, float]:
        """Participant -> time of their latest event."""
        with self.transaction() as cur:
            return dict(cur.execute("SELECT pid, MAX(t) FROM events GROUP BY pid").fetchall())

    # -- the organiser's flags ------------------------------------------------------------------
    def _ensure_status(self, cur: Any, pid: str) -> None:
        cur.execute(self._q("INSERT INTO status (pid) VALUES (?) ON CONFLICT (pid) DO NOTHING"),
                    (pid,))

    def status(self, pid: str) -> dict[str, Any]:
        """``{"withdrawn": time or None, "completion_code": str or None, "excluded": reason or
        None}`` ({} if unset); an erased participant is withdrawn at their erasure (and
        ``"erased": True``)."""
        with self.transaction() as cur:
            row = cur.execute(self._q("SELECT erased, NULL, 1, NULL FROM erasures WHERE pid = ? "
                                      "UNION ALL SELECT withdrawn, completion_code, 0, excluded "
                                      "FROM status WHERE pid = ?"), (pid, pid)).fetchone()
        if not row:
            return {}
        out = {"withdrawn": row[0], "completion_code": row[1], "excluded": row[3]}
        return {**out, "erased": True} if row[2] else out

    def statuses(self) -> dict[str, dict[str, Any]]:
        """:meth:`status` of every participant that has one."""
        with self.transaction() as cur:
            rows = cur.execute("SELECT pid, withdrawn, completion_code, excluded "
                               "FROM status").fetchall()
        return {r[0]: {"withdrawn": r[1], "completion_code": r[2], "excluded": r[3]}
                for r in rows}

    def withdraw(self, pid: str) -> None:
        """Mark ``pid`` withdrawn (once; logged)."""
        self._mark_once(pid, "withdrawn", time.time(), "withdrawn")

    def _mark_once(self, pid: str, column: str, value: Any, kind: str,
                   question: str = "") -> None:
        """Set ``pid``'s status ``column`` to ``value`` unless set, and log event ``kind``."""
        assert column in ("withdrawn", "excluded")
        now = time.time()
        with self.transaction() as cur:
            self._ensure_status(cur, pid)
            cur.execute(self._q(f"UPDATE status SET {column} = ? WHERE pid = ? "
                                f"AND {column} IS NULL"), (value, pid))
            if cur.rowcount == 1:
                cur.execute(self._q("INSERT INTO events (pid, t, kind, question) "
                                    "VALUES (?, ?, ?, ?)"), (pid, now, kind, question))

    def completion_code(self, pid: str, new: str) -> str:
        """``pid``'s completion code: the stored one, else ``new`` (stored)."""
        with self.transaction() as cur:
            self._ensure_status(cur, pid)
            cur.execute(self._q("UPDATE status SET completion_code = ? WHERE pid = ? "
                                "AND completion_code IS NULL"), (new, pid))
            return cur.execute(self._q("SELECT completion_code FROM status WHERE pid = ?"),
                               (pid,)).fetchone()[0]

    def study_code(self, new: str) -> str:
        """The study's completion code (one per study, as Prolific checks one): the stored
        one, else ``new`` (stored; the first server to store one wins)."""
        with self.transaction() as cur:
            cur.execute(self._q("INSERT INTO meta (key, value) VALUES (?, ?) "
                                "ON CONFLICT (key) DO NOTHING"), ("completion_code", new))
            return cur.execute(self._q("SELECT value FROM meta WHERE key = ?"),
                               ("completion_code",)).fetchone()[0]

    def reset_token(self, pid: str) -> None:
        """Forget ``pid``'s resume token: the next browser that consents with the id takes
        the participant over (:meth:`claim`). Logged."""
        now = time.time()
        with self.transaction() as cur:
            cur.execute(self._q("UPDATE participants SET token_hash = '' WHERE pid = ?"), (pid,))
            cur.execute(self._q("INSERT INTO events (pid, t, kind) VALUES (?, ?, ?)"),
                        (pid, now, "reset"))

    def claim(self, pid: str, token_hash: str) -> bool:
        """Give a reset participant a new token; False when another browser claimed it first."""
        now = time.time()
        with self.transaction(exclusive=True) as cur:
            cur.execute(self._q("UPDATE participants SET token_hash = ? WHERE pid = ? "
                                "AND token_hash = ''"), (token_hash, pid))
            if cur.rowcount != 1:
                return False
            cur.execute(self._q("INSERT INTO events (pid, t, kind) VALUES (?, ?, ?)"),
                        (pid, now, "claimed"))
        return True

    def responses(self) -> list[dict[str, Any]]:
        """Every stored answer, as dicts keyed by :data:`RESPONSE_COLUMNS`, plus ``id``."""
        cols = ", ".join(("id",) + RESPONSE_COLUMNS)
        with self.transaction() as cur:
            rows = cur.execute(f"SELECT {cols} FROM responses ORDER BY id").fetchall()
        return [dict(zip(("id",) + RESPONSE_COLUMNS, r)) for r in rows]

    def close(self) -> None:
        """Close the connection."""
        with self._lock:
            try:
                self._conn.close()
            except self._errors:
                pass
