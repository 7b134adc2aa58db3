"""The study database's schema: its tables, the triggers that keep answers immutable (an
erasure excepted), and its version (:mod:`core.study.storage` creates and migrates it)."""

from __future__ import annotations

SCHEMA_VERSION = 3
"""2: ``participants.panel`` (the panel's ids from the link, JSON) and the study-level
completion code in ``meta``; 3: ``participants.consent_version`` (the version of the consent
text each participant agreed to) and the ``erasures`` audit table. An older database is
migrated when opened."""


_TABLES = [
    """CREATE TABLE IF NOT EXISTS meta (key TEXT PRIMARY KEY, value TEXT NOT NULL)""",
    """CREATE TABLE IF NOT EXISTS participants (
        pid TEXT PRIMARY KEY, grp TEXT NOT NULL, seed BIGINT NOT NULL,
        token_hash TEXT NOT NULL, created DOUBLE PRECISION NOT NULL,
        consented DOUBLE PRECISION, finished DOUBLE PRECISION,
        panel TEXT NOT NULL DEFAULT '', consent_version TEXT NOT NULL DEFAULT '')""",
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
    """CREATE TABLE IF NOT EXISTS text_answers (
        id {serial}, pid TEXT NOT NULL REFERENCES participants(pid), item TEXT NOT NULL,
        question TEXT NOT NULL, value TEXT NOT NULL, position INTEGER NOT NULL,
        shown_at DOUBLE PRECISION NOT NULL, submitted_at DOUBLE PRECISION NOT NULL,
        UNIQUE (pid, item, question))""",
    """CREATE TABLE IF NOT EXISTS status (
        pid TEXT PRIMARY KEY REFERENCES participants(pid), withdrawn DOUBLE PRECISION,
        completion_code TEXT, excluded TEXT)""",
    """CREATE TABLE IF NOT EXISTS erasures (
        pid TEXT PRIMARY KEY, erased DOUBLE PRECISION NOT NULL, requested_by TEXT NOT NULL,
        token_hash TEXT NOT NULL DEFAULT '')""",
]

_SQLITE_TRIGGERS = [
    """CREATE TRIGGER IF NOT EXISTS responses_no_update BEFORE UPDATE ON responses
       BEGIN SELECT RAISE(ABORT, 'responses are immutable'); END""",
    """CREATE TRIGGER IF NOT EXISTS responses_no_delete BEFORE DELETE ON responses
       WHEN OLD.pid NOT IN (SELECT pid FROM erasures)
       BEGIN SELECT RAISE(ABORT, 'responses are immutable'); END""",
    """CREATE TRIGGER IF NOT EXISTS events_no_update BEFORE UPDATE ON events
       BEGIN SELECT RAISE(ABORT, 'events are append-only'); END""",
    """CREATE TRIGGER IF NOT EXISTS text_answers_no_update BEFORE UPDATE ON text_answers
       BEGIN SELECT RAISE(ABORT, 'text answers are immutable'); END""",
    """CREATE TRIGGER IF NOT EXISTS text_answers_no_delete BEFORE DELETE ON text_answers
       WHEN OLD.pid NOT IN (SELECT pid FROM erasures)
       BEGIN SELECT RAISE(ABORT, 'text answers are immutable'); END""",
]

SQLITE_ERASABLE = ("responses_no_delete", "text_answers_no_delete")
"""SQLite triggers that let an erasure through; schema 2's refused every delete and are
remade (:meth:`core.study.storage.Storage._create_schema`)."""

_PG_TRIGGERS = [
    """CREATE OR REPLACE FUNCTION ppa_immutable() RETURNS trigger AS $$
       BEGIN
         IF TG_OP = 'DELETE' AND EXISTS (SELECT 1 FROM erasures WHERE pid = OLD.pid) THEN
           RETURN OLD;  -- the participant's erasure (Storage.erase): the one delete allowed
         END IF;
         RAISE EXCEPTION '% rows are immutable', TG_TABLE_NAME;
       END; $$ LANGUAGE plpgsql""",
    """DO $$ BEGIN
         IF NOT EXISTS (SELECT 1 FROM pg_trigger WHERE tgname = 'responses_immutable') THEN
           CREATE TRIGGER responses_immutable BEFORE UPDATE OR DELETE ON responses
           FOR EACH ROW EXECUTE FUNCTION ppa_immutable();
         END IF;
         IF NOT EXISTS (SELECT 1 FROM pg_trigger WHERE tgname = 'events_immutable') THEN
           CREATE TRIGGER events_immutable BEFORE UPDATE ON events
           FOR EACH ROW EXECUTE FUNCTION ppa_immutable();
         END IF;
         IF NOT EXISTS (SELECT 1 FROM pg_trigger WHERE tgname = 'text_answers_immutable') THEN
           CREATE TRIGGER text_answers_immutable BEFORE UPDATE OR DELETE ON text_answers
           FOR EACH ROW EXECUTE FUNCTION ppa_immutable();
         END IF;
       END $$""",
]

_PCOLS = "pid, grp, seed, token_hash, created, consented, finished, panel, consent_version"
"""The columns of :class:`Participant`, in its order."""
