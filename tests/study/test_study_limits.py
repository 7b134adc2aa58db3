"""Issue #29 items 4 and 6: the admin token cannot be brute-forced (strength checked at start,
wrong tokens locked out per tab and per address), and no browser message can grow the server
(a 64 KiB message cap, far under viser's 50 MiB). Over viser's real websocket on 127.0.0.1."""

from __future__ import annotations

import asyncio
import time
from pathlib import Path

import msgspec
import pytest
import viser
import websockets

from core.study.session import TEXT_MAX, Study
from core.study.storage import Storage
from ppa_viewer.study.app import MAX_MESSAGE, MAX_QUEUE, StudyApp
from tests.study.study_helpers import make_synthetic_study
from tests.study.study_server import Server, free_port
from tests.study.study_wsclient import Participant
from tests.study.test_study_faults import one_line_error, serve_main

LOCKOUT_S = 6.0
N_BIG = 20
BIG_MIB = (1, 2, 3, 4, 5)
RSS_GROWTH_MIB = 40
"""Bound on the server's RSS growth over ``N_BIG`` oversized messages (uncapped, each one
was buffered whole: 100 x 49 MiB took it from 78 MiB to 2 GiB)."""


# -- the token file ---------------------------------------------------------------------------
@pytest.mark.parametrize("token", ["x", "0123456789abcdef0123456789abcde", "A" * 40,
                                   "short-but-urlsafe_20c"])
def test_a_weak_admin_token_refuses_to_serve(synthetic_study, capsys, token):
    path = synthetic_study / "admin_token"
    path.write_text(token + "\n")
    assert serve_main(str(synthetic_study)) == 2
    line = one_line_error(capsys)
    assert "too weak" in line and str(path) in line


def test_a_missing_admin_token_is_made_strong(synthetic_study):
    from core.study.session import admin_token_weakness, ensure_admin_token

    (synthetic_study / "admin_token").unlink()
    path = ensure_admin_token(synthetic_study)
    token = path.read_text().strip()
    assert admin_token_weakness(token) is None and len(token) >= 22
    assert path.stat().st_mode & 0o077 == 0
    assert admin_token_weakness("0123456789abcdef0123456789abcdef") is None  # 32 hex: 128 bits
    assert admin_token_weakness("0123456789abcdef0123456789abcde") is not None
    assert admin_token_weakness("Q" * 21 + "-") is None  # 22 url-safe characters: 132 bits


# -- the lockout, over the websocket --------------------------------------------------------------
@pytest.fixture(scope="module")
def app(tmp_path_factory):
    study_dir = make_synthetic_study(tmp_path_factory.mktemp("limits") / "study")
    server = StudyApp(Study(study_dir), Storage(study_dir / "responses.sqlite"), "127.0.0.1",
                      free_port(), free_port(), admin_lockout_s=LOCKOUT_S)
    yield server
    server.stop()


def admin_tab(app: StudyApp) -> Participant:
    return Participant(lambda: f"ws://127.0.0.1:{app.admin_port}")


async def try_token(app: StudyApp, a: Participant, token: str) -> str:
    """Type ``token`` and press Open; what the tab shows then (its status or the progress)."""
    box = next(c for c in a.shown() if c["type"] == "GuiTextMessage")
    refused = app.refused
    await a.send({"type": "GuiUpdateMessage", "uuid": box["uuid"], "updates": {"value": token}})
    await asyncio.sleep(0.1)
    await a.click(a.button("Open")["uuid"])
    end = time.monotonic() + 10.0
    while not (app.refused > refused or a.title().startswith("Study progress")):
        assert time.monotonic() < end, f"no answer to the token (showing {a.title()!r})"
        await a.pump(lambda: False, 0.1)
    await a.pump(lambda: False, 0.3)  # the status text that goes with it
    return "opened" if a.title().startswith("Study progress") else a.text()


