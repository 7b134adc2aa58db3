"""Issue #29 item 4: the admin token cannot be brute-forced (strength checked at start,
wrong tokens locked out per tab and per address). Over viser's real websocket on 127.0.0.1."""

from __future__ import annotations

import asyncio
import time

import pytest

from core.study.session import Study
from core.study.storage import Storage
from ppa_viewer.study.app import StudyApp
from tests.study.study_helpers import make_synthetic_study
from tests.study.study_server import free_port
from tests.study.study_wsclient import Participant
from tests.study.test_study_faults import one_line_error, serve_main

LOCKOUT_S = 4.0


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
