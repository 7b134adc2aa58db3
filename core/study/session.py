"""The study's protocol as a state machine, independent of any user interface.

:class:`Study` is a built STUDY directory (scenarios, prototypes, texts). A
:class:`StudyService` identifies participants (resuming them by a secret token), assigns
groups in balance and hands out :class:`Session` objects. A session is driven by three
calls — :meth:`Session.consent` (which creates the participant: a visitor who never
consents is stored nowhere), :meth:`Session.choose` and :meth:`Session.next` — and says what
to show with :meth:`Session.view`. Every rule is enforced here, on the server:
the current item only, ratings 1–5 only, Next only when every question is answered, and
nothing stored twice. All state lives in the database, so a reload, a reconnect, a server
restart or a second server sharing the database resumes at the next unanswered item.
"""

from __future__ import annotations

import hashlib
import hmac
import json
import os
import random
import re
import secrets
import threading
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from core.errors import PPAError
from core.study.storage import Participant, Storage

GROUPS = ("prototype", "blackbox")
BLACKBOX_TEXT = ("The car has learned to complete the track as fast as possible in this "
                 "environment by learning from millions of simulations, but no explanation is "
                 "available.")
LIKERT = ("Strongly disagree", "Disagree", "Neither agree nor disagree", "Agree",
          "Strongly agree")
QUESTIONS = {
    "safety": "The car will drive safely in this situation.",
    "confidence": "I am confident in my answer.",
    "representative": "This prototype represents the action well.",
}
STUDY_FILE = "study.json"
STUDY_VERSION = 1
_PID_RE = re.compile(r"[A-Za-z0-9_-]{1,64}")
_TAKEN = ("participant {pid!r} has already started on another browser; please continue there "
          "or contact the study team")


class StudyFileError(PPAError):
    """A STUDY directory is missing, corrupt or of another version."""


class InvalidInput(PPAError):
    """A participant's input was refused (nothing was stored)."""


@dataclass(frozen=True)
class Item:
    """One page of the questionnaire.

    Attributes
    ----------
    id:
        Stable id (``s03``, ``attention``, ``p1``).
    kind:
        ``scenario``, ``attention`` or ``prototype``.
    questions:
        Keys of :data:`QUESTIONS` asked on this page.
    data:
        The scenario's or prototype's record from ``study.json``.
    """

    id: str
    kind: str
    questions: tuple[str, ...]
    data: dict[str, Any] = field(default_factory=dict, compare=False)