def test_wrong_tokens_lock_the_tab_and_its_address_out(app, caplog):
    right = (app.service.study.root / "admin_token").read_text().strip()

    async def main() -> None:
        a = admin_tab(app)
        await a.open()
        assert await a.pump(lambda: a.button("Open") is not None)
        for i in range(6):
            shown = await try_token(app, a, f"wrong-{i}-" + "x" * 30)
            assert "too many wrong tokens" in shown if i >= 4 else "missing or wrong" in shown
            if i == 4:
                locked_at = time.monotonic()
        shown = await try_token(app, a, right)
        assert shown != "opened" and "too many wrong tokens" in shown
        b = admin_tab(app)  # a reload: a new connection from the same address
        await b.open()
        assert await b.pump(lambda: b.button("Open") is not None)
        assert "too many wrong tokens" in await try_token(app, b, right)
        assert time.monotonic() < locked_at + LOCKOUT_S, "too slow to see the lockout"
        await asyncio.sleep(locked_at + LOCKOUT_S + 0.2 - time.monotonic())
        assert await try_token(app, b, right) == "opened"
        assert await try_token(app, a, right) == "opened"
        await a.ws.close()
        await b.ws.close()

    with caplog.at_level("WARNING", logger="ppa.study.admin"):
        asyncio.run(main())
    locked = [r.getMessage() for r in caplog.records if "locked out" in r.getMessage()]
    assert locked and "127.0.0.1" in locked[0], locked


def test_the_lockout_grows_and_counts_separately():
    from ppa_viewer.study.admin import AdminLockout

    now = [0.0]
    lock = AdminLockout(tries=5, base_s=10.0, max_s=25.0, clock=lambda: now[0])
    keys = ("connection 1", "address 10.0.0.1")
    spans = []
    for _ in range(3):
        for _ in range(5):
            span = lock.wrong(keys)
        spans.append(span)
        assert lock.locked(keys) == span and lock.locked(("address 10.0.0.2",)) == 0
        now[0] += span
        assert lock.locked(keys) == 0
    assert spans == [10.0, 20.0, 25.0]
    for _ in range(5):
        lock.wrong(keys)
    lock.forget("connection 1")  # the tab closed: its address stays locked
    assert lock.locked(("connection 1",)) == 0 and lock.locked(keys) == 25.0
    assert "connection 1" not in lock._wrong and "connection 1" not in lock._strikes


# -- message sizes --------------------------------------------------------------------------------
def test_the_largest_page_message_is_far_under_the_cap(app):
    """A whole participant run (consent to debrief) and an admin login: the largest
    message sent, and a typed answer at the limit of 4-byte characters."""
    sizes: list[int] = []
    real_send = Participant.send

    async def send(self, msg):
        sizes.append(len(msgspec.msgpack.encode(msg)))
        await real_send(self, msg)

    async def main() -> None:
        Participant.send = send  # type: ignore[method-assign]
        try:
            p = Participant(lambda: f"ws://127.0.0.1:{app.port}", link_pid="sizes01")
            await p.run(timeout=120)
            assert p.done, p.error
            a = admin_tab(app)
            await a.open()
            assert await a.pump(lambda: a.button("Open") is not None)
            right = (app.service.study.root / "admin_token").read_text().strip()
            assert await try_token(app, a, right) == "opened"
            await a.ws.close()
        finally:
            Participant.send = real_send  # type: ignore[method-assign]

    asyncio.run(main())
    answer = msgspec.msgpack.encode({"type": "GuiUpdateMessage", "uuid": "u" * 36,
                                     "updates": {"value": "\U0001F600" * TEXT_MAX}})
    print(f"largest page message {max(sizes)} B over {len(sizes)}; a {TEXT_MAX}-character "
          f"answer of 4-byte characters {len(answer)} B; cap {MAX_MESSAGE} B")
    assert max(sizes) < 2048
    assert len(answer) * 4 < MAX_MESSAGE


