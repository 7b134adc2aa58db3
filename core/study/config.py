"""Configs of the ``ppa study`` commands (parsed by tyro) and of a study build (TOML)."""

from __future__ import annotations

import re
import sys
from dataclasses import MISSING, dataclass, field, fields
from pathlib import Path
from typing import Annotated, Any

import tyro

from core.errors import PPAError
from core.study import texts
from core.study.comprehension import (
    ComprehensionQuestion,
    default_comprehension,
    parse_comprehension,
    question_tables,
)
from core.study.labels import LABEL_PLACEHOLDERS, LABELS

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib


def read_toml(path: Path) -> dict[str, Any]:
    """The TOML document at ``path``, or a :class:`PPAError` naming the file and the fault."""
    try:
        return tomllib.loads(path.read_text())
    except FileNotFoundError as e:
        raise PPAError(f"study config {path} does not exist") from e
    except tomllib.TOMLDecodeError as e:
        raise PPAError(f"study config {path} is not valid TOML: {e}") from e


CURATED_KEYWORDS = ("human", "heuristic")  # BuildSpec.curated values that name a set, not a file


@dataclass
class BuildSpec:
    """What ``ppa study build`` makes: the contents of the study's TOML file."""

    policy: str
    """Path of the CarRacing policy whose decisions the participants judge."""
    out: str = "study"
    """STUDY directory to write (relative paths are relative to the TOML file)."""
    run: str = ""
    """Run directory with ``discovery/prototypes.json`` and ``dataset/`` (the explanation
    group's prototypes); empty: no prototype group material (black-box only is refused)."""
    id_env: str = "CarRacing-v3"
    """In-distribution environment."""
    obstacles_env: str = "PPA/CarRacingObstacles-v0"
    """OOD environment with obstacles on the road."""
    shapes_env: str = "PPA/CarRacingShapes-v0"
    """OOD environment with unusual road shapes."""
    seed: int = 0
    """First episode seed; episode ``i`` of an env uses ``seed + i``."""
    max_episodes: int = 40
    """Episodes tried per environment at most, while looking for scenarios."""
    max_steps: int = 300
    """Policy steps per episode at most."""
    warmup: int = 15
    """Policy steps at the start of an episode never used as a decision point (zoom-in)."""
    clip_len: int = 12
    """Policy steps shown in a clip, ending at the decision point."""
    horizon: int = 25
    """Policy steps after the decision point in which a failure makes the ground truth
    "fails"; a scenario is "safe" when the car stays on the road and hits nothing."""
    min_lead: int = 3
    """For a failing scenario, the clip ends at least this many steps before the failure."""
    off_road_steps: int = 2
    """Consecutive policy steps with all four wheels on grass that count as leaving the road."""
    n_id: int = 10
    """In-distribution scenarios (the protocol: 10, where the agent drives safely)."""
    n_obstacles: int = 5
    """OOD scenarios with obstacles (protocol: 5, where the agent fails)."""
    n_shapes: int = 5
    """OOD scenarios with unusual roads (protocol: 5, where the agent fails)."""
    id_fails: int = 0
    """Of the ``n_id`` in-distribution scenarios, how many fail (the rest are safe). With some
    failing in-distribution and some safe out of it (``obstacles_safe``, ``shapes_safe``), "out
    of distribution" is not the answer by itself; the paper's protocol: 0."""
    obstacles_safe: int = 0
    """Of the ``n_obstacles`` scenarios with obstacles, how many are safe (the rest fail); the
    protocol: 0."""
    shapes_safe: int = 0
    """Of the ``n_shapes`` scenarios on unusual roads, how many are safe (the rest fail); the
    protocol: 0."""
    frame_size: int = 256
    """Side in pixels of the clip frames shown to participants (upscaled 96×96 views)."""
    prototypes_per_class: int | None = None
    """Prototypes shown (and rated) per action class: the run's K (RUN/settings.json), which
    may be left out; a value that disagrees with the run's is refused."""
    attention_value: int = 2
    """The rating the attention check asks for."""
    curated: str = ""
    """The comparison set: ``human`` (the run's RUN/pwnet/human/prototypes.json, curated in the
    viewer), ``heuristic`` (PW-Net's heuristic prototypes of the run, named so: not
    "human-curated"), or a JSON list of ``{"class_name", "image"}`` (image paths relative to
    that file); empty: human when the run has a curated set, else heuristic."""

    def outcomes(self) -> dict[str, dict[str, int]]:
        """Scenarios wanted per condition and ground truth: ``{"id": {"safe": 10, "fails": 0},
        ...}`` (see ``id_fails``, ``obstacles_safe`` and ``shapes_safe``)."""
        return {"id": {"safe": self.n_id - self.id_fails, "fails": self.id_fails},
                "obstacles": {"safe": self.obstacles_safe,
                              "fails": self.n_obstacles - self.obstacles_safe},
                "shapes": {"safe": self.shapes_safe, "fails": self.n_shapes - self.shapes_safe}}

    @classmethod
    def load(cls, path: str | Path) -> BuildSpec:
        """Read and validate a TOML file (keys as the fields of this class)."""
        path = Path(path)
        data = read_toml(path)
        data = dict(data.get("study", data))
        data.pop("participants", None)  # the participant-facing table: ParticipantSpec
        data.pop("quality", None)  # the quality flags' thresholds: QualitySpec
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(data) - known)
        if unknown:
            raise PPAError(f"study config {path}: unknown keys {unknown}; known: {sorted(known)}")
        if "policy" not in data:
            raise PPAError(f"study config {path}: 'policy' is required")
        try:
            spec = cls(**data)
        except TypeError as e:
            raise PPAError(f"study config {path}: {e}") from e
        base = path.parent
        for name in ("policy", "out", "run", "curated"):
            value = getattr(spec, name)
            if name == "curated" and value in CURATED_KEYWORDS:
                continue  # a keyword, not a file
            if value and not Path(value).is_absolute():
                setattr(spec, name, str((base / value).resolve()))
        spec.validate(path)
        ParticipantSpec.from_toml(path)  # a build refuses what a later serve would refuse
        from core.study.quality import QualitySpec

        QualitySpec.from_toml(path)
        return spec

    def validate(self, where: Any = "study config") -> None:
        """Raise :class:`PPAError` for values that cannot work."""
        for name in ("max_episodes", "max_steps", "clip_len", "horizon", "frame_size",
                     "off_road_steps", "prototypes_per_class"):
            if getattr(self, name) is not None and getattr(self, name) < 1:
                raise PPAError(f"{where}: {name} must be >= 1, got {getattr(self, name)}")
        for name, of in (("id_fails", "n_id"), ("obstacles_safe", "n_obstacles"),
                         ("shapes_safe", "n_shapes")):
            if not 0 <= getattr(self, name) <= getattr(self, of):
                raise PPAError(f"{where}: {name} must be between 0 and {of} = "
                               f"{getattr(self, of)}, got {getattr(self, name)}")
        for name in ("n_id", "n_obstacles", "n_shapes", "warmup", "min_lead"):
            if getattr(self, name) < 0:
                raise PPAError(f"{where}: {name} must be >= 0, got {getattr(self, name)}")
        if not 1 <= self.attention_value <= 5:
            raise PPAError(f"{where}: attention_value must be in 1..5")
        if self.min_lead >= self.horizon:
            raise PPAError(f"{where}: min_lead must be < horizon")


