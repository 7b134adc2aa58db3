"""The study's protocol as a state machine, independent of any user interface.

:class:`Study` is a built STUDY directory (scenarios, prototypes, texts). A
:class:`StudyService` identifies participants (resuming them by a secret token), assigns
groups in balance and hands out :class:`Session` objects. A session is driven by three
calls — :meth:`Session.consent` (which creates the participant: a visitor who never
consents is stored nowhere), :meth:`Session.choose` and :meth:`Session.next` — and says what
to show with :meth:`Session.view`. Every rule is enforced here, on the server:
the current item only, ratings 1–5 only, a clip rated only once it has played
(:meth:`Session.played`), Next only when every question is answered, the check of the
instructions (:mod:`core.study.comprehension`), and nothing stored twice; a participant's
erasure on request deletes everything of theirs (:meth:`Session.erase`). All state lives in the database, so a reload, a reconnect, a server
restart or a second server sharing the database resumes at the next unanswered item.
"""

from __future__ import annotations

import hashlib
import hmac
import json
import re
import secrets
import threading
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from core.study.codebook import text_version
from core.study.labels import LABELS
from core.study.session_qc import CLIP_KINDS, PLAY_SLACK, QualitySteps  # noqa: F401
from core.study.storage import Participant, Storage
from core.study.studydir import (  # noqa: F401  (re-exported: the study's public names)
    BLACKBOX_TEXT,
    COUNTED,
    GROUPS,
    LIKERT,
    QUESTIONS,
    STUDY_FILE,
    STUDY_VERSION,
    Item,
    Study,
    StudyFileError,
)
from core.study.tokens import (  # noqa: F401  (re-exported)
    ADMIN_TOKEN_BITS,
    LINK_SECRET,
    InvalidInput,
    admin_token_weakness,
    check_admin_token,
    ensure_admin_token,
    ensure_link_secret,
    sign_pid,
)

_PID_RE = re.compile(r"[A-Za-z0-9_-]{1,64}")
_PANEL_RE = re.compile(r"[A-Za-z0-9_.:-]{1,128}")
"""A panel's study or session id from the link (Prolific's are 24 hex digits)."""
TEXT_MAX = 2000
"""Characters of a free-text answer at most."""
PREFER_NOT = LABELS["prefer_not"]
"""The dropdowns' first option (English; the study config's ``labels.prefer_not``)."""
"""The first option of every optional choice question (and the answer when none is picked)."""


@dataclass(frozen=True)
class View:
    """What the interface shows now.

    Attributes
    ----------
    phase:
        ``consent``, ``item``, ``done``, ``withdrawn`` or ``erased`` (withdrawn, every answer
        deleted).
    item:
        The current page (phase ``item``).
    position, total:
        0-based index of the page and the number of pages.
    number, count:
        The page's number among the counted pages (1-based; 0 for instructions and
        practice) and how many there are: "Page number of count".
    answers:
        Ratings chosen so far on this page (restored after a reload).
    can_next:
        Every question of the page is answered.
    played:
        The page's clip has played to its end (:meth:`Session.played`); always True on a
        page without a clip, or when the study does not ask for it (``require_play``).
    attempts:
        Wrong tries of the comprehension check so far (its page shows the instructions again
        after one).
    """

    phase: str
    group: str
    item: Item | None = None
    position: int = 0
    total: int = 0
    answers: dict[str, int] = field(default_factory=dict)
    can_next: bool = False
    number: int = 0
    count: int = 0
    played: bool = True
    attempts: int = 0


