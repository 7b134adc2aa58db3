"""The study database's writes of exclusion and erasure (a mixin of
:class:`core.study.storage.Storage`): a participant excluded with a reason, and a participant's
erasure on request — the one real delete the database allows — with its audit."""

from __future__ import annotations

import hmac
import time
from typing import Any


class ExclusionStore:
    """Exclusion and erasure (uses the storage's ``transaction``, ``_q``, ``_ensure_status``)."""

    def exclude(self, pid: str, reason: str) -> None:
        """Exclude ``pid`` from the rest of the study (``reason``: e.g. ``comprehension``;
        once, logged)."""
        self._mark_once(pid, "excluded", reason, "excluded", reason)

    def erase(self, pid: str, requested_by: str) -> bool:
        """Delete everything stored of ``pid`` — answers, optional answers, events, status, the
        participant row — in one transaction, leaving one audit row in ``erasures`` (the id,
        the time, ``requested_by``: ``participant`` or ``organiser``) and no answer.

        Returns False (and deletes nothing) when ``pid`` is no participant (never one, or
        erased already). The id cannot be used again, and the block schedule keeps its place.
        The audit row keeps the hash of the participant's resume token, so that their own
        browser (and only it) is told of the erasure (:meth:`erased`).
        """
        if requested_by not in ("participant", "organiser"):
            raise ValueError(f"requested_by must be participant or organiser, got "
                             f"{requested_by!r}")
        with self.transaction(exclusive=True) as cur:
            row = cur.execute(self._q("SELECT token_hash FROM participants WHERE pid = ?"),
                              (pid,)).fetchone()
            if row is None:
                return False
            cur.execute(self._q("INSERT INTO erasures (pid, erased, requested_by, token_hash) "
                                "VALUES (?, ?, ?, ?)"), (pid, time.time(), requested_by, row[0]))
            for table in ("responses", "text_answers", "events", "status", "participants"):
                cur.execute(self._q(f"DELETE FROM {table} WHERE pid = ?"), (pid,))
        return True

    def erasures(self) -> list[dict[str, Any]]:
        """The audit of erasures: ``pid, erased, requested_by``, oldest first."""
        with self.transaction() as cur:
            rows = cur.execute("SELECT pid, erased, requested_by FROM erasures "
                               "ORDER BY erased, pid").fetchall()
        return [dict(zip(("pid", "erased", "requested_by"), r)) for r in rows]

    def erased(self, pid: str, token_hash: str) -> bool:
        """``pid`` was erased and ``token_hash`` is the hash of their resume token."""
        with self.transaction() as cur:
            row = cur.execute(self._q("SELECT token_hash FROM erasures WHERE pid = ?"),
                              (pid,)).fetchone()
        return row is not None and bool(row[0]) and hmac.compare_digest(row[0], token_hash)