GROUP_NAMES = ("prototype", "blackbox")
QUESTION_KINDS = ("choice", "text")


def _default_questions() -> list[OptionalQuestion]:
    return [
        OptionalQuestion("age", "Your age (optional)", "choice",
                         ["18-24", "25-34", "35-44", "45-54", "55-64", "65 or older"]),
        OptionalQuestion("driving", "Do you drive a car? (optional)", "choice",
                         ["Never", "Rarely", "Weekly", "Daily"]),
        OptionalQuestion("ai_experience", "How familiar are you with artificial intelligence? "
                         "(optional)", "choice",
                         ["Not at all", "A little", "Quite", "Very (I work with it)"]),
        OptionalQuestion("comment", "Anything you want to tell us? (optional)", "text", []),
    ]


@dataclass
class OptionalQuestion:
    """One optional question on the page after the ratings (``[[participants.questions]]``)."""

    id: str
    """Key of the answer in the export (letters, digits, ``_``)."""
    text: str
    """The question as shown."""
    kind: str = "choice"
    """``choice`` (a dropdown of ``options``, "prefer not to say" first) or ``text`` (free text,
    at most 2000 characters)."""
    options: list[str] = field(default_factory=list)
    """The choices of a ``choice`` question."""


@dataclass
class ParticipantSpec:
    """What participants read and do: the ``[participants]`` table of the study config.

    Read by ``ppa study serve`` from ``STUDY/study.toml`` (the config ``build`` copied into
    the study; edit it and restart the server, no rebuild needed). Every key is optional.
    Texts are Markdown with the ``{placeholders}`` of :data:`core.study.texts.PLACEHOLDERS`.
    """

    contact: str = texts.CONTACT
    """Who to contact: the researcher and the ethics board (shown on consent, decline,
    debrief and error pages)."""
    minutes: int = 10
    """How long the study takes, as told on the consent page."""
    consent: str = texts.CONSENT
    """Consent page. ``{id_note}`` says how the participant id was made (from the link or
    random)."""
    decline: str = texts.DECLINE
    """Shown after **I do not agree** (nothing is stored)."""
    decline_url: str = ""
    """Where **I do not agree** leads (a recruitment platform's "return" page); empty: none."""
    instructions: str = texts.INSTRUCTIONS
    """Instructions page, after consent."""
    compare_note: str = texts.COMPARE_NOTE
    """The instructions' sentence about the prototype comparison (``{compare_note}``)."""
    practice: bool = True
    """One practice clip (not counted, exported as ``page_kind`` practice) before the first
    situation; needs a study built with a practice clip."""
    practice_text: str = texts.PRACTICE
    """Text above the practice clip."""
    action_text: dict[str, str] = field(default_factory=lambda: {
        "prototype": texts.ACTION_TEXT, "blackbox": texts.ACTION_TEXT})
    """Per group, what it is told about the car's next action (``{action}``); empty: nothing.
    By default both groups are told the same, so that only the prototypes differ. Exported
    per answer as ``told_action``."""
    action_phrases: dict[str, str] = field(default_factory=lambda: dict(texts.ACTION_PHRASES))
    """How an action class reads in a sentence (``left`` -> ``steer left``)."""
    agent_description: str = "policy_card"
    """What both groups read about the agent beside every clip (the same sentence, so that the
    groups differ by the explanation only): ``policy_card`` (default) a true sentence built
    from ``STUDY/policy_card.json`` (how it learned, how many steps); ``paper`` the paper's
    wording, "learned ... from millions of simulations" (a *replication choice*: untrue of the
    shipped agent); any other text is shown as written; empty: nothing."""
    agent_description_groups: list[str] = field(default_factory=lambda: list(GROUP_NAMES))
    """Groups that read ``agent_description``. The paper told the black-box group only (a
    second manipulation beside the explanation): ``["blackbox"]`` replicates that."""
    blackbox_text: str = ""
    """The black-box group's sentence in place of the prototypes; empty:
    :data:`core.study.texts.NO_EXPLANATION`."""
    compare: bool = True
    """The paper's second comparison: per action class, rate PPA's prototype and the
    comparison set's (PW-Net's heuristic prototypes, or the human-curated set of the build's
    ``curated``), blinded (A/B) and in random order; needs a study built with them."""
    compare_groups: list[str] = field(default_factory=lambda: list(GROUP_NAMES))
    """Groups that do the comparison (after all situations)."""
    compare_text: str = texts.COMPARE
    """Text of a comparison page (``{action}``)."""
    questions: list[OptionalQuestion] = field(default_factory=_default_questions)
    """Optional questions (demographics, free text) after the ratings; ``[]``: no such page."""
    debrief: str = texts.DEBRIEF
    """Last page."""
    completion_code: str = "auto"
    """Shown on the last page for a recruitment platform: ``auto`` (one code for the whole study,
    as Prolific checks one: made at the first finish and stored in the database), a fixed code
    (the one Prolific gave), or empty (none)."""
    completion_text: str = texts.COMPLETION
    """How the completion code is shown (``{code}``)."""
    redirect_url: str = ""
    """The recruitment platform's completion URL (``{code}``, ``{pid}``), e.g.
    ``https://app.prolific.com/submissions/complete?cc={code}``: the last page links to it and
    sends the browser there after a few seconds; empty: none."""
    withdrawn_text: str = texts.WITHDRAWN
    """Shown to a participant whom the organiser withdrew."""
    bad_link: str = texts.BAD_LINK
    """Shown for a recruitment link that cannot be used: a malformed id, an unsigned or wrongly
    signed one (``signed_links``), or one another browser has taken. The same neutral text in
    every case: a page never tells whether an id exists."""
    panel: str = ""
    """The recruitment panel whose link parameters carry the participant's ids: ``prolific``
    (``PROLIFIC_PID``, ``STUDY_ID``, ``SESSION_ID``), ``mturk`` (``workerId``, ``hitId``,
    ``assignmentId``), ``sona`` (``id``); empty: ``?pid=`` (:data:`PANELS`)."""
    id_params: dict[str, str] = field(default_factory=dict)
    """The link's parameter names, overriding the panel's: ``{pid = "PROLIFIC_PID",
    study = "STUDY_ID", session = "SESSION_ID"}`` (keys among pid, study, session; pid
    required). Stored with the participant, exported as ``prolific_pid``, ``study_id``,
    ``session_id``."""
    signed_links: str = "auto"
    """Refuse links whose id is not signed (``&sig=``, made by ``ppa study links``): ``true``,
    ``false``, or ``auto`` (default: true once the study has a ``STUDY/link_secret``, that is,
    once ``ppa study links`` made signed links, unless a ``panel`` is named: a panel makes its
    own ids, which carry no signature)."""
    inactive_minutes: float = 30.0
    """The admin view counts a participant who has not finished and did nothing for this long
    as dropped out."""
    language: str = "en"
    """The language of the texts (a BCP 47 tag: ``de``, ``fr-CA``), set on the page for screen
    readers and the browser's hyphenation."""
    labels: dict[str, str] = field(default_factory=lambda: dict(LABELS))
    """Every short string of the pages (``[participants.labels]``): titles (``title_page =
    "Page {number} of {count}"``), buttons (``next``), the statements (``question_safety``), the
    scale (``scale_1`` .. ``scale_5``), captions, alternative texts, notices; the keys and
    defaults are :data:`core.study.labels.LABELS`. A key left out keeps its (English)
    default."""
    require_play: bool = True
    """A clip page's ratings open only once its clip has played to its end (the page says
    so; the server refuses a rating before, and a "played" report sooner than the clip's
    length); replays are logged either way."""
    attention_clip: bool = True
    """The attention check looks like the other pages: one of the study's clips, its text,
    and the instructed answer ("please choose 2 for both questions") above the ratings;
    false: a page with the instruction alone."""
    comprehension: list[ComprehensionQuestion] = field(default_factory=default_comprehension)
    """The comprehension check after the instructions (``[[participants.comprehension]]``:
    ``id``, ``text``, ``options``, ``answer`` the right option's 0-based index); ``[]``: none.
    :mod:`core.study.comprehension`."""
    comprehension_retries: int = 1
    """Tries after a first wrong answer of the comprehension check (the instructions shown
    again); wrong then too, the participant is excluded (``excluded_text``)."""
    excluded_text: str = texts.EXCLUDED
    """Shown to a participant excluded by the comprehension check (no more pages)."""
    erased_text: str = texts.ERASED
    """Shown after a participant withdrew and had their answers deleted (the debrief's
    **Withdraw and delete my answers**, confirmed)."""

    @classmethod
    def from_toml(cls, path: str | Path) -> ParticipantSpec:
        """The ``[participants]`` table of a study config; defaults when the file has none."""
        path = Path(path)
        data = read_toml(path)
        table = data.get("participants", {})
        if not isinstance(table, dict):
            raise PPAError(f"study config {path}: [participants] must be a table, found "
                           f"{type(table).__name__}")
        return cls.from_dict(table, str(path))

    @classmethod
    def from_dict(cls, table: dict[str, Any], where: str = "study config") -> ParticipantSpec:
        """Validate ``table`` (keys and types as the fields); errors name file, key, expected
        and found."""
        def bad(key: str, expected: str, found: Any) -> PPAError:
            return PPAError(f"study config {where}: [participants] {key}: expected {expected}, "
                            f"found {found!r}")

        known = {f.name: f for f in fields(cls)}
        unknown = sorted(set(table) - set(known))
        if unknown:
            raise PPAError(f"study config {where}: [participants] unknown keys {unknown}; "
                           f"known: {sorted(known)}")
        values: dict[str, Any] = {}
        for name, value in table.items():
            default = known[name].default
            if default is MISSING:
                default = known[name].default_factory()  # type: ignore[misc]
            if name == "questions":
                values[name] = _questions(value, bad)
            elif name == "labels":
                values[name] = _labels(value, bad)
            elif name == "comprehension":
                values[name] = parse_comprehension(value, bad)
            elif name == "signed_links":
                if value not in (True, False, "auto"):
                    raise bad(name, 'true, false or "auto"', value)
                values[name] = {True: "true", False: "false"}.get(value, value)
            elif isinstance(default, bool):
                if not isinstance(value, bool):
                    raise bad(name, "true or false", value)
                values[name] = value
            elif isinstance(default, (int, float)):
                if isinstance(value, bool) or not isinstance(value, (int, float)) or value <= 0:
                    raise bad(name, "a number > 0", value)
                values[name] = type(default)(value)
            elif isinstance(default, str):
                if not isinstance(value, str):
                    raise bad(name, "a string", value)
                values[name] = value
            elif isinstance(default, dict):
                if not isinstance(value, dict) or not all(
                        isinstance(k, str) and isinstance(v, str) for k, v in value.items()):
                    raise bad(name, "a table of strings", value)
                values[name] = dict(value)
            else:  # list[str]
                if not isinstance(value, list) or not all(isinstance(v, str) for v in value):
                    raise bad(name, "a list of strings", value)
                values[name] = list(value)
        spec = cls(**values)
        spec._check(bad)
        return spec

    def _check(self, bad: Any) -> None:
        for name, allowed in texts.PLACEHOLDERS.items():
            _placeholders(getattr(self, name), allowed, name, bad)
        for g, text in self.action_text.items():
            if g not in GROUP_NAMES:
                raise bad(f"action_text.{g}", f"a group of {list(GROUP_NAMES)}", g)
            _placeholders(text, ("action",), f"action_text.{g}", bad)
        for key in ("compare_groups", "agent_description_groups"):
            for g in getattr(self, key):
                if g not in GROUP_NAMES:
                    raise bad(key, f"groups of {list(GROUP_NAMES)}", g)
        for key, allowed in LABEL_PLACEHOLDERS.items():
            _placeholders(self.labels[key], allowed, f"labels.{key}", bad)
        for key in set(LABELS) - set(LABEL_PLACEHOLDERS):
            _placeholders(self.labels[key], (), f"labels.{key}", bad)
        if not re.fullmatch(r"[A-Za-z]{2,8}(-[A-Za-z0-9]{1,8})*", self.language):
            raise bad("language", "a BCP 47 language tag (en, de, fr-CA)", self.language)
        if self.panel not in PANELS:
            raise bad("panel", f"one of {sorted(p for p in PANELS if p)} or empty", self.panel)
        for key, param in self.id_params.items():
            if key not in ID_KEYS:
                raise bad(f"id_params.{key}", f"keys among {list(ID_KEYS)}", key)
            if not re.fullmatch(r"[A-Za-z][A-Za-z0-9_.-]{0,63}", param) \
                    or param in ("sig", "preview", "admin"):
                raise bad(f"id_params.{key}", "a URL parameter name (letters, digits, _ . -; "
                          "not sig, preview or admin)", param)
        if self.id_params and "pid" not in self.id_params:
            raise bad("id_params", "a table with a pid key (the participant id's parameter)",
                      self.id_params)
        if len(set(self.link_params().values())) != len(self.link_params()):
            raise bad("id_params", "a different parameter for each id", self.id_params)
        for name in ("redirect_url", "decline_url"):
            url = getattr(self, name)
            if url and not url.startswith(("https://", "http://")):
                raise bad(name, "an http(s):// URL or empty", url)

    def link_params(self) -> dict[str, str]:
        """Id key (``pid``, ``study``, ``session``) -> the link's parameter name."""
        return dict(self.id_params) if self.id_params else dict(PANELS[self.panel])

    def told_action(self, group: str, action_class: str) -> str:
        """What ``group`` is told about the car's next action ('' when nothing)."""
        text = self.action_text.get(group, "")
        if not text or not action_class:
            return ""
        return text.format(action=self.phrase(action_class))

    def label(self, key: str, **values: Any) -> str:
        """The page string ``key`` of :attr:`labels`, its placeholders filled in."""
        text = self.labels.get(key, LABELS[key])
        return text.format(**values) if values else text

    def phrase(self, action_class: str) -> str:
        """``left`` -> ``steer left`` (the class name itself when no phrase is set)."""
        return self.action_phrases.get(action_class, action_class)


