"""A synthetic study participant speaking viser's real websocket protocol.

Server → client: binary frames ``[u64 raw size][u64 zstd size][zstd(msgpack)][pad][buffers]``
holding ``{"messages": [...]}``; each message is a dict with a ``type``. Client → server:
plain msgpack dicts (``GuiUpdateMessage`` with ``{"value": ...}`` is a click or a choice, as
viser's frontend sends them). The client keeps its own "localStorage", answers the server's
``LocalStorageGetItemRequestMessage`` from it and reconnects after a dropped connection,
like a browser tab that the participant keeps open.
"""

from __future__ import annotations

import asyncio
import json
import random
import re
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import msgspec
import viser
import websockets
import zstandard

from core.study.labels import LABELS

_DECOMP = zstandard.ZstdDecompressor()
CAMERA = {"type": "ViewerCameraMessage", "wxyz": [1.0, 0.0, 0.0, 0.0],
          "position": [0.0, 0.0, 5.0], "fov": 1.0, "near": 0.01, "far": 100.0,
          "image_height": 800, "image_width": 1280, "look_at": [0.0, 0.0, 0.0],
          "up_direction": [0.0, 0.0, 1.0]}
"""viser counts a client as connected after its first camera message."""


def decode_frame(data: bytes) -> list[dict[str, Any]]:
    """The messages in one server → client frame."""
    raw_n = int.from_bytes(data[:8], "little")
    comp_n = int.from_bytes(data[8:16], "little")
    inner = _DECOMP.decompress(data[16:16 + comp_n], max_output_size=raw_n)
    return msgspec.msgpack.decode(inner)["messages"]


def answer_for(pid: str, position: int, question: str) -> int:
    """The rating a synthetic participant gives (a deterministic function, for checking)."""
    return 1 + (sum(map(ord, pid)) * 7 + position * 3 + len(question)) % 5


def text_of(comp: dict[str, Any]) -> str:
    """The text of a markdown or HTML component ('' for others)."""
    props = comp["props"]
    return str(props.get("_markdown", props.get("content", "")))


@dataclass
class Gui:
    """What the client currently has: modals and components by uuid."""

    modals: dict[str, dict] = field(default_factory=dict)
    comps: dict[str, dict] = field(default_factory=dict)

    def apply(self, m: dict[str, Any]) -> None:
        t = m["type"]
        if t == "GuiModalMessage":
            self.modals[m["uuid"]] = m
        elif t == "GuiCloseModalMessage":
            self.modals.pop(m["uuid"], None)
        elif t == "GuiRemoveMessage":
            self.comps.pop(m["uuid"], None)
        elif t == "GuiUpdateMessage":
            if m["uuid"] in self.comps:
                c = self.comps[m["uuid"]]
                for k, v in m["updates"].items():
                    if k == "value":
                        c["value"] = v
                    else:
                        c["props"][k] = v
        elif t.startswith("Gui") and t.endswith("Message") and "container_uuid" in m:
            self.comps[m["uuid"]] = m
        elif t == "ResetGuiMessage":
            self.modals.clear()
            self.comps.clear()

    def modal(self) -> dict | None:
        """The top (newest) open modal."""
        return max(self.modals.values(), key=lambda m: m["order"], default=None)

    def children(self, container: str) -> list[dict]:
        return sorted((c for c in self.comps.values() if c["container_uuid"] == container),
                      key=lambda c: c["props"]["order"])


