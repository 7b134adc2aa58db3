"""Faults of issue #18 through viser's real websocket protocol: silent connections, a full
disk under a participant, double clicks, forged GUI updates, shared recruitment links, a
busy port. The server runs in this process (so its storage can fail on demand) except for
the busy port, which needs the printed output of ``ppa study serve``."""

from __future__ import annotations

import asyncio
import gc
import logging
import re
import socket
import time
from pathlib import Path

import pytest
import viser
import websockets

from core.study.session import Study
from core.study.storage import Storage
from ppa_viewer.study.app import StudyApp
from tests.study.study_helpers import make_synthetic_study
from tests.study.study_server import Server, free_port
from tests.study.study_wsclient import CAMERA, Participant
from tests.study.test_study_faults import FaultyConnection, nth_response_insert, writes

N_SILENT = 40
FIRST_PAGE_S = 3.0
RETRY = "could not be saved"
UNAVAILABLE = "cannot store answers right now"


@pytest.fixture(scope="module")
def app(tmp_path_factory):
    """One in-process study server whose database connection can be made to fail."""
    study_dir = make_synthetic_study(tmp_path_factory.mktemp("faults") / "study")
    storage = Storage(study_dir / "responses.sqlite")
    conn = FaultyConnection(storage._conn)
    storage._conn = conn  # type: ignore[assignment]
    server = StudyApp(Study(study_dir), storage, "127.0.0.1", free_port(), 0)
    server.fault = conn  # type: ignore[attr-defined]
    yield server
    server.stop()


def tab(app: StudyApp, link: str | None = None) -> Participant:
    return Participant(lambda: f"ws://127.0.0.1:{app.server.get_port()}", link_pid=link)


async def until_title(p: Participant, prefix: str, timeout: float = 10.0) -> None:
    ok = await p.pump(lambda: p.title().startswith(prefix) and bool(p.button_labels()), timeout)
    assert ok, f"no {prefix!r} page within {timeout}s (showing {p.title()!r}: {p.text()[:200]})"


def _labels(p: Participant) -> list[str]:
    return [c["props"]["label"] for c in p.shown() if c["type"] == "GuiButtonMessage"]


Participant.button_labels = _labels  # type: ignore[attr-defined]


async def consent(p: Participant) -> None:
    await p.open()
    await until_title(p, "Welcome")
    await p.click(p.button("I agree")["uuid"])
    await start(p)


async def start(p: Participant) -> None:
    """From the instructions (after I agree) to the first page."""
    await until_title(p, "Instructions")
    await p.click(p.button("Start")["uuid"])
    await until_title(p, "Page 1 ")


async def answer(p: Participant, values: tuple[str, ...]) -> None:
    for group, value in zip(p.rating_groups(), values):
        await p.click(group["uuid"], value)
        assert await p.pump(lambda v=value: f"your answer: **{v}**" in p.text()), p.text()


def participants(app: StudyApp) -> set[str]:
    return {q.pid for q in app.service.storage.participants()}


# -- finding 5: silent connections hold no worker ---------------------------------------------------
def test_silent_connections_do_not_delay_a_real_participant(app):
    async def main() -> float:
        silent = []
        for _ in range(N_SILENT):  # connect, then never answer (nor read) anything
            ws = await websockets.connect(f"ws://127.0.0.1:{app.server.get_port()}",
                                          max_size=None,
                                          subprotocols=[f"viser-v{viser.__version__}"])
            await ws.send(__import__("msgspec").msgpack.encode(CAMERA))
            silent.append(ws)
        await asyncio.sleep(0.5)
        try:
            p = tab(app)
            t0 = time.monotonic()
            await p.open()
            ok = await p.pump(lambda: p.button("I agree") is not None, FIRST_PAGE_S)
            elapsed = time.monotonic() - t0
            assert ok, f"first page not there after {FIRST_PAGE_S}s behind {N_SILENT} silent"
            await p.ws.close()
            return elapsed
        finally:
            await asyncio.gather(*(ws.close() for ws in silent), return_exceptions=True)

    assert asyncio.run(main()) < FIRST_PAGE_S


class SlowBrowser(Participant):
    """A tab whose browser answers localStorage reads only after ``reply_after`` seconds."""

    reply_after = 2.0

    async def _handle(self, m):
        if m["type"] == "LocalStorageGetItemRequestMessage":
            async def later() -> None:
                await asyncio.sleep(self.reply_after)
                await Participant._handle(self, m)

            asyncio.get_running_loop().create_task(later())
            return
        await Participant._handle(self, m)