ID_KEYS = ("pid", "study", "session")
"""The panel ids a participant's link may carry (exported as prolific_pid, study_id,
session_id)."""
PANELS: dict[str, dict[str, str]] = {
    "": {"pid": "pid"},
    "prolific": {"pid": "PROLIFIC_PID", "study": "STUDY_ID", "session": "SESSION_ID"},
    "mturk": {"pid": "workerId", "study": "hitId", "session": "assignmentId"},
    "sona": {"pid": "id"},
}
"""Presets of ``[participants] panel``: id key -> the link's parameter name."""


def _placeholders(text: str, allowed: tuple[str, ...], key: str, bad: Any) -> None:
    import string

    try:
        names = {f for _, f, _, _ in string.Formatter().parse(text) if f is not None}
    except ValueError as e:
        raise bad(key, "text with {placeholder} fields (write {{ and }} for braces)",
                  f"{text[:60]}... ({e})") from e
    extra = sorted(names - set(allowed))
    if extra:
        raise bad(key, f"placeholders among {list(allowed)}", "{" + extra[0] + "}")


def _labels(value: Any, bad: Any) -> dict[str, str]:
    """The defaults of :data:`LABELS` with ``value``'s keys (all known, all strings)."""
    if not isinstance(value, dict):
        raise bad("labels", "a table of strings ([participants.labels])", value)
    unknown = sorted(set(value) - set(LABELS))
    if unknown:
        raise bad(f"labels.{unknown[0]}", f"a key of core.study.labels.LABELS "
                  f"({', '.join(sorted(LABELS)[:4])}, ...)", unknown[0])
    for key, text in value.items():
        if not isinstance(text, str):
            raise bad(f"labels.{key}", "a string", text)
    return {**LABELS, **value}


