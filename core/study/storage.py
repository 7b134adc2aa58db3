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
    re-chosen before Next, consent). Changing a rating before Next is a new logged row.
"""

from __future__ import annotations

import sqlite3
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from core.errors import PPAError

SCHEMA_VERSION = 1


class StorageError(PPAError):
    """The study database is unreachable, corrupt, or of another schema."""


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


_TABLES = [
    """CREATE TABLE IF NOT EXISTS meta (key TEXT PRIMARY KEY, value TEXT NOT NULL)""",
    """CREATE TABLE IF NOT EXISTS participants (
        pid TEXT PRIMARY KEY, grp TEXT NOT NULL, seed BIGINT NOT NULL,
        token_hash TEXT NOT NULL, created DOUBLE PRECISION NOT NULL,
        consented DOUBLE PRECISION, finished DOUBLE PRECISION)""",
    """CREATE TABLE IF NOT EXISTS responses (
        id {serial}, pid TEXT NOT NULL REFERENCES participants(pid), item TEXT NOT NULL,
        question TEXT NOT NULL, value INTEGER NOT NULL CHECK (value BETWEEN 1 AND 5),
        position INTEGER NOT NULL, shown_at DOUBLE PRECISION NOT NULL,
        answered_at DOUBLE PRECISION NOT NULL, submitted_at DOUBLE PRECISION NOT NULL,
        UNIQUE (pid, item, question))""",
    """CREATE TABLE IF NOT EXISTS events (
        id {serial}, pid TEXT NOT NULL, t DOUBLE PRECISION NOT NULL, kind TEXT NOT NULL,
        item TEXT NOT NULL DEFAULT '', question TEXT NOT NULL DEFAULT '',
        value INTEGER)""",
]

_SQLITE_TRIGGERS = [
    """CREATE TRIGGER IF NOT EXISTS responses_no_update BEFORE UPDATE ON responses
       BEGIN SELECT RAISE(ABORT, 'responses are immutable'); END""",
    """CREATE TRIGGER IF NOT EXISTS responses_no_delete BEFORE DELETE ON responses
       BEGIN SELECT RAISE(ABORT, 'responses are immutable'); END""",
    """CREATE TRIGGER IF NOT EXISTS events_no_update BEFORE UPDATE ON events
       BEGIN SELECT RAISE(ABORT, 'events are append-only'); END""",
]

_PG_TRIGGERS = [
    """CREATE OR REPLACE FUNCTION ppa_immutable() RETURNS trigger AS $$
       BEGIN RAISE EXCEPTION '% rows are immutable', TG_TABLE_NAME; END; $$ LANGUAGE plpgsql""",
    """DO $$ BEGIN
         IF NOT EXISTS (SELECT 1 FROM pg_trigger WHERE tgname = 'responses_immutable') THEN
           CREATE TRIGGER responses_immutable BEFORE UPDATE OR DELETE ON responses
           FOR EACH ROW EXECUTE FUNCTION ppa_immutable();
         END IF;
         IF NOT EXISTS (SELECT 1 FROM pg_trigger WHERE tgname = 'events_immutable') THEN
           CREATE TRIGGER events_immutable BEFORE UPDATE ON events
           FOR EACH ROW EXECUTE FUNCTION ppa_immutable();
         END IF;
       END $$""",
]

RESPONSE_COLUMNS = ("pid", "item", "question", "value", "position", "shown_at", "answered_at",
                    "submitted_at")


class Storage:
    """Thread-safe access to the study database.

    Parameters
    ----------
    url:
        A path to an SQLite file, ``sqlite:///path``, or ``postgresql://...``.
    synchronous:
        SQLite ``synchronous`` pragma: ``FULL`` (default: every commit is fsynced) or
        ``NORMAL``.
    """

    def __init__(self, url: str | Path, synchronous: str = "FULL"):
        self.url = str(url)
        self.is_postgres = self.url.startswith(("postgresql://", "postgres://"))
        self._lock = threading.RLock()
        self._ph = "%s" if self.is_postgres else "?"
        if synchronous.upper() not in ("FULL", "NORMAL", "EXTRA"):
            raise StorageError(f"synchronous must be FULL, NORMAL or EXTRA, got {synchronous!r}")
        try:
            self._conn = self._connect(synchronous.upper())
            self._create_schema()
        except StorageError:
            raise
        except Exception as e:  # sqlite3.DatabaseError, psycopg.Error
            raise StorageError(f"cannot open study database {self._where()}: {e}") from e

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
        conn = sqlite3.connect(path, check_same_thread=False, isolation_level=None, timeout=30)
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
            for sql in (_PG_TRIGGERS if self.is_postgres else _SQLITE_TRIGGERS):
                cur.execute(sql)
            row = cur.execute(self._q("SELECT value FROM meta WHERE key = ?"), ("schema",)).fetchone()
            if row is None:
                cur.execute(self._q("INSERT INTO meta (key, value) VALUES (?, ?)"),
                            ("schema", str(SCHEMA_VERSION)))
            elif int(row[0]) != SCHEMA_VERSION:
                raise StorageError(f"study database {self._where()} has schema {row[0]}, "
                                   f"this version reads {SCHEMA_VERSION}")

    def _q(self, sql: str) -> str:
        return sql.replace("?", self._ph) if self.is_postgres else sql

    @contextmanager
    def transaction(self, exclusive: bool = False) -> Iterator[Any]:
        """A cursor in one transaction, committed (durably) on exit, rolled back on error.

        ``exclusive`` serialises writers (SQLite ``BEGIN IMMEDIATE``; PostgreSQL a table lock
        on ``participants``), for read-then-write decisions such as group assignment.
        """
        with self._lock:
            conn = self._conn
            if self.is_postgres:
                cur = conn.cursor()
                try:
                    if exclusive:
                        cur.execute("LOCK TABLE participants IN SHARE ROW EXCLUSIVE MODE")
                    yield cur
                    conn.commit()
                except BaseException:
                    conn.rollback()
                    raise
                finally:
                    cur.close()
            else:
                cur = conn.cursor()
                cur.execute("BEGIN IMMEDIATE" if exclusive else "BEGIN")
                try:
                    yield cur
                    cur.execute("COMMIT")
                except BaseException:
                    cur.execute("ROLLBACK")
                    raise
                finally:
                    cur.close()

    # -- participants -------------------------------------------------------------------------
    def participant(self, pid: str) -> Participant | None:
        """The participant ``pid``, or ``None``."""
        with self.transaction() as cur:
            row = cur.execute(self._q(
                "SELECT pid, grp, seed, token_hash, created, consented, finished "
                "FROM participants WHERE pid = ?"), (pid,)).fetchone()
        return Participant(*row) if row else None

    def create_participant(self, pid: str, groups: tuple[str, ...], seed: int,
                           token_hash: str) -> Participant:
        """Insert ``pid`` into the group with the fewest participants (ties: list order)."""
        with self.transaction(exclusive=True) as cur:
            rows = cur.execute("SELECT grp, COUNT(*) FROM participants GROUP BY grp").fetchall()
            counts = {g: 0 for g in groups}
            counts.update({g: n for g, n in rows if g in counts})
            group = min(groups, key=lambda g: (counts[g], groups.index(g)))
            now = time.time()
            cur.execute(self._q(
                "INSERT INTO participants (pid, grp, seed, token_hash, created) "
                "VALUES (?, ?, ?, ?, ?)"), (pid, group, seed, token_hash, now))
            cur.execute(self._q("INSERT INTO events (pid, t, kind) VALUES (?, ?, ?)"),
                        (pid, now, "created"))
        return Participant(pid, group, seed, token_hash, now, None, None)

    def set_timestamp(self, pid: str, column: str) -> None:
        """Set ``consented`` or ``finished`` once (a later call keeps the first time, logs nothing)."""
        assert column in ("consented", "finished")
        now = time.time()
        with self.transaction() as cur:
            cur.execute(self._q(f"UPDATE participants SET {column} = ? "
                                f"WHERE pid = ? AND {column} IS NULL"), (now, pid))
            if cur.rowcount != 1:
                return
            cur.execute(self._q("INSERT INTO events (pid, t, kind) VALUES (?, ?, ?)"),
                        (pid, now, column))

    def participants(self) -> list[Participant]:
        """All participants, oldest first."""
        with self.transaction() as cur:
            rows = cur.execute("SELECT pid, grp, seed, token_hash, created, consented, finished "
                               "FROM participants ORDER BY created, pid").fetchall()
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
        now = time.time()
        with self.transaction() as cur:
            done = cur.execute(self._q("SELECT COUNT(*) FROM responses WHERE pid = ? AND item = ?"),
                               (pid, item)).fetchone()[0]
            if done:
                return False
            for q, v in answers.items():
                cur.execute(self._q(
                    "INSERT INTO responses (pid, item, question, value, position, shown_at, "
                    "answered_at, submitted_at) VALUES (?, ?, ?, ?, ?, ?, ?, ?)"),
                    (pid, item, q, int(v), position, shown_at, answered_at[q], now))
            cur.execute(self._q("INSERT INTO events (pid, t, kind, item) VALUES (?, ?, ?, ?)"),
                        (pid, now, "submit", item))
        return True

    def submitted_items(self, pid: str) -> set[str]:
        """Items ``pid`` has submitted."""
        with self.transaction() as cur:
            rows = cur.execute(self._q("SELECT DISTINCT item FROM responses WHERE pid = ?"),
                               (pid,)).fetchall()
        return {r[0] for r in rows}

    def responses(self) -> list[dict[str, Any]]:
        """Every stored answer, as dicts keyed by :data:`RESPONSE_COLUMNS`, plus ``id``."""
        cols = ", ".join(("id",) + RESPONSE_COLUMNS)
        with self.transaction() as cur:
            rows = cur.execute(f"SELECT {cols} FROM responses ORDER BY id").fetchall()
        return [dict(zip(("id",) + RESPONSE_COLUMNS, r)) for r in rows]

    def close(self) -> None:
        """Close the connection."""
        with self._lock:
            self._conn.close()