def test_a_late_answer_still_resumes_the_participant(app, monkeypatch):
    import ppa_viewer.study.participant as app_module

    monkeypatch.setattr(app_module, "IDENTIFY_WAIT", 0.5)  # consent long before the reply

    async def main() -> None:
        p = tab(app, "late01")
        await consent(p)
        await answer(p, ("1", "2"))
        await p.click(p.button("Next")["uuid"])
        await until_title(p, "Page 2 ")
        await p.ws.close()
        slow = SlowBrowser(p.url, link_pid="late01")
        slow.storage = dict(p.storage)  # the same browser, reloaded, slow to answer
        await slow.open()
        await until_title(slow, "Welcome", timeout=1.8)  # consent first, not after the reply
        await until_title(slow, "Page 2 ")  # the reply came: resumed where they were
        await slow.ws.close()

    asyncio.run(main())


class NoStorageBrowser(Participant):
    """A tab that draws the pages but never answers a localStorage read."""

    async def _handle(self, m):
        if m["type"] != "LocalStorageGetItemRequestMessage":
            await Participant._handle(self, m)


def test_a_browser_that_keeps_nothing_is_told_so_at_consent(app, monkeypatch):
    import ppa_viewer.study.participant as app_module

    for name in ("IDENTIFY_WAIT", "REPLY_WAIT", "CONSENT_WAIT"):
        monkeypatch.setattr(app_module, name, 0.3)
    before = participants(app)

    async def main() -> None:
        p = NoStorageBrowser(tab(app).url)
        await p.open()
        await until_title(p, "Welcome", timeout=3.0)
        await p.click(p.button("I agree")["uuid"])
        assert await p.pump(lambda: "does not keep data" in p.text()), p.text()
        await p.ws.close()

    asyncio.run(main())
    assert participants(app) == before


# -- finding 6: a participant row at consent, not at connection ------------------------------------
def test_visitors_who_do_not_consent_are_not_participants(app):
    before = participants(app)

    async def main() -> None:
        tabs = [tab(app, f"visit{i}" if i % 2 else None) for i in range(30)]
        for p in tabs:
            await p.open()
        for p in tabs:
            await until_title(p, "Welcome")
        assert participants(app) == before  # 30 visitors on the consent page: no rows
        await tabs[1].click(tabs[1].button("I agree")["uuid"])
        await start(tabs[1])
        for p in tabs:
            await p.ws.close()

    asyncio.run(main())
    assert participants(app) - before == {"visit1"}
    assert "visit3" not in app.progress_markdown()


# -- finding 3: storage failures tell the participant to retry, and lose nothing --------------------
def test_full_disk_tells_the_participant_to_retry(app):
    fault = app.fault  # type: ignore[attr-defined]
    store = app.service.storage

    async def main() -> None:
        p = tab(app, "disk01")
        await p.open()
        await until_title(p, "Welcome")
        fault.fail = writes
        await p.click(p.button("I agree")["uuid"])
        assert await p.pump(lambda: RETRY in p.text()), p.text()
        assert "disk01" not in participants(app)
        fault.fail = None
        await p.click(p.button("I agree")["uuid"])  # the retry
        await start(p)
        first, second = p.rating_groups()
        fault.fail = writes
        await p.click(first["uuid"], "3")
        assert await p.pump(lambda: RETRY in p.text()), p.text()
        assert "not answered yet" in p.text()
        fault.fail = None
        await answer(p, ("3", "4"))  # the same choice again registers
        fault.fail = nth_response_insert(1)  # the page's second answer fails
        await p.click(p.button("Next")["uuid"])
        assert await p.pump(lambda: RETRY in p.text()), p.text()
        assert p.title().startswith("Page 1 ")
        assert [r for r in store.responses() if r["pid"] == "disk01"] == []  # no half page
        fault.fail = None
        await p.click(p.button("Next")["uuid"])
        await until_title(p, "Page 2 ")
        assert sorted(r["value"] for r in store.responses() if r["pid"] == "disk01") == [3, 4]
        await p.ws.close()
        # a new tab while the database cannot even be read: a retry page, not a blank one
        fault.fail = lambda sql: True
        q = tab(app, "disk02")
        await q.open()
        await until_title(q, "Please wait")
        assert UNAVAILABLE in q.text()
        fault.fail = None
        await q.click(q.button("Retry")["uuid"])
        await until_title(q, "Welcome")
        await q.ws.close()

    try:
        asyncio.run(main())
    finally:
        fault.fail = None


# -- finding 7: double Next, forged updates, shared recruitment links ------------------------------
def test_double_next_shows_no_warning(app):
    async def main() -> None:
        p = tab(app, "double01")
        await consent(p)
        await answer(p, ("2", "5"))
        nxt = p.button("Next")["uuid"]
        await p.click(nxt)
        await p.click(nxt)  # a double click: both reach the server
        await until_title(p, "Page 2 ")
        await p.pump(lambda: False, 1.0)  # let the second click be handled
        assert "⚠" not in p.text() and p.title().startswith("Page 2 ")
        await p.ws.close()

    asyncio.run(main())
    rows = [r for r in app.service.storage.responses() if r["pid"] == "double01"]
    assert sorted(r["value"] for r in rows) == [2, 5]


