"""Issue #28.8: every string a participant reads comes from the study config, so a study runs
in another language. The same study is walked twice over viser's real websocket — with the
default (English) config and with the shipped German one (``core/study/participants.de.toml``)
— by participants of both groups and one who declines; every text of every page (titles,
Markdown and HTML, alternative texts, button labels, the rating rows' group names, dropdown
options, the connection notice of the page's script) is cut into sentences, and no sentence of
the German walk is one of the English walk's (a string drawn without the config would be)."""

from __future__ import annotations

import asyncio
import html
import json
import re
from html.parser import HTMLParser
from pathlib import Path

import pytest

from core.study.config import ParticipantSpec
from core.study.labels import LABELS
from tests.study.study_helpers import make_synthetic_study
from tests.study.study_server import Server, free_port
from tests.study.study_wsclient import Participant, text_of

GERMAN = Path(__file__).resolve().parents[2] / "core" / "study" / "participants.de.toml"


BLOCKS = {"p", "div", "li", "ul", "ol", "br", "button", "a", "h1", "h2", "h3", "table", "tr",
          "td", "th", "img"}
"""Tags that end a line of text (inline ones, ``<b>``, ``<code>``, do not)."""


class _Visible(HTMLParser):
    """The text and the alternative texts of an HTML block."""

    def __init__(self) -> None:
        super().__init__()
        self.parts: list[str] = []

    def handle_starttag(self, tag, attrs):
        a = dict(attrs)
        for key in ("alt", "aria-label", "title"):
            if a.get(key):
                self.parts.append("\n" + a[key] + "\n")
        if tag in BLOCKS:
            self.parts.append("\n")

    def handle_endtag(self, tag):
        if tag in BLOCKS:
            self.parts.append("\n")

    def handle_data(self, data):
        self.parts.append(data.replace("\n", " "))  # a soft line break of the Markdown


def sentences(text: str) -> set[str]:
    """``text`` (HTML or Markdown) cut at tags, lines and sentence ends, markup removed; only
    pieces with a word of 2+ letters."""
    p = _Visible()
    p.feed(text)
    plain = re.sub(r"[*`_]", "", html.unescape("".join(p.parts)))
    out = set()
    for line in plain.splitlines():
        for piece in re.split(r"(?<=[.:;!?])\s+", line):
            piece = piece.strip()
            if re.search(r"[^\W\d_]{2}", piece):
                out.add(piece)
    return out


def page_texts(comps: list[dict]) -> set[str]:
    """What a participant reads (or a screen reader says) of a page's components."""
    out: set[str] = set()
    for c in comps:
        props, kind = c["props"], c["type"]
        if props.get("visible") is False:
            continue
        if kind in ("GuiMarkdownMessage", "GuiHtmlMessage"):
            out |= sentences(text_of(c))
        elif kind == "GuiButtonMessage":
            out |= sentences(props["label"])
        elif kind == "GuiButtonGroupMessage":  # its label names the row (aria-label)
            out |= sentences(props["label"]) | sentences(" ".join(props["options"]))
        elif kind == "GuiDropdownMessage":
            out |= set().union(*(sentences(o) for o in props["options"]))
    return out


class Reader(Participant):
    """A participant who notes every text of every page it is shown."""

    def __init__(self, *args, **kw):
        super().__init__(*args, **kw)
        self.read: set[str] = set()
        self.titles: set[str] = set()

    def note(self) -> None:
        modal = self.gui.modal()
        if modal is not None:
            self.titles.add(modal["title"])
            self.read |= sentences(modal["title"]) | page_texts(self.gui.children(modal["uuid"]))

    async def _act(self) -> None:
        self.note()
        await super()._act()


async def _walk(url: str, labels: dict[str, str]) -> tuple[set[str], set[str], list[str]]:
    readers = [Reader(lambda: url, link_pid=f"lang{i}", labels=labels) for i in range(2)]
    for r in readers:  # the schedule gives the first the prototypes, the second the text
        await r.run(timeout=120)
        assert r.done, r.error
    no = Reader(lambda: url, link_pid="lang-no", labels=labels)
    await no.open()
    assert await no.pump(lambda: no.button(labels["decline"]) is not None, 30)
    await no.click(no.button(labels["decline"])["uuid"])
    assert await no.pump(lambda: no.title() == labels["title_declined"], 30)
    no.note()
    await no.ws.close()
    read = set().union(*(r.read for r in (*readers, no)))
    titles = set().union(*(r.titles for r in (*readers, no)))
    return read, titles, readers[0].scripts


def _served_walk(root: Path, config: str | None, labels: dict[str, str]):
    study = make_synthetic_study(root, compare=True, practice=True, config=config)
    server = Server(study, free_port()).start()
    try:
        return asyncio.run(_walk(server.url, labels))
    finally:
        server.stop()


@pytest.mark.slow
def test_a_study_in_german_shows_no_english(tmp_path):
    german = ParticipantSpec.from_toml(GERMAN)
    assert german.language == "de"
    assert [k for k in LABELS if german.labels[k] == LABELS[k]] == ["scale"]  # "1 = … 5 = …"
    en_read, en_titles, en_scripts = _served_walk(tmp_path / "en", None, LABELS)
    de_read, de_titles, de_scripts = _served_walk(tmp_path / "de", GERMAN.read_text(),
                                                  german.labels)
    # both walks went through every kind of page, in both groups
    for labels, titles in ((LABELS, en_titles), (german.labels, de_titles)):
        assert {labels["title_consent"], labels["title_instructions"], labels["title_practice"],
                labels["title_debrief"], labels["title_declined"]} <= titles
    for labels, read in ((LABELS, en_read), (german.labels, de_read)):
        for key in ("question_safety", "question_confidence", "question_rep_a", "clip_alt",
                    "clip_caption", "most_similar", "next", "agree", "decline", "submit"):
            assert all(any(want in got for got in read) for want in sentences(labels[key])), key
    assert len(en_read) > 60 and len(de_read) > 60
    # the diff: nothing the German study shows is what the English one shows
    assert sorted(en_read & de_read) == []
    # the page's script: the language, and the notice shown when the connection drops
    script = next(s for s in de_scripts if "ppa-offline" in s)
    assert '"de"' in script and json.dumps(german.labels["connection_lost"]) in script
    assert json.dumps(LABELS["connection_lost"]) not in script
    assert json.dumps(LABELS["connection_lost"]) in next(s for s in en_scripts
                                                         if "ppa-offline" in s)
