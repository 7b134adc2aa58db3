"""The study server through viser's real websocket protocol, with a crash in the middle."""

from __future__ import annotations

import asyncio
import collections
import sqlite3
import time
from pathlib import Path

import msgspec
import pytest
import viser
import websockets

from core.study.export import export, tidy_rows
from core.study.session import COUNTED, Study
from core.study.storage import Storage
from tests.study.study_helpers import make_synthetic_study
from tests.study.study_server import Server, free_port
from tests.study.study_wsclient import Participant, decode_frame, text_of

N_PARTICIPANTS = 30


def _rows(db: Path) -> set[tuple]:
    """Every stored response as ``(pid, item, question, value)`` (empty before the schema)."""
    try:
        with sqlite3.connect(f"file:{db}?mode=ro", uri=True, timeout=5) as c:
            return set(c.execute("SELECT pid, item, question, value FROM responses"))
    except sqlite3.OperationalError:
        return set()


def _count(db: Path) -> int:
    return len(_rows(db))


def check_export_exact(study_dir: Path, parts: list[Participant], db: str = "") -> int:
    """Every answer a participant gave is stored exactly once, with its value; nothing else."""
    study = Study(study_dir)
    storage = Storage(db or study_dir / "responses.sqlite")
    rows = tidy_rows(study, storage)
    got = collections.Counter((r["pid"], r["position"], r["question"]) for r in rows)
    assert max(got.values()) == 1, "a response was stored twice"
    seqs = {p.pid: study.sequence(p.group, p.seed) for p in storage.participants()}

    def index(pid: str, page: int) -> int:  # "Page k of n" (k - 1; practice -1) -> position
        seq = seqs[pid]
        if page < 0:
            return next(i for i, it in enumerate(seq) if it.kind == "practice")
        return [i for i, it in enumerate(seq) if it.kind in COUNTED][page]

    want = {(p.pid, index(p.pid, pos), q): v for p in parts for (pos, q), v in p.expected.items()}
    assert set(got) == set(want), "responses lost or invented"
    for r in rows:
        assert r["value"] == want[(r["pid"], r["position"], r["question"])]
    for p in parts:  # every rated page of every participant
        s = [r for r in rows if r["pid"] == p.pid]
        rated = {i for i, it in enumerate(seqs[p.pid]) if it.questions}
        assert {r["position"] for r in s} == rated
    csv_path, _, n = export(study, storage, study_dir / "export" / "responses")
    assert n == len(rows) == len(csv_path.read_text().splitlines()) - 1
    return n


@pytest.mark.slow
def test_30_participants_survive_sigkill_and_restart(tmp_path):
    study_dir = make_synthetic_study(tmp_path / "study", n_id=3, n_ood=3, n_protos=2)
    db = study_dir / "responses.sqlite"
    port = free_port()
    server = Server(study_dir, port).start()
    parts = [Participant(lambda: server.url, link_pid=f"link{i:02d}" if i % 3 == 0 else None,
                         seed=i, delay=(0.0, 0.08)) for i in range(N_PARTICIPANTS)]
    # 7 pages (black box) or 9 (prototype group), 2 or 1 questions each
    expected_total = N_PARTICIPANTS // 2 * (7 * 2) + N_PARTICIPANTS // 2 * (7 * 2 + 2)
    at_kill: set[tuple] = set()
    after_restart: set[tuple] = set()
    try:
        async def main() -> None:
            nonlocal at_kill, after_restart
            tasks = [asyncio.create_task(p.run(timeout=240)) for p in parts]
            t0 = time.time()
            while _count(db) < expected_total // 3 and time.time() - t0 < 120:
                await asyncio.sleep(0.05)
            server.kill()  # returns once the process is gone
            at_kill = _rows(db)
            await asyncio.sleep(1.0)  # clients see the connection drop and retry
            await asyncio.to_thread(server.start)
            # clients that reconnect at once may already have added answers: compare rows
            after_restart = _rows(db)
            await asyncio.gather(*tasks)

        asyncio.run(main())
    finally:
        server.stop()
    assert 0 < len(at_kill) < expected_total, "the kill did not happen mid-study"
    assert at_kill <= after_restart, "a response committed before SIGKILL was lost or changed"
    assert all(p.error is None for p in parts), [p.error for p in parts if p.error]
    assert all(p.done for p in parts)
    assert sum(p.reconnects > 0 for p in parts) >= N_PARTICIPANTS // 2  # really reconnected
    assert check_export_exact(study_dir, parts) == expected_total
    groups = collections.Counter(p.group for p in Storage(db).participants())
    assert groups["prototype"] == groups["blackbox"] == N_PARTICIPANTS // 2


async def _connect(url: str):
    ws = await websockets.connect(url, subprotocols=[f"viser-v{viser.__version__}"],
                                  max_size=None)
    return ws