def parse_rating(raw: Any) -> int:
    """A rating 1–5 from a client value (an int or a digit string); else :class:`InvalidInput`."""
    if isinstance(raw, bool):
        raise InvalidInput(f"rating must be a number 1-5, got {raw!r}")
    if isinstance(raw, str):
        if not re.fullmatch(r"[0-9]{1,12}", raw.strip(), flags=re.ASCII):
            raise InvalidInput(f"rating must be a number 1-5, got {raw[:40]!r}")
        raw = int(raw.strip())
    if not isinstance(raw, int):
        raise InvalidInput(f"rating must be a number 1-5, got {raw!r}")
    if not 1 <= raw <= 5:
        raise InvalidInput(f"rating must be between 1 and 5, got {raw}")
    return raw


def _hash_token(token: str) -> str:
    return hashlib.sha256(token.encode()).hexdigest()


def active_seconds(events: list[tuple[float, str]]) -> float:
    """Seconds a page was on screen, from its ``(t, kind)`` events in time order.

    Each ``shown`` (the page drawn in a browser: first showing, or a resume) starts a
    stretch; it ends at a ``left`` (the browser went away) or at the last event before the
    next ``shown`` (a choice, the submit). Time between leaving and coming back is not counted,
    nor a stretch in which nothing happened before the browser vanished unannounced.
    """
    total, start, last = 0.0, None, None
    for t, kind in events:
        if kind == "shown":
            if start is not None:
                total += last - start
            start = last = t
        elif start is not None:
            last = t
            if kind == "left":
                total += last - start
                start = None
    if start is not None:
        total += last - start
    return total