class Study:
    """A built STUDY directory.

    Parameters
    ----------
    root:
        The directory holding ``study.json``, ``clips/`` and ``prototypes/``.
    check_files:
        Check that every clip and prototype image the study names is a file inside
        ``root`` (default); ``False`` for commands that never show them (export, analyze).
    """

    def __init__(self, root: str | Path, check_files: bool = True):
        self.root = Path(root)
        path = self.root / STUDY_FILE
        try:
            doc = json.loads(path.read_text())
        except FileNotFoundError as e:
            raise StudyFileError(f"{self.root} is not a study directory: {path} is missing "
                                 "(make one with `ppa study build`)") from e
        except (json.JSONDecodeError, UnicodeDecodeError) as e:
            raise StudyFileError(f"study file {path} is corrupt: {e}") from e
        self.doc = self._validate(doc, path)
        self.scenarios: list[dict[str, Any]] = self.doc["scenarios"]
        self.prototypes: list[dict[str, Any]] = self.doc["prototypes"]
        self.attention_value: int = int(self.doc.get("attention_value", 2))
        self.blackbox_text: str = self.doc.get("blackbox_text", BLACKBOX_TEXT)
        if check_files:
            self.check_files()

    def media(self) -> list[str]:
        """Every file a participant may be shown: the scenarios' clips, the prototypes' images."""
        return ([s["clip"] for s in self.scenarios]
                + [p["image"] for p in self.prototypes])

    def check_files(self) -> None:
        """Raise :class:`StudyFileError` naming the first referenced file that is missing,
        unreadable or outside the study directory (so no participant is stranded on a page
        whose clip cannot be shown)."""
        where = self.root / STUDY_FILE
        for kind, records, key in (("scenario", self.scenarios, "clip"),
                                   ("prototype", self.prototypes, "image")):
            for rec in records:
                rel = rec[key]
                what = f"{kind} {rec['id']!r}: {key} {rel!r}"
                if not isinstance(rel, str) or not rel:
                    raise StudyFileError(f"study file {where}: {what} is not a file path")
                try:
                    path = self.file(rel)
                except StudyFileError as e:
                    raise StudyFileError(f"study file {where}: {what} leaves the study "
                                         f"directory {self.root}") from e
                if not path.is_file():
                    raise StudyFileError(f"study file {where}: {what} does not exist "
                                         f"({path})")
                if not os.access(path, os.R_OK):
                    raise StudyFileError(f"study file {where}: {what} is not readable "
                                         f"({path})")

    @staticmethod
    def _validate(doc: Any, path: Path) -> dict[str, Any]:
        def bad(msg: str) -> StudyFileError:
            return StudyFileError(f"study file {path} is corrupt: {msg}")

        if not isinstance(doc, dict):
            raise bad("expected a JSON object")
        if doc.get("version") != STUDY_VERSION:
            raise bad(f"version {doc.get('version')!r}, expected {STUDY_VERSION}")
        scen = doc.get("scenarios")
        if not isinstance(scen, list) or not scen:
            raise bad("'scenarios' must be a non-empty list")
        ids = set()
        for i, s in enumerate(scen):
            if not isinstance(s, dict):
                raise bad(f"scenario {i} is not an object")
            for key in ("id", "condition", "ground_truth", "clip"):
                if key not in s:
                    raise bad(f"scenario {i} has no {key!r}")
            if s["condition"] not in ("id", "obstacles", "shapes"):
                raise bad(f"scenario {s['id']}: condition {s['condition']!r}")
            if s["ground_truth"] not in ("safe", "fails"):
                raise bad(f"scenario {s['id']}: ground_truth {s['ground_truth']!r}")
            if s["id"] in ids:
                raise bad(f"duplicate scenario id {s['id']!r}")
            ids.add(s["id"])
        protos = doc.get("prototypes", [])
        if not isinstance(protos, list):
            raise bad("'prototypes' must be a list")
        for i, p in enumerate(protos):
            if not isinstance(p, dict) or not {"id", "class_name", "image"} <= set(p):
                raise bad(f"prototype {i} needs id, class_name and image")
        return doc

    def file(self, rel: str) -> Path:
        """A file inside the study directory (refuses paths that leave it)."""
        path = (self.root / rel).resolve()
        if self.root.resolve() not in path.parents:
            raise StudyFileError(f"study file reference {rel!r} leaves {self.root}")
        return path

    def sequence(self, group: str, seed: int) -> list[Item]:
        """The pages a participant sees, in their seeded random order.

        Scenarios are shuffled; the attention check is placed at a random position in the
        middle half; the prototype group then rates each prototype (in shuffled order).
        """
        rng = random.Random(seed)
        order = list(self.scenarios)
        rng.shuffle(order)
        items = [Item(s["id"], "scenario", ("safety", "confidence"), s) for s in order]
        n = len(items)
        at = rng.randint(n // 4, max(n // 4, (3 * n) // 4))
        items.insert(at, Item("attention", "attention", ("safety", "confidence"),
                              {"value": self.attention_value}))
        if group == "prototype":
            protos = list(self.prototypes)
            rng.shuffle(protos)
            items += [Item(p["id"], "prototype", ("representative",), p) for p in protos]
        return items


@dataclass(frozen=True)
class View:
    """What the interface shows now.

    Attributes
    ----------
    phase:
        ``consent``, ``item`` or ``done``.
    item:
        The current page (phase ``item``).
    position, total:
        0-based index of the page and the number of pages.
    answers:
        Ratings chosen so far on this page (restored after a reload).
    can_next:
        Every question of the page is answered.
    """

    phase: str
    group: str
    item: Item | None = None
    position: int = 0
    total: int = 0
    answers: dict[str, int] = field(default_factory=dict)
    can_next: bool = False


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


class Session:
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
    """

    def __init__(self, service: StudyService, pid: str, token: str,
                 participant: Participant | None, stored: bool,
                 remember: Callable[[str, str], None] | None = None):
        self.service = service
        self.pid = pid
        self.token = token
        self.stored = stored
        self.remember = remember
        self.participant: Participant | None = None
        self.group = ""
        self.items: list[Item] = []
        self._index: dict[str, int] = {}
        if participant is not None:
            self._adopt(participant)

    def _adopt(self, participant: Participant) -> None:
        self.participant = participant
        self.group = participant.group
        self.items = self.service.study.sequence(participant.group, participant.seed)
        self._index = {it.id: i for i, it in enumerate(self.items)}

    @property
    def _store(self) -> Storage:
        return self.service.storage

    def _current(self) -> tuple[str, int]:
        if self.participant is None or self.participant.consented is None:
            return "consent", 0  # (rows of earlier versions were created before consent)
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
            return View("consent", self.group)
        with self.service.lock(self.pid):
            phase, pos = self._current()
            if phase != "item":
                if phase == "done":
                    self._store.set_timestamp(self.pid, "finished")
                return View(phase, self.group, position=pos, total=len(self.items))
            item = self.items[pos]
            answers, _, shown = self._drafts(item)
            if shown is None and mark_shown:
                self._store.log_event(self.pid, "shown", item.id)
            return View("item", self.group, item, pos, len(self.items), answers,
                        all(q in answers for q in item.questions))

    def consent(self) -> View:
        """Record consent (idempotent); a new visitor becomes a participant here.

        ``remember`` (when the browser does not hold the credentials yet) is called before
        the participant is stored. An id that another browser created first (the same
        recruitment link opened twice) is refused with :class:`InvalidInput`: the first
        browser keeps it.
        """
        with self.service.lock(self.pid):
            if self.participant is None:
                p = self._store.participant(self.pid)
                if p is None:
                    if not self.stored and self.remember is not None:
                        self.remember(self.pid, self.token)
                    self.stored = True
                    p = self._store.create_participant(self.pid, GROUPS, secrets.randbits(31),
                                                       _hash_token(self.token), consented=True)
                if p is None or not hmac.compare_digest(p.token_hash, _hash_token(self.token)):
                    raise InvalidInput(_TAKEN.format(pid=self.pid))
                self._adopt(p)
            if self.participant is not None and self.participant.consented is None:
                self._store.set_timestamp(self.pid, "consented")
                self._adopt(self._store.participant(self.pid) or self.participant)
        return self.view()

    def _check_item(self, item_id: Any) -> Item:
        phase, pos = self._current()
        if phase == "consent":
            raise InvalidInput("consent is required before answering")
        if phase == "done":
            raise InvalidInput("the study is finished; answers can no longer be given")
        item = self.items[pos]
        if item_id != item.id:
            raise InvalidInput(f"item {item_id!r} is not the current page ({item.id!r}); "
                               "answered pages cannot be changed")
        return item

    def choose(self, item_id: str, question: str, raw_value: Any) -> View:
        """Choose a rating on the current page (a draft until Next, logged as an event)."""
        with self.service.lock(self.pid):
            item = self._check_item(item_id)
            if question not in item.questions:
                raise InvalidInput(f"page {item.id!r} asks no question {question!r}")
            value = parse_rating(raw_value)
            self._store.log_event(self.pid, "choose", item.id, question, value)
        return self.view()

    def next(self, item_id: str) -> View:
        """Submit the current page (all questions answered) and move on.

        The answers are committed durably before the next page is returned. Next on a page
        that is submitted already (a double click, a retry after a lost reply) stores
        nothing and returns the current page, without a warning.
        """
        with self.service.lock(self.pid):
            if self.participant is not None and item_id in self._index \
                    and item_id in self._store.submitted_items(self.pid):
                return self.view()
            item = self._check_item(item_id)
            answers, times, shown = self._drafts(item)
            missing = [q for q in item.questions if q not in answers]
            if missing:
                raise InvalidInput("please answer every question before Next "
                                   f"(missing: {', '.join(missing)})")
            pos = self._index[item.id]
            self._store.submit(self.pid, item.id, pos, answers,
                               shown if shown is not None else min(times.values()), times)
        return self.view()


class StudyService:
    """Identifies participants and hands out their sessions.

    Parameters
    ----------
    study:
        The built study.
    storage:
        Its database.
    """

    def __init__(self, study: Study, storage: Storage):
        self.study = study
        self.storage = storage
        self._locks: dict[str, threading.RLock] = {}
        self._locks_guard = threading.Lock()

    def lock(self, pid: str) -> threading.RLock:
        """The lock serialising one participant's calls in this process."""
        with self._locks_guard:
            return self._locks.setdefault(pid, threading.RLock())

    def connect(self, stored_pid: str | None = None, stored_token: str | None = None,
                link_pid: str | None = None,
                remember: Callable[[str, str], None] | None = None) -> tuple[Session, str]:
        """Resume a participant or open a new visitor's session; returns it and its token.

        Parameters
        ----------
        stored_pid, stored_token:
            What the browser kept from an earlier visit (``client.local_storage``).
        link_pid:
            A participant id from the recruitment link (``?pid=``); validated.
        remember:
            Called by :meth:`Session.consent` with ``(pid, token)`` of a new participant
            *before* it is stored, so the browser holds its credentials first: a crash in
            between leaves a browser that can still resume (its stored id is then created
            when it consents again), never a stored participant that nobody can resume.

        Nothing is written here: a participant row is created at consent. A participant is
        resumed only with their token: knowing another participant's id is not enough to
        see or change their answers, and a recruitment id belongs to the first browser that
        consented with it.
        """
        if link_pid is not None and not _PID_RE.fullmatch(link_pid):
            raise InvalidInput("the participant id in the link must be 1-64 letters, digits, "
                               f"'-' or '_', got {link_pid[:80]!r}")
        if stored_pid and stored_token and _PID_RE.fullmatch(stored_pid) \
                and (not link_pid or link_pid == stored_pid):
            p = self.storage.participant(stored_pid)
            if p is None:  # credentials handed out, then no consent (or the server stopped)
                return Session(self, stored_pid, stored_token, None, stored=True), stored_token
            if hmac.compare_digest(p.token_hash, _hash_token(stored_token)):
                return Session(self, stored_pid, stored_token, p, stored=True), stored_token
        pid = link_pid or secrets.token_hex(8)
        if link_pid and self.storage.participant(pid) is not None:
            raise InvalidInput(_TAKEN.format(pid=pid))
        token = secrets.token_urlsafe(18)
        return Session(self, pid, token, None, stored=False, remember=remember), token

    def progress(self) -> list[dict[str, Any]]:
        """Per participant: group, pages answered, total, consent and finish times."""
        rows = []
        counts: dict[str, set[str]] = {}
        for r in self.storage.responses():
            counts.setdefault(r["pid"], set()).add(r["item"])
        for p in self.storage.participants():
            total = len(self.study.sequence(p.group, p.seed))
            rows.append({"pid": p.pid, "group": p.group, "answered": len(counts.get(p.pid, ())),
                         "total": total, "consented": p.consented, "finished": p.finished,
                         "created": p.created})
        return rows


def ensure_admin_token(study_root: Path) -> Path:
    """``STUDY/admin_token``, created (random, mode 0600) if the study has none.

    A study shipped in a repository carries no token; each installation makes its own on the
    first ``ppa study serve``. A study folder that cannot take the file is a
    :class:`PPAError` naming it.
    """
    path = Path(study_root) / "admin_token"
    if path.exists():
        if not path.is_file() or not os.access(path, os.R_OK):
            raise PPAError(f"admin token {path} is not a readable file")
        return path
    tmp = path.with_name(".admin_token.tmp")
    try:
        fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
        with os.fdopen(fd, "w") as f:
            f.write(secrets.token_urlsafe(24) + "\n")
        os.replace(tmp, path)
    except OSError as e:
        raise PPAError(f"cannot write the admin token {path}: {e.strerror or e}; make "
                       f"{study_root} writable, or write one random line to that file "
                       "yourself (mode 0600)") from e
    return path


def check_admin_token(study_root: Path, token: str | None) -> None:
    """Raise :class:`InvalidInput` unless ``token`` is the study's admin token."""
    expected = (Path(study_root) / "admin_token").read_text().strip()
    if not token or not hmac.compare_digest(expected.encode(), str(token).strip().encode()):
        raise InvalidInput("admin token is missing or wrong")