def test_the_pages_limit_typed_answers(app):
    from ppa_viewer.study.texts import study_js

    assert f'"maxlength", "{TEXT_MAX}"' in study_js()


async def close_code(ws, timeout: float = 10.0) -> int | None:
    """Read until the server closes ``ws``; its close code (``ws`` is closed then)."""
    end = time.monotonic() + timeout
    code = None
    try:
        while time.monotonic() < end:
            await asyncio.wait_for(ws.recv(), max(0.01, end - time.monotonic()))
    except websockets.exceptions.ConnectionClosed as e:
        code = e.rcvd.code if e.rcvd else None
    except asyncio.TimeoutError:
        pass
    # the connection the server aborted is closed already: close() itself races the
    # transport's teardown in websockets' client (AttributeError on a lost loop)
    await asyncio.wait_for(ws.wait_closed(), 10)
    return code


def _rss_mib(pid: int) -> float:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024
    raise AssertionError("no VmRSS")


def test_oversized_messages_are_refused_and_do_not_grow_the_server(tmp_path):
    study_dir = make_synthetic_study(tmp_path / "study")
    server = Server(study_dir, free_port()).start()
    try:
        async def big(n_mib: int) -> int | None:
            """One unauthenticated connection sending one ``n_mib`` MiB message."""
            ws = await websockets.connect(server.url, max_size=None, open_timeout=10,
                                          subprotocols=[f"viser-v{viser.__version__}"])
            try:
                await ws.send(b"\x81" + b"x" * (n_mib << 20))
            except websockets.exceptions.ConnectionClosed:
                pass
            return await close_code(ws)

        async def main() -> tuple[float, float, list]:
            first = Participant(lambda: server.url, link_pid="before01")
            first.stop_at_page = 0
            task = asyncio.create_task(first.session())
            end = time.monotonic() + 30
            while not first.title().startswith("Page 1 ") and time.monotonic() < end:
                await asyncio.sleep(0.2)
            task.cancel()
            await asyncio.sleep(0.5)
            before = _rss_mib(server.proc.pid)
            t0 = time.monotonic()
            codes = []
            for i in range(N_BIG):
                codes.append(await big(BIG_MIB[i % len(BIG_MIB)]))
            assert time.monotonic() - t0 < 60
            await asyncio.sleep(0.5)
            after = _rss_mib(server.proc.pid)
            p = Participant(lambda: server.url, link_pid="after01")
            await p.run(timeout=120)
            assert p.done, p.error
            return before, after, codes

        before, after, codes = asyncio.run(main())
        print(f"server RSS {before:.1f} MiB before, {after:.1f} MiB after {N_BIG} messages of "
              f"{BIG_MIB} MiB; close codes {set(codes)}")
        assert codes == [1009] * N_BIG, codes
        assert after - before < RSS_GROWTH_MIB, (before, after)
        assert MAX_QUEUE * MAX_MESSAGE <= 1 << 20
    finally:
        server.stop()


def test_a_long_message_closes_only_its_own_connection(app):
    async def main() -> str:
        p = Participant(lambda: f"ws://127.0.0.1:{app.port}")
        await p.open()
        assert await p.pump(lambda: p.button("I agree") is not None)
        for port in (app.port, app.admin_port):  # both servers are capped
            ws = await websockets.connect(f"ws://127.0.0.1:{port}", max_size=None,
                                          subprotocols=[f"viser-v{viser.__version__}"])
            await ws.send(msgspec.msgpack.encode({"type": "GuiUpdateMessage", "uuid": "x",
                                                  "updates": {"value": "a" * MAX_MESSAGE}}))
            assert await close_code(ws) == 1009, port
        await p.click(p.button("I agree")["uuid"])
        assert await p.pump(lambda: p.title().startswith("Instructions"))
        await p.ws.close()
        return p.title()

    assert asyncio.run(main()) == "Instructions"