class Session(QualitySteps):
    """One browser's progress; every method reads and writes the database.

    Obtain sessions from :meth:`StudyService.connect`, never directly. A new visitor's
    session has no participant row until :meth:`consent`: visitors who never consent are
    not participants (not counted, exported or balanced into a group).

    Attributes
    ----------
    pid, token:
        The participant id and the secret resume token of this browser.
    stored:
        The browser already holds ``pid`` and ``token`` (they came from its storage, or
        ``remember`` was called).
    from_link:
        The id came from the recruitment link (the consent page says so).
    group_choice:
        The group a preview asked for (``None``: balanced).
    """

    def __init__(self, service: StudyService, pid: str, token: str,
                 participant: Participant | None, stored: bool,
                 remember: Callable[[str, str], None] | None = None, from_link: bool = False,
                 panel: dict[str, str] | None = None):
        self.service = service
        self.panel = dict(panel or {})
        """The panel's ids from the link (stored with the participant at consent)."""
        self.pid = pid
        self.token = token
        self.stored = stored
        self.remember = remember
        self.from_link = from_link
        self.group_choice: str | None = None
        self.erased = False
        """This browser's participant was erased (it is told so; nothing is stored again)."""
        self.participant: Participant | None = None
        self.group = ""
        self.items: list[Item] = []
        self._index: dict[str, int] = {}
        self._counted: list[int] = []
        if participant is not None:
            self._adopt(participant)

    def _adopt(self, participant: Participant) -> None:
        self.participant = participant
        self.group = participant.group
        self.items = self.service.study.sequence(participant.group, participant.seed)
        self._index = {it.id: i for i, it in enumerate(self.items)}
        self._counted = [i for i, it in enumerate(self.items) if it.kind in COUNTED]

    @property
    def _store(self) -> Storage:
        return self.service.storage

    @property
    def preview(self) -> bool:
        """A preview session (nothing it does reaches the study's database)."""
        return self.service.preview

    def _current(self) -> tuple[str, int]:
        if self.participant is None or self.participant.consented is None:
            return "consent", 0  # (rows of earlier versions were created before consent)
        status = self._store.status(self.pid)
        if status.get("erased"):
            return "erased", 0
        if status.get("excluded"):
            return "excluded", 0
        if status.get("withdrawn") is not None:
            return "withdrawn", 0
        done = self._store.submitted_items(self.pid)
        for i, it in enumerate(self.items):
            if it.id not in done:
                return "item", i
        return "done", len(self.items)

    def _drafts(self, item: Item) -> tuple[dict[str, int], dict[str, float], float | None]:
        answers: dict[str, int] = {}
        times: dict[str, float] = {}
        shown: float | None = None
        for _pid, t, kind, _item, question, value in self._store.events(self.pid, item.id):
            if kind == "shown" and shown is None:
                shown = t
            elif kind == "choose" and question in item.questions and value is not None:
                answers[question], times[question] = int(value), t
        return answers, times, shown

    def view(self, mark_shown: bool = True) -> View:
        """The current page; logs its first showing (the start of its response time)."""
        if self.participant is None:
            return View("erased" if self.erased else "consent", self.group)
        with self.service.lock(self.pid):
            phase, pos = self._current()
            if phase != "item":
                if phase == "done":
                    self._store.set_timestamp(self.pid, "finished")
                return View(phase, self.group, position=pos, total=len(self.items),
                            count=len(self._counted))
            item = self.items[pos]
            answers, _, shown = self._drafts(item)
            if shown is None and mark_shown:
                self._store.log_event(self.pid, "shown", item.id)
            number = self._counted.index(pos) + 1 if pos in self._counted else 0
            tries = 0 if item.kind != "comprehension" else sum(
                e[2] == "comprehension" for e in self._store.events(self.pid, item.id))
            return View("item", self.group, item, pos, len(self.items), answers,
                        all(q in answers for q in item.questions), number, len(self._counted),
                        not self._needs_play(item), tries)

    def resumed(self) -> View:
        """The current page drawn again in a new browser connection (a reload, a resume):
        logs another ``shown``, so that the time away is not response time
        (:func:`active_seconds`)."""
        if self.participant is None:
            return self.view()
        with self.service.lock(self.pid):
            phase, pos = self._current()
            seen = phase == "item" and any(
                e[2] == "shown" for e in self._store.events(self.pid, self.items[pos].id))
            if seen:
                self._store.log_event(self.pid, "shown", self.items[pos].id)
            return self.view()

    def left(self) -> None:
        """The browser showing the current page went away (logs ``left``)."""
        if self.participant is None:
            return
        with self.service.lock(self.pid):
            phase, pos = self._current()
            if phase == "item":
                self._store.log_event(self.pid, "left", self.items[pos].id)

    def consent(self) -> View:
        """Record consent (idempotent); a new visitor becomes a participant here.

        ``remember`` (when the browser does not hold the credentials yet) is called before
        the participant is stored. An id that another browser created first (the same
        recruitment link opened twice) is refused with :class:`InvalidInput`: the first
        browser keeps it, unless the organiser reset its access (then this browser takes the
        participant over, at their next unanswered page).
        """
        with self.service.lock(self.pid):
            if self.participant is None:
                p = self._store.participant(self.pid)
                mine = _hash_token(self.token)
                if p is None or p.token_hash == "":
                    if not self.stored and self.remember is not None:
                        self.remember(self.pid, self.token)
                    self.stored = True
                if p is None:
                    groups = (self.group_choice,) if self.group_choice else GROUPS
                    p = self._store.create_participant(
                        self.pid, groups, secrets.randbits(31), mine, consented=True,
                        panel=json.dumps(self.panel, sort_keys=True) if self.panel else "",
                        consent_version=self.service.consent_version)
                elif p.token_hash == "" and self._store.claim(self.pid, mine):
                    p = self._store.participant(self.pid)
                if p is None or not hmac.compare_digest(p.token_hash, mine):
                    raise InvalidInput(self.service.refusal())
                self._adopt(p)
            if self.participant is not None and self.participant.consented is None:
                self._store.set_timestamp(self.pid, "consented", self.service.consent_version)
                self._adopt(self._store.participant(self.pid) or self.participant)
        return self.view()

    def _check_item(self, item_id: Any) -> Item:
        phase, pos = self._current()
        label = self.service.study.flow.label  # what the participant reads, in its language
        if phase in ("consent", "withdrawn", "erased", "excluded", "done"):
            raise InvalidInput(label({"consent": "error_consent", "withdrawn": "error_withdrawn",
                                      "erased": "error_withdrawn", "excluded": "error_excluded",
                                      "done": "error_finished"}[phase]))
        item = self.items[pos]
        if item_id != item.id:
            raise InvalidInput(label("error_not_current", item=repr(item_id),
                                     current=repr(item.id)))
        return item

    def choose(self, item_id: str, question: str, raw_value: Any) -> View:
        """Choose a rating on the current page (a draft until Next, logged as an event)."""
        with self.service.lock(self.pid):
            item = self._check_item(item_id)
            if question not in item.questions:
                raise InvalidInput(f"page {item.id!r} asks no question {question!r}")
            value = parse_rating(raw_value)
            if self._needs_play(item):
                raise InvalidInput("please watch the clip to its end before rating")
            self._store.log_event(self.pid, "choose", item.id, question, value)
        return self.view()

    def next(self, item_id: str, extra: dict[str, Any] | None = None) -> View:
        """Submit the current page (all questions answered) and move on.

        ``extra``: the optional questions' answers (``questions`` page only; each one a
        string, checked against the study config). The answers are committed durably before
        the next page is returned. Next on a page that is submitted already (a double click,
        a retry after a lost reply) stores nothing and returns the current page, without a
        warning.
        """
        with self.service.lock(self.pid):
            if self.participant is not None and item_id in self._index \
                    and item_id in self._store.submitted_items(self.pid):
                return self.view()
            item = self._check_item(item_id)
            answers, times, shown = self._drafts(item)
            missing = [q for q in item.questions if q not in answers]
            if missing:
                raise InvalidInput(self.service.study.flow.label(
                    "error_missing", missing=", ".join(missing)))
            pos = self._index[item.id]
            if shown is None:
                shown = min(times.values()) if times else self._store.log_event(
                    self.pid, "shown", item.id)
            if item.kind == "comprehension":
                self._comprehension(item, pos, extra or {}, shown)
            elif item.kind == "questions":
                self._store.submit_text(self.pid, item.id, pos, self._extra(extra or {}), shown)
            else:
                if extra:
                    raise InvalidInput(f"page {item.id!r} takes no free answers")
                self._store.submit(self.pid, item.id, pos, answers, shown, times)
        return self.view()

    def _extra(self, extra: dict[str, Any]) -> dict[str, str]:
        """The optional answers, checked: known questions, a listed option, short text."""
        qs = {q.id: q for q in self.service.study.flow.questions}
        out = {}
        for qid, value in extra.items():
            if qid not in qs:
                raise InvalidInput(f"no optional question {str(qid)[:40]!r}")
            if not isinstance(value, str):
                raise InvalidInput(f"the answer to {qid!r} must be text, got {value!r}")
            q = qs[qid]
            if q.kind == "choice":
                prefer_not = self.service.study.flow.label("prefer_not")  # in its language
                if value not in (prefer_not, *q.options):
                    raise InvalidInput(f"{value[:40]!r} is not an option of {qid!r}")
                if value == prefer_not:
                    continue
            else:
                value = value.strip()
                if len(value) > TEXT_MAX:
                    raise InvalidInput(f"the answer to {qid!r} is {len(value)} characters "
                                       f"long; at most {TEXT_MAX} are kept")
                if not value:
                    continue
            out[qid] = value
        return out

    def completion_code(self) -> str:
        """The code the last page shows ('' when the study config asks for none)."""
        code = self.service.study.flow.completion_code
        if self.participant is None or not code:
            return code if code != "auto" else ""
        if code == "auto":  # one per study (a panel checks one code), made once and stored
            code = self._store.study_code(secrets.token_hex(4).upper())
        return self._store.completion_code(self.pid, code)