async def _page_ready(p: Participant, timeout: float = 30.0) -> None:
    """Wait until page 1 is shown with its rating groups and its Next button."""
    end = asyncio.get_running_loop().time() + timeout
    while asyncio.get_running_loop().time() < end:
        m = p.gui.modal()
        if m is not None and m["title"].startswith("Page 1 "):
            kinds = [c["type"] for c in p.gui.children(m["uuid"])]
            if "GuiButtonGroupMessage" in kinds and "GuiButtonMessage" in kinds:
                return
        await asyncio.sleep(0.1)
    raise TimeoutError("page 1 did not appear")


@pytest.mark.slow
def test_forged_messages_share_and_admin_refused(tmp_path):
    """A client cannot act for another participant, open a share tunnel or see admin data."""
    study_dir = make_synthetic_study(tmp_path / "study")
    port, admin_port = free_port(), free_port()
    server = Server(study_dir, port, admin_port).start()
    try:
        async def main():
            victim = Participant(lambda: server.url, link_pid="victim")
            victim.stop_at_page = 0  # consents, then idles on page 1 with its page open
            vtask = asyncio.create_task(victim.session())
            await _page_ready(victim)
            groups = [c for c in victim.gui.comps.values() if c["type"] == "GuiButtonGroupMessage"]
            nxt = [c for c in victim.gui.comps.values() if c["type"] == "GuiButtonMessage"]
            assert groups and nxt
            attacker = Participant(lambda: server.url, link_pid="attacker")
            attacker.stop_at_page = 0
            atask = asyncio.create_task(attacker.session())
            await _page_ready(attacker)
            for g in groups:  # the victim's uuids, sent on the attacker's connection
                await attacker.click(g["uuid"], "1")
            for b in nxt:
                await attacker.click(b["uuid"])
            # the attacker's own page: out-of-range, non-numeric, and Next before answering
            own = [c for c in attacker.gui.comps.values() if c["type"] == "GuiButtonGroupMessage"]
            own_next = [c for c in attacker.gui.comps.values() if c["type"] == "GuiButtonMessage"
                        and c["props"]["label"] == "Next"]
            for bad in ("7", "0", "abc", "3.5", ""):
                await attacker.click(own[0]["uuid"], bad)
                await asyncio.sleep(0.2)
            await attacker.click(own_next[0]["uuid"])  # disabled in the UI, sent anyway
            await asyncio.sleep(0.5)
            errors = [text_of(c) for c in attacker.gui.comps.values() if "⚠" in text_of(c)]
            assert errors and ("answer every question" in errors[0] or "1-5" in errors[0]
                               or "between 1 and 5" in errors[0])
            assert attacker.gui.modal()["title"].startswith("Page 1 ")
            await attacker.send({"type": "ShareUrlRequest"})
            await attacker.send({"type": "GuiUpdateMessage", "uuid": groups[0]["uuid"],
                                 "updates": {"no_such_prop": 1}})
            await asyncio.sleep(1.5)
            assert victim.gui.modal()["title"].startswith("Page 1 ")  # victim's page unchanged
            atask.cancel()
            vtask.cancel()
            # admin port without the token: a wrong token shows an error and no data
            ws = await _connect(f"ws://127.0.0.1:{admin_port}")
            await ws.send(msgspec.msgpack.encode({"type": "ViewerCameraMessage",
                          "wxyz": [1, 0, 0, 0], "position": [0, 0, 1], "fov": 1.0, "near": 0.1,
                          "far": 10.0, "image_height": 10, "image_width": 10,
                          "look_at": [0, 0, 0], "up_direction": [0, 0, 1]}))
            seen: list[dict] = []
            end = time.time() + 5
            while time.time() < end:
                try:
                    seen += decode_frame(await asyncio.wait_for(ws.recv(), 0.5))
                except asyncio.TimeoutError:
                    if any(m["type"] == "GuiButtonMessage" for m in seen):
                        break
            text = next(m for m in seen if m["type"] == "GuiTextMessage")
            button = next(m for m in seen if m["type"] == "GuiButtonMessage")
            await ws.send(msgspec.msgpack.encode({"type": "GuiUpdateMessage",
                          "uuid": text["uuid"], "updates": {"value": "guess"}}))
            await ws.send(msgspec.msgpack.encode({"type": "GuiUpdateMessage",
                          "uuid": button["uuid"], "updates": {"value": True}}))
            end = time.time() + 3
            while time.time() < end:
                try:
                    seen += decode_frame(await asyncio.wait_for(ws.recv(), 0.5))
                except asyncio.TimeoutError:
                    pass
            await ws.close()
            return seen

        admin_msgs = asyncio.run(main())
    finally:
        server.stop()
    storage = Storage(study_dir / "responses.sqlite")
    assert [r for r in storage.responses() if r["pid"] == "victim"] == []
    assert not [e for e in storage.events("victim") if e[2] == "choose"]
    assert not [e for e in storage.events("attacker") if e[2] == "choose"]
    assert storage.responses() == []
    dump = str(admin_msgs)
    assert "admin token is missing or wrong" in dump
    assert "victim" not in dump and "participants**" not in dump
    log = server.log.read_text()
    assert "Share URL requested" not in log and "share.viser" not in log
