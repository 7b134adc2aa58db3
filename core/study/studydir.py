"""A built STUDY directory and the pages each participant sees, in their seeded order.

The pages (:class:`Item`), in order: the instructions, one practice clip, the situations (ID
and OOD, shuffled, with the attention check at a random place in the middle half), then —
the paper's second comparison — one page per action class on which PPA's prototype and the
comparison set's (PW-Net's heuristic prototypes, or a human-curated set when the build's
``curated`` names one: :attr:`Study.comparison_name`) are rated side by side, as "picture A"
and "picture B" in a random order (studies built without a comparison set rate PPA's
prototypes alone, prototype group only), and last the optional questions.
"""

from __future__ import annotations

import json
import os
import random
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from core.errors import PPAError
from core.study import texts
from core.study.config import ParticipantSpec
from core.study.labels import LIKERT, QUESTIONS  # noqa: F401  (re-exported)

GROUPS = ("prototype", "blackbox")
BLACKBOX_TEXT = texts.NO_EXPLANATION
LEGACY_BLACKBOX_TEXT = ("The car has learned to complete the track as fast as possible in this "
                        "environment by learning from millions of simulations, but no "
                        "explanation is available.")
"""What studies built before #28 stored as ``blackbox_text``: the paper's claim about the agent
(black-box group only) fused with the explanation; read as :data:`BLACKBOX_TEXT`."""
HEURISTIC_NAME = "PW-Net's heuristic prototypes"
CURATED_NAME = "human-curated prototypes"
PAGE_KIND = {"scenario": "safety", "compare": "prototype_compare", "prototype": "prototype",
             "attention": "attention", "practice": "practice", "instructions": "instructions",
             "questions": "questions", "comprehension": "comprehension"}
"""An item's kind -> the export's ``page_kind``."""
COUNTED = ("scenario", "attention", "compare", "prototype", "questions")
"""Kinds of pages numbered "Page k of n" (instructions and practice are not)."""
STUDY_FILE = "study.json"
CONFIG_FILE = "study.toml"
STUDY_VERSION = 1


class StudyFileError(PPAError):
    """A STUDY directory is missing, corrupt or of another version."""