def test_forged_gui_updates_are_dropped_without_tracebacks(app, caplog):
    async def main() -> int:
        p = tab(app, "forger01")
        await consent(p)
        group = p.rating_groups()[0]["uuid"]
        refused = app.refused
        for updates in ({"no_such_prop": 1}, {"label": "hacked"}, {"value": {"x": 1}},
                        {"value": "3", "disabled": True}, {}):
            await p.send({"type": "GuiUpdateMessage", "uuid": group, "updates": updates})
        await p.send({"type": "GuiUpdateMessage", "uuid": "no-such-uuid",
                      "updates": {"value": "3"}})
        await p.pump(lambda: False, 0.5)
        await answer(p, ("3",))  # the page still works
        await p.ws.close()
        return app.refused - refused

    with caplog.at_level(logging.ERROR):
        dropped = asyncio.run(main())
        gc.collect()  # "Task exception was never retrieved" is logged when a task is freed
        time.sleep(0.2)
    assert not [r for r in caplog.records if r.levelno >= logging.ERROR], caplog.text
    assert dropped >= 5


def test_a_shared_recruitment_link_does_not_open_the_first_browsers_session(app):
    async def main() -> None:
        first, second = tab(app, "shared01"), tab(app, "shared01")
        await first.open()
        await second.open()
        await until_title(first, "Welcome")
        await until_title(second, "Welcome")
        await first.click(first.button("I agree")["uuid"])
        await start(first)
        await second.click(second.button("I agree")["uuid"])
        assert await second.pump(lambda: "This study link is not valid" in second.text())
        assert second.title() == "Welcome"  # not the first browser's page
        second.storage.update(ppa_pid="shared01", ppa_token="guessed")
        third = Participant(second.url, link_pid="shared01")
        third.storage = dict(second.storage)
        await third.open()
        assert await third.pump(lambda: third.title() == "Cannot continue")
        assert "This study link is not valid" in third.text()
        for p in (first, second, third):
            await p.ws.close()

    asyncio.run(main())


# -- finding 2: the URLs printed are the ones served ------------------------------------------------
def test_printed_urls_are_the_served_ones_when_the_port_is_busy(tmp_path: Path):
    study_dir = make_synthetic_study(tmp_path / "study")
    with socket.socket() as busy:
        busy.bind(("127.0.0.1", 0))
        busy.listen()
        port = busy.getsockname()[1]
        admin_port = free_port()
        server = Server(study_dir, port, admin_port).start()
        try:
            log = server.log.read_text()
            printed = dict(re.findall(r"^(study|admin): http://127\.0\.0\.1:(\d+)/", log, re.M))
            assert int(printed["study"]) != port, "the busy port was printed"
            assert f"port {port} is in use" in log

            async def main() -> tuple[str, str]:
                p = Participant(lambda: f"ws://127.0.0.1:{printed['study']}")
                await p.open()
                await p.pump(lambda: p.button("I agree") is not None)
                a = Participant(lambda: f"ws://127.0.0.1:{printed['admin']}")
                await a.open()
                await a.pump(lambda: a.button("Open") is not None)
                await p.ws.close()
                await a.ws.close()
                return p.title(), a.title()

            assert asyncio.run(main()) == ("Welcome", "Study admin")
        finally:
            server.stop()


# -- #20: a hidden tab's time is not response time -------------------------------------------------
def test_a_hidden_tab_stops_the_pages_active_time(app):
    """What the page's visibility script sends (the hidden text input): ``hidden`` logs
    ``left``, ``visible`` a new ``shown``; the 2 s away are not in the page's active time."""
    from core.study.session import active_seconds

    async def main() -> tuple[str, float]:
        p = tab(app, "hide01")
        await consent(p)
        vis = next(c for c in p.gui.comps.values() if c["type"] == "GuiTextMessage"
                   and c["props"]["label"] == "visibility")
        assert vis["props"]["visible"] is False  # nothing a participant sees
        t0 = time.time()
        await p.click(vis["uuid"], "hidden:1")
        await asyncio.sleep(2.0)
        await p.click(vis["uuid"], "visible:2")
        await p.click(vis["uuid"], "nonsense:3")  # anything else is ignored
        await answer(p, ("3", "4"))
        await p.click(p.button("Next")["uuid"])
        await until_title(p, "Page 2 ")
        await p.ws.close()
        return p.pid, time.time() - t0

    pid, wall = asyncio.run(main())
    rows = [e for e in app.service.storage.events(pid) if e[2] in ("shown", "left")]
    page1 = next(e[3] for e in rows if e[2] == "left")  # left on the page shown, and only there
    assert [e[2] for e in rows if e[3] == page1] == ["shown", "left", "shown"]
    ev = [(e[1], e[2]) for e in app.service.storage.events(pid, page1)]
    active = active_seconds(ev)
    assert wall > 2.0 and active < wall - 1.9, (active, wall)