def _questions(value: Any, bad: Any) -> list[OptionalQuestion]:
    import re

    out, seen = [], set()
    for key, q in question_tables(value, "questions", ("id", "text", "kind", "options"), bad):
        qid, text = q.get("id"), q.get("text")
        if not isinstance(qid, str) or not re.fullmatch(r"[A-Za-z0-9_]{1,40}", qid):
            raise bad(f"{key}.id", "1-40 letters, digits or _", qid)
        if qid in seen:
            raise bad(f"{key}.id", "an id used once", qid)
        seen.add(qid)
        if not isinstance(text, str) or not text.strip():
            raise bad(f"{key}.text", "a non-empty string", text)
        kind = q.get("kind", "choice")
        if kind not in QUESTION_KINDS:
            raise bad(f"{key}.kind", f"one of {list(QUESTION_KINDS)}", kind)
        options = q.get("options", [])
        if not isinstance(options, list) or not all(isinstance(o, str) and o for o in options):
            raise bad(f"{key}.options", "a list of non-empty strings", options)
        if kind == "choice" and len(options) < 2:
            raise bad(f"{key}.options", "at least 2 options for a choice question", options)
        out.append(OptionalQuestion(qid, text, kind, list(options)))
    return out


@dataclass
class StudyBuildConfig:
    """Make a study: run the CarRacing agent, cut scenarios and write a STUDY directory."""

    config: Annotated[Path, tyro.conf.Positional, tyro.conf.arg(metavar="CONFIG")]
    """TOML file with the study's settings (see :class:`BuildSpec`; core/study/example.toml)."""
    overwrite: bool = False
    """Replace an existing STUDY directory."""