class Participant:
    """One synthetic participant; :meth:`run` drives them to the debrief.

    Parameters
    ----------
    url:
        Returns the server's websocket URL (it may change across restarts).
    link_pid:
        The ``?pid=`` of their recruitment link, or ``None``.
    query:
        The link's other parameters (``PROLIFIC_PID``, ``sig``, ``preview``, ...): what the
        page's link script (``ppa_viewer.study.texts.LINK_JS``) keeps in localStorage.
    """

    def __init__(self, url: Callable[[], str], link_pid: str | None = None, seed: int = 0,
                 delay: tuple[float, float] = (0.0, 0.03), query: dict[str, str] | None = None,
                 labels: dict[str, str] | None = None):
        self.url = url
        self.labels = {**LABELS, **(labels or {})}
        """The study config's page strings (another language's): what the client reads."""
        self.link_pid = link_pid
        self.query = dict(query or {})
        if link_pid is not None:
            self.query.setdefault("pid", link_pid)
        self.scripts: list[str] = []
        """Every script the server ran in the page."""
        self.storage: dict[str, str] = {}
        self.rng = random.Random(seed)
        self.delay = delay
        self.done = False
        self.error: str | None = None
        self.clicked: set[tuple[str, str]] = set()
        self.reconnects = 0
        self.ws: Any = None
        self.gui = Gui()
        self.expected: dict[tuple[int, str], int] = {}
        self.stop_at_page: int | None = None
        """Stay idle on this page (0-based), e.g. to keep its uuids alive for a forgery."""

    @property
    def pid(self) -> str | None:
        return self.storage.get("ppa_pid")

    async def send(self, msg: dict[str, Any]) -> None:
        await self.ws.send(msgspec.msgpack.encode(msg))

    async def click(self, uuid: str, value: Any = True) -> None:
        """What viser's frontend sends for a button press or a button-group choice."""
        await self.send({"type": "GuiUpdateMessage", "uuid": uuid, "updates": {"value": value}})

    async def _handle(self, m: dict[str, Any]) -> None:
        t = m["type"]
        if t == "LocalStorageGetItemRequestMessage":
            await self.send({"type": "LocalStorageGetItemResponseMessage",
                             "value": self.storage.get(m["key"]), "error": None,
                             "request_uuid": m["request_uuid"]})
        elif t == "LocalStorageSetItemMessage":
            self.storage[m["key"]] = m["value"]
        elif t == "RunJavascriptMessage" and "ppa_link_pid" in m["source"]:
            keys = json.loads(re.search(r"const keys = (\[.*\]);", m["source"]).group(1))
            for name, key in keys:
                if name in self.query:
                    self.storage[key] = self.query[name]
                else:
                    self.storage.pop(key, None)
        elif t == "RunJavascriptMessage":
            self.scripts.append(m["source"])
        else:
            self.gui.apply(m)

    async def _act(self) -> None:
        modal = self.gui.modal()
        if modal is None:
            return
        kids = self.gui.children(modal["uuid"])
        title = modal["title"]
        lab = self.labels
        if title == lab["title_debrief"]:
            self.done = True
            return
        if title == lab["title_error"]:
            self.error = text_of(kids[0]) if kids else "?"
            return
        buttons = [c for c in kids if c["type"] == "GuiButtonMessage"]
        if title == lab["title_consent"]:
            key = (modal["uuid"], "agree")
            if buttons and key not in self.clicked:
                self.clicked.add(key)
                await self.click(buttons[0]["uuid"])
            return
        for label in (lab["start"], lab["submit"]):  # the instructions, the optional questions
            go = [b for b in buttons if b["props"]["label"] == label]
            key = (modal["uuid"], label)
            if go and key not in self.clicked:
                self.clicked.add(key)
                await asyncio.sleep(self.rng.uniform(*self.delay))
                await self.click(go[0]["uuid"])
                return
        mt = re.match(re.escape(lab["title_page"]).replace(r"\{number\}", r"(\d+)")
                      .replace(r"\{count\}", r"(\d+)"), title)
        if not mt and not title.startswith(lab["title_practice"]):
            return
        position = int(mt.group(1)) - 1 if mt else -1
        if self.stop_at_page is not None and position >= self.stop_at_page:
            return
        check = lab["attention"].split("**")[1]  # its bold opening words
        attention = any(check in text_of(c) for c in kids)
        question = None
        for c in kids:
            if c["type"] == "GuiMarkdownMessage":
                for key, text in lab.items():
                    if key.startswith("question_") and text in text_of(c):
                        question = key.removeprefix("question_")
            if c["type"] == "GuiButtonGroupMessage" and question is not None:
                key = (modal["uuid"], c["uuid"])
                if key not in self.clicked:
                    value = 2 if attention else answer_for(self.pid or "", position, question)
                    self.expected[(position, question)] = value
                    self.clicked.add(key)
                    await asyncio.sleep(self.rng.uniform(*self.delay))
                    await self.click(c["uuid"], str(value))
        nxt = [b for b in buttons if b["props"]["label"] == lab["next"]]
        if nxt and not nxt[0]["props"]["disabled"]:
            key = (modal["uuid"], "next")
            if key not in self.clicked:
                self.clicked.add(key)
                await asyncio.sleep(self.rng.uniform(*self.delay))
                await self.click(nxt[0]["uuid"])

    async def open(self) -> None:
        """Connect (a new tab) without acting; drive it with :meth:`pump` and :meth:`click`."""
        self.gui = Gui()
        self.ws = await websockets.connect(self.url(),
                                           subprotocols=[f"viser-v{viser.__version__}"],
                                           max_size=None, open_timeout=10)
        await self.send(CAMERA)

    async def pump(self, until: Callable[[], bool], timeout: float = 10.0) -> bool:
        """Apply the server's messages until ``until()`` holds (True) or ``timeout`` (False)."""
        loop = asyncio.get_running_loop()
        end = loop.time() + timeout
        while not until():
            left = end - loop.time()
            if left <= 0:
                return False
            try:
                data = await asyncio.wait_for(self.ws.recv(), left)
            except asyncio.TimeoutError:
                return False
            if isinstance(data, bytes):
                for m in decode_frame(data):
                    await self._handle(m)
        return True

    def title(self) -> str:
        """The top modal's title ('' when none)."""
        modal = self.gui.modal()
        return modal["title"] if modal else ""

    def shown(self) -> list[dict]:
        """The components of the top modal, in order."""
        modal = self.gui.modal()
        return self.gui.children(modal["uuid"]) if modal else []

    def text(self) -> str:
        """Every markdown / HTML text of the top modal, joined."""
        return "\n".join(text_of(c) for c in self.shown())

    def button(self, label: str) -> dict | None:
        """The top modal's button ``label``."""
        return next((c for c in self.shown() if c["type"] == "GuiButtonMessage"
                     and c["props"]["label"] == label), None)

    def rating_groups(self) -> list[dict]:
        """The top modal's rating button groups, in order."""
        return [c for c in self.shown() if c["type"] == "GuiButtonGroupMessage"]

    async def session(self) -> None:
        """One connection: until the debrief or a dropped connection."""
        self.gui = Gui()
        async with websockets.connect(self.url(), subprotocols=[f"viser-v{viser.__version__}"],
                                      max_size=None, open_timeout=10) as ws:
            self.ws = ws
            # viser counts a client as connected after its first camera message
            await self.send(CAMERA)
            while not (self.done or self.error):
                try:
                    data = await asyncio.wait_for(ws.recv(), timeout=3.0)
                except asyncio.TimeoutError:  # nothing came back: retry this page's actions
                    # (a re-sent choice of the same value is no change for viser: no event)
                    self.clicked.clear()
                    await self._act()
                    continue
                if isinstance(data, bytes):
                    for m in decode_frame(data):
                        await self._handle(m)
                await self._act()

    async def run(self, timeout: float = 240.0) -> None:
        """Drive to the end, reconnecting (like a browser tab) when the server goes away."""
        loop = asyncio.get_running_loop()
        end = loop.time() + timeout
        while not (self.done or self.error) and loop.time() < end:
            try:
                await self.session()
            except (OSError, websockets.exceptions.WebSocketException, asyncio.TimeoutError):
                self.reconnects += 1
                await asyncio.sleep(0.2 + self.rng.uniform(0, 0.3))