class StudyService:
    """Identifies participants and hands out their sessions.

    Parameters
    ----------
    study:
        The built study.
    storage:
        Its database.
    preview:
        A preview service: its storage is a throwaway in-memory database (the organiser
        tries the study; nothing is counted, exported or balanced).
    """

    def __init__(self, study: Study, storage: Storage, preview: bool = False):
        self.study = study
        self.storage = storage
        self.preview = preview
        secret = Path(study.root) / LINK_SECRET
        mode = study.flow.signed_links
        if mode == "true" and not preview:
            ensure_link_secret(study.root)
        self.link_secret = secret.read_bytes().strip() if secret.is_file() else b""
        self.signed_links = mode == "true" or (
            mode == "auto" and bool(self.link_secret) and not study.flow.panel)
        """Links must carry their id's signature (``&sig=``)."""
        self._locks: dict[str, threading.RLock] = {}
        self._locks_guard = threading.Lock()
        self.consent_version = text_version(study.flow.consent)
        """The consent text's version, stored with each consent (and in the export)."""
        self._clip_seconds: dict[str, float] = {}

    def clip_seconds(self, rel: str) -> float:
        """Seconds one play of the study's clip ``rel`` takes (0 for a still image)."""
        if rel not in self._clip_seconds:
            from core.study.clips import gif_seconds

            path = self.study.file(rel)
            data = path.read_bytes() if path.suffix.lower() == ".gif" else b""
            self._clip_seconds[rel] = gif_seconds(data, str(path)) if data else 0.0
        return self._clip_seconds[rel]

    @classmethod
    def for_preview(cls, study: Study) -> StudyService:
        """A service whose participants live in memory only (``?preview=1``)."""
        return cls(study, Storage(":memory:"), preview=True)

    def lock(self, pid: str) -> threading.RLock:
        """The lock serialising one participant's calls in this process."""
        with self._locks_guard:
            return self._locks.setdefault(pid, threading.RLock())

    def connect(self, stored_pid: str | None = None, stored_token: str | None = None,
                link_pid: str | None = None,
                remember: Callable[[str, str], None] | None = None, sig: str | None = None,
                panel: dict[str, str | None] | None = None) -> tuple[Session, str]:
        """Resume a participant or open a new visitor's session; returns it and its token.

        Parameters
        ----------
        stored_pid, stored_token:
            What the browser kept from an earlier visit (``client.local_storage``).
        link_pid:
            A participant id from the recruitment link (``?pid=``, or the panel's parameter);
            validated, and checked against ``sig`` when the study signs its links.
        sig:
            The link's signature of ``link_pid`` (:func:`sign_pid`).
        panel:
            The panel's study and session ids from the link (``study``, ``session``).
        remember:
            Called by :meth:`Session.consent` with ``(pid, token)`` of a new participant
            *before* it is stored, so the browser holds its credentials first: a crash in
            between leaves a browser that can still resume (its stored id is then created
            when it consents again), never a stored participant that nobody can resume.

        Nothing is written here: a participant row is created at consent. A participant is
        resumed only with their token: knowing another participant's id is not enough to
        see or change their answers, and a recruitment id belongs to the first browser that
        consented with it (until the organiser resets its access).
        """
        if link_pid is not None and not _PID_RE.fullmatch(link_pid):
            raise InvalidInput(self.refusal())
        if link_pid and self.signed_links and not (
                sig and hmac.compare_digest(sign_pid(self.link_secret, link_pid), str(sig))):
            raise InvalidInput(self.refusal())
        ids: dict[str, str] = {}
        for key, value in (panel or {}).items():
            if value:
                if not _PANEL_RE.fullmatch(value):
                    raise InvalidInput(self.refusal())
                ids[key] = value
        if link_pid:
            ids["pid"] = link_pid
        if stored_pid and stored_token and _PID_RE.fullmatch(stored_pid) \
                and (not link_pid or link_pid == stored_pid):
            p = self.storage.participant(stored_pid)
            if p is None:  # credentials handed out, then no consent (or the server stopped)
                s = Session(self, stored_pid, stored_token, None, stored=True,
                            from_link=bool(link_pid))
                # or erased: their own browser (the token proves it) is told so
                s.erased = self.storage.erased(stored_pid, _hash_token(stored_token))
                return s, stored_token
            if hmac.compare_digest(p.token_hash, _hash_token(stored_token)):
                return Session(self, stored_pid, stored_token, p, stored=True), stored_token
        pid = link_pid or secrets.token_hex(8)
        if link_pid:
            p = self.storage.participant(pid)
            if p is not None and p.token_hash != "":  # "" : reset by the organiser
                raise InvalidInput(self.refusal())  # never says that the id exists
        token = secrets.token_urlsafe(18)
        return Session(self, pid, token, None, stored=False, remember=remember,
                       from_link=bool(link_pid), panel=ids), token

    def refusal(self) -> str:
        """The one neutral text for a link that cannot be used (malformed, unsigned, wrongly
        signed, or taken by another browser): it never tells whether an id exists."""
        flow = self.study.flow
        return flow.bad_link.format(contact=flow.contact)

    def progress(self) -> list[dict[str, Any]]:
        """Per participant: group, pages answered and total, consent, finish and last-activity
        times, duration, attention result, withdrawal, status (``active``, ``finished``,
        ``dropped out``, ``withdrawn``, ``excluded``: by the comprehension check)."""
        import time

        rows = []
        counts: dict[str, set[str]] = {}
        attention: dict[str, bool] = {}
        for r in self.storage.responses():
            counts.setdefault(r["pid"], set()).add(r["item"])
            if r["item"] == "attention":
                ok = r["value"] == self.study.attention_value
                attention[r["pid"]] = attention.get(r["pid"], True) and ok
        for pid, item in self.storage.submitted_pairs():
            counts.setdefault(pid, set()).add(item)
        last = self.storage.last_activity()
        status = self.storage.statuses()
        idle = self.study.flow.inactive_minutes * 60
        now = time.time()
        for p in self.storage.participants():
            total = len(self.study.sequence(p.group, p.seed))
            st = status.get(p.pid, {})
            seen = last.get(p.pid, p.created)
            if st.get("withdrawn") is not None:
                state = "withdrawn"
            elif st.get("excluded"):
                state = "excluded"
            elif p.finished is not None:
                state = "finished"
            elif now - seen > idle:
                state = "dropped out"
            else:
                state = "active"
            start = p.consented or p.created
            rows.append({"pid": p.pid, "group": p.group, "answered": len(counts.get(p.pid, ())),
                         "total": total, "consented": p.consented, "finished": p.finished,
                         "created": p.created, "last_activity": seen,
                         "duration_s": (p.finished - start) if p.finished else None,
                         "attention_passed": attention.get(p.pid),
                         "withdrawn": st.get("withdrawn"),
                         "completion_code": st.get("completion_code") or "",
                         "reset": p.token_hash == "", "status": state})
        return rows

    def withdraw(self, pid: str) -> None:
        """Withdraw ``pid`` (organiser): no more answers; flagged ``withdrawn`` in the export."""
        if self.storage.participant(pid) is None:
            raise InvalidInput(f"no participant {pid[:80]!r}")
        self.storage.withdraw(pid)

    def erase(self, pid: str) -> None:
        """Erase ``pid`` on their request (organiser): every answer and event deleted, one
        audit row kept (:meth:`Storage.erase`)."""
        if not self.storage.erase(pid, "organiser"):
            raise InvalidInput(f"no participant {pid[:80]!r}")

    def reset_access(self, pid: str) -> None:
        """Let the next browser that opens ``pid``'s link take the participant over (for one
        who lost their browser's data or switched devices); their answers stay."""
        if self.storage.participant(pid) is None:
            raise InvalidInput(f"no participant {pid[:80]!r}")
        self.storage.reset_token(pid)