@dataclass(frozen=True)
class Item:
    """One page of the questionnaire.

    Attributes
    ----------
    id:
        Stable id (``instructions``, ``practice``, ``s03``, ``attention``, ``c_left``, ``p1``,
        ``questions``).
    kind:
        ``instructions``, ``comprehension`` (the check of the instructions), ``practice``,
        ``scenario``, ``attention``, ``compare``, ``prototype`` or ``questions``.
    questions:
        Keys of :data:`QUESTIONS` asked on this page (none on instructions and questions).
    data:
        The scenario's or prototype's record from ``study.json``; on a ``compare`` page
        ``{"class_name", "pictures": [A, B]}`` with each picture's prototype record and
        ``source`` (``ppa`` or ``heuristic``).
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
    flow:
        What participants read and do; default: the ``[participants]`` table of
        ``STUDY/study.toml`` (defaults when there is none).
    """

    def __init__(self, root: str | Path, check_files: bool = True,
                 flow: ParticipantSpec | None = None):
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
        self.heuristic: list[dict[str, Any]] = self.doc.get("heuristic_prototypes", [])
        self.practice: dict[str, Any] | None = self.doc.get("practice")
        self.attention_value: int = int(self.doc.get("attention_value", 2))
        if flow is None:
            config = self.root / CONFIG_FILE
            flow = ParticipantSpec.from_toml(config) if config.is_file() else ParticipantSpec()
        self.flow = flow
        from core.study.quality import QualitySpec

        config = self.root / CONFIG_FILE
        self.quality = QualitySpec.from_toml(config) if config.is_file() else QualitySpec()
        """The quality flags' thresholds (``[quality]`` of ``STUDY/study.toml``)."""
        stored = self.doc.get("blackbox_text", BLACKBOX_TEXT)
        self.blackbox_text: str = flow.blackbox_text or (
            BLACKBOX_TEXT if stored == LEGACY_BLACKBOX_TEXT else stored)
        self.comparison_name: str = self.doc.get("comparison_set", HEURISTIC_NAME)
        """What the comparison set is: PW-Net's heuristic prototypes unless built from a
        human-curated set (``curated``)."""
        card = self.root / "policy_card.json"
        try:
            self.policy_card: dict[str, Any] = json.loads(card.read_text())
        except (OSError, ValueError):
            self.policy_card = {}
        if check_files:
            self.check_files()

    def _records(self) -> list[tuple[str, dict[str, Any], str]]:
        out = [("scenario", s, "clip") for s in self.scenarios]
        out += [("prototype", p, "image") for p in self.prototypes + self.heuristic]
        if self.practice is not None:
            out.append(("practice", self.practice, "clip"))
        return out

    def media(self) -> list[str]:
        """Every file a participant may be shown: clips and prototype images."""
        return [rec[key] for _, rec, key in self._records()]

    def check_files(self) -> None:
        """Raise :class:`StudyFileError` naming the first referenced file that is missing,
        unreadable or outside the study directory (so no participant is stranded on a page
        whose clip cannot be shown)."""
        where = self.root / STUDY_FILE
        for kind, rec, key in self._records():
            rel = rec[key]
            what = f"{kind} {rec.get('id', '?')!r}: {key} {rel!r}"
            if not isinstance(rel, str) or not rel:
                raise StudyFileError(f"study file {where}: {what} is not a file path")
            try:
                path = self.file(rel)
            except StudyFileError as e:
                raise StudyFileError(f"study file {where}: {what} leaves the study "
                                     f"directory {self.root}") from e
            if not path.is_file():
                raise StudyFileError(f"study file {where}: {what} does not exist ({path})")
            if not os.access(path, os.R_OK):
                raise StudyFileError(f"study file {where}: {what} is not readable ({path})")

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
        for key in ("prototypes", "heuristic_prototypes"):
            protos = doc.get(key, [])
            if not isinstance(protos, list):
                raise bad(f"{key!r} must be a list")
            for i, p in enumerate(protos):
                if not isinstance(p, dict) or not {"id", "class_name", "image"} <= set(p):
                    raise bad(f"{key} {i} needs id, class_name and image")
        practice = doc.get("practice")
        if practice is not None and (not isinstance(practice, dict) or "clip" not in practice):
            raise bad("'practice' must be an object with a 'clip'")
        return doc

    def agent_text(self, group: str) -> str:
        """What ``group`` reads about the agent beside a clip (``agent_description``)."""
        choice = self.flow.agent_description
        if group not in self.flow.agent_description_groups or not choice:
            return ""
        if choice == "policy_card":
            return texts.agent_description(self.policy_card)
        return texts.AGENT_PAPER if choice == "paper" else choice

    def file(self, rel: str) -> Path:
        """A file inside the study directory (refuses paths that leave it)."""
        path = (self.root / rel).resolve()
        if self.root.resolve() not in path.parents:
            raise StudyFileError(f"study file reference {rel!r} leaves {self.root}")
        return path

    def compare_classes(self) -> list[str]:
        """Action classes with both a PPA and a heuristic prototype (one comparison page each)."""
        heur = {p["class_name"] for p in self.heuristic}
        return sorted({p["class_name"] for p in self.prototypes} & heur)

    def n_situations(self) -> int:
        """Clips a participant rates (the scenarios; the attention check shows none)."""
        return len(self.scenarios)

    def sequence(self, group: str, seed: int) -> list[Item]:
        """The pages a participant sees, in their seeded random order (module docstring)."""
        rng = random.Random(seed)
        order = list(self.scenarios)
        rng.shuffle(order)
        items = [Item(s["id"], "scenario", ("safety", "confidence"), s) for s in order]
        n = len(items)
        at = rng.randint(n // 4, max(n // 4, (3 * n) // 4))
        check: dict[str, Any] = {"value": self.attention_value}
        if self.flow.attention_clip:  # a clip page like the others (its own draw: the order
            scen = random.Random(f"{seed}-attention").choice(self.scenarios)  # stays as before)
            check.update(clip=scen["clip"], scenario=scen)
        items.insert(at, Item("attention", "attention", ("safety", "confidence"), check))
        flow = self.flow
        classes = self.compare_classes() if flow.compare else []
        if classes and group in flow.compare_groups:
            rng.shuffle(classes)
            ppa = {p["class_name"]: p for p in self.prototypes}
            heur = {p["class_name"]: p for p in self.heuristic}
            for c in classes:
                pics = [dict(ppa[c], source="ppa"), dict(heur[c], source="heuristic")]
                rng.shuffle(pics)
                items.append(Item(f"c_{c}", "compare", ("rep_a", "rep_b"),
                                  {"class_name": c, "pictures": pics}))
        elif group == "prototype" and not self.heuristic:
            protos = list(self.prototypes)
            rng.shuffle(protos)
            items += [Item(p["id"], "prototype", ("representative",), p) for p in protos]
        head = [Item("instructions", "instructions", ())]
        if flow.comprehension:
            head.append(Item("comprehension", "comprehension", ()))
        if flow.practice and self.practice is not None:
            head.append(Item("practice", "practice", ("safety", "confidence"), self.practice))
        tail = [Item("questions", "questions", ())] if flow.questions else []
        return head + items + tail