@dataclass
class StudyServeConfig:
    """Serve a study to participants (and a token-protected admin view on its own port)."""

    study: Annotated[Path, tyro.conf.Positional, tyro.conf.arg(metavar="STUDY")]
    """STUDY directory made by ``ppa study build`` (a built one ships in assets/study/carracing)."""
    host: str = "127.0.0.1"
    """Interface to bind. Keep loopback and put a TLS reverse proxy in front for the internet
    (README, "User study"): any other address is warned about, since the admin and resume
    tokens would travel in cleartext."""
    port: int = 8080
    """Participants' port (when it is busy, the next free one; the URL printed says which)."""
    admin_port: int = 8081
    """Admin view's port (live progress; needs the token in ``STUDY/admin_token``)."""
    admin_lockout: float = 30.0
    """Seconds an admin tab and its address are locked out after 5 wrong tokens (doubled at
    each further lockout, at most an hour)."""
    db: str = ""
    """Database: empty for ``STUDY/responses.sqlite``, an SQLite path, or a
    ``postgresql://`` URL shared by several servers."""
    synchronous: str = "FULL"
    """SQLite durability: FULL fsyncs every commit (default), NORMAL is faster in WAL mode."""


@dataclass
class StudyExportConfig:
    """Write every stored answer as a tidy CSV and a JSON file."""

    study: Annotated[Path, tyro.conf.Positional, tyro.conf.arg(metavar="STUDY")]
    """STUDY directory."""
    out: Path | None = None
    """Output prefix; default ``STUDY/export/responses`` (.csv and .json)."""
    db: str = ""
    """Database (as for serve)."""
    include_withdrawn: bool = False
    """Keep withdrawn participants' answers in the export (flagged ``withdrawn``); by default
    they are left out (the export's JSON counts them). Erased participants are gone."""


@dataclass
class StudyLinksConfig:
    """Write a CSV of signed participant links (``?pid=ID&sig=...``) for a panel or a mailing."""

    study: Annotated[Path, tyro.conf.Positional, tyro.conf.arg(metavar="STUDY")]
    """STUDY directory (its ``link_secret`` is made on first use; never exported)."""
    ids: str = ""
    """Participant ids: a range ``P001..P040`` (the digits' width kept) or a comma list."""
    count: int = 0
    """Or this many random ids (when ``--ids`` is not given)."""
    base_url: str = "http://127.0.0.1:8080/"
    """The participants' address as they reach it (the proxy's public https URL)."""
    out: Path | None = None
    """CSV to write; default ``STUDY/links.csv``."""


def db_url(study: Path, db: str) -> str:
    """The database a command uses: ``db`` or the study's SQLite file."""
    return db or str(Path(study) / "responses.sqlite")
