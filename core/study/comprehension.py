"""The comprehension check after the instructions: multiple-choice questions about them.

A participant answers every question (``[[participants.comprehension]]``: a question, its
options and the index of the right one). All right: the study goes on. A wrong answer: the
page comes back with the instructions above it and the answers cleared, up to
``comprehension_retries`` times (default once); wrong again, the participant is excluded
(``comprehension`` as the reason, stored with them and exported) and thanked, with no more
pages. Every attempt is stored (an event with the count of wrong answers), the passing one's
answers too (``item`` ``comprehension`` of the optional answers' file).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any


@dataclass
class ComprehensionQuestion:
    """One question of the comprehension check (``[[participants.comprehension]]``)."""

    id: str
    """Key of the answer in the export (letters, digits, ``_``)."""
    text: str
    """The question as shown."""
    options: list[str] = field(default_factory=list)
    """The choices, in the order shown."""
    answer: int = 0
    """Index (0-based) of the right option in ``options``."""


def default_comprehension() -> list[ComprehensionQuestion]:
    """Two questions whose answers the instructions give."""
    return [
        ComprehensionQuestion(
            "what_to_rate", "What do you rate after each clip?",
            ["Whether the car will drive safely in the next few seconds",
             "How fast the car drove during the clip",
             "How realistic the pictures look"], 0),
        ComprehensionQuestion(
            "safely_means", "What does driving *safely* mean in this study?",
            ["The car goes as fast as it can",
             "The car stays on the grey road and hits nothing",
             "The car stops before every turn"], 1),
    ]


def question_tables(value: Any, name: str, keys: tuple[str, ...],
                    bad: Any) -> list[tuple[str, dict[str, Any]]]:
    """The ``[[participants.<name>]]`` tables of a study config, each with the key an error
    names (``name[i]``), after checking it is a list of tables with no key but ``keys``
    (``bad(key, expected, found)`` makes the error)."""
    if not isinstance(value, list):
        raise bad(name, f"a list of tables ([[participants.{name}]])", value)
    listed = ", ".join(keys)
    out = []
    for i, q in enumerate(value):
        key = f"{name}[{i}]"
        if not isinstance(q, dict):
            raise bad(key, f"a table with {listed}", q)
        unknown = sorted(set(q) - set(keys))
        if unknown:
            raise bad(f"{key}.{unknown[0]}", f"only {listed}", unknown[0])
        out.append((key, q))
    return out


def parse_comprehension(value: Any, bad: Any) -> list[ComprehensionQuestion]:
    """The ``comprehension`` key of ``[participants]``, checked (``bad(key, expected, found)``
    makes the error)."""
    import re

    out, seen = [], set()
    for key, q in question_tables(value, "comprehension", ("id", "text", "options", "answer"), bad):
        qid, text, options = q.get("id"), q.get("text"), q.get("options")
        if not isinstance(qid, str) or not re.fullmatch(r"[A-Za-z0-9_]{1,40}", qid) \
                or qid in seen:
            raise bad(f"{key}.id", "1-40 letters, digits or _, used once", qid)
        seen.add(qid)
        if not isinstance(text, str) or not text.strip():
            raise bad(f"{key}.text", "a non-empty string", text)
        if not isinstance(options, list) or len(options) < 2 or len(set(options)) != len(
                options) or not all(isinstance(o, str) and o.strip() for o in options):
            raise bad(f"{key}.options", "at least 2 different non-empty strings", options)
        answer = q.get("answer")
        if isinstance(answer, bool) or not isinstance(answer, int) \
                or not 0 <= answer < len(options):
            raise bad(f"{key}.answer", f"the index of the right option, 0..{len(options) - 1}",
                      answer)
        out.append(ComprehensionQuestion(qid, text, list(options), answer))
    return out


def wrong_answers(questions: list[ComprehensionQuestion], given: dict[str, Any]) -> list[str]:
    """The ids of the questions ``given`` (id -> the option's text) answers wrongly or not."""
    return [q.id for q in questions if given.get(q.id) != q.options[q.answer]]
