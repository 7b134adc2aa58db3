"""Study server under a flood of oversized websocket messages (issue #29 a).

viser accepts 50 MiB messages; before the study's 64 KiB cap (``ppa_viewer.study.app.
MAX_MESSAGE``) 100 unauthenticated 49 MiB messages took the server from 78 MiB to 2 GiB.
Here ``--clients`` connections (200) open at once, each completes the websocket handshake
and starts one ``--frame-mib`` (49) MiB binary frame, streaming its payload as fast as the
server takes it, while a synthetic participant (``tests/study/study_wsclient.py``, viser's
real protocol) walks through the whole shipped study (``assets/study/carracing``, copied to a
temp folder); a second participant runs after the flood.

JSON on stdout (and ``--out``): the server process's RSS before the flood, its peak sampled
every 20 ms during it, its ``VmHWM`` (the kernel's peak, start included), the close codes
the flooders got, the most payload one of them got written (into the kernel's socket buffers too) before the server closed it,
and whether both participants reached the debrief. Usage::

    python -m benchmarks.study_flood --clients 200 --frame-mib 49 --out /tmp/flood.json
"""

from __future__ import annotations

import argparse
import asyncio
import base64
import collections
import json
import os
import shutil
import tempfile
import threading
import time
from pathlib import Path

import viser

from tests.study.study_server import Server, free_port
from tests.study.study_wsclient import Participant

ROOT = Path(__file__).resolve().parents[1]
STUDY = ROOT / "assets" / "study" / "carracing"
CHUNK = bytes(64 * 1024)
"""The payload streamed, over and over (mask key 0: the masked bytes are these zeros), so the
benchmark holds 64 KiB, not ``clients x frame`` bytes."""


def proc_status(pid: int, key: str) -> float:
    """``VmRSS`` / ``VmHWM`` of ``pid`` in MiB."""
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith(key + ":"):
            return int(line.split()[1]) / 1024
    raise RuntimeError(f"/proc/{pid}/status has no {key}")


def frame_header(size: int) -> bytes:
    """A masked, final binary websocket frame header announcing ``size`` payload bytes
    (RFC 6455 §5.2: 127 then a 64-bit length, then the 4-byte mask key, here 0)."""
    return bytes([0x82, 0x80 | 127]) + size.to_bytes(8, "big") + bytes(4)


async def flood_one(port: int, size: int) -> tuple[int | None, int]:
    """One unauthenticated connection: handshake, then one ``size``-byte frame.

    Returns ``(close code the server sent or None, payload bytes written before the server
    closed the connection)``.
    """
    reader, writer = await asyncio.open_connection("127.0.0.1", port)
    key = base64.b64encode(os.urandom(16)).decode()
    writer.write((f"GET / HTTP/1.1\r\nHost: 127.0.0.1:{port}\r\nUpgrade: websocket\r\n"
                  f"Connection: Upgrade\r\nSec-WebSocket-Key: {key}\r\n"
                  "Sec-WebSocket-Version: 13\r\n"
                  f"Sec-WebSocket-Protocol: viser-v{viser.__version__}\r\n\r\n").encode())
    status = await asyncio.wait_for(reader.readuntil(b"\r\n\r\n"), 60)
    if b" 101 " not in status.split(b"\r\n")[0]:
        raise RuntimeError(f"handshake refused: {status[:80]!r}")

    async def close_code() -> int | None:
        """Read the server's frames (unmasked) until its close frame: the code in it."""
        try:
            while True:
                head = await reader.readexactly(2)
                n = head[1] & 0x7F
                if n >= 126:
                    n = int.from_bytes(await reader.readexactly(2 if n == 126 else 8), "big")
                body = await reader.readexactly(n)
                if head[0] & 0x0F == 0x8:
                    return int.from_bytes(body[:2], "big") if n >= 2 else None
        except (ConnectionError, OSError, asyncio.IncompleteReadError):
            return None

    code_task = asyncio.create_task(close_code())
    sent = 0
    try:
        writer.write(frame_header(size))
        while sent < size and not code_task.done():
            n = min(len(CHUNK), size - sent)
            writer.write(CHUNK[:n])
            await asyncio.wait_for(writer.drain(), 30)
            sent += n
    except (ConnectionError, OSError, asyncio.TimeoutError):
        pass
    code = await asyncio.wait_for(code_task, 30)
    writer.close()
    try:
        await writer.wait_closed()
    except (ConnectionError, OSError):
        pass
    return code, sent


class Sampler(threading.Thread):
    """The peak ``VmRSS`` of a process, sampled every ``every`` seconds until stopped."""

    def __init__(self, pid: int, every: float = 0.02):
        super().__init__(daemon=True)
        self.pid, self.every, self.peak = pid, every, 0.0
        self.halt = threading.Event()

    def run(self) -> None:
        while not self.halt.is_set():
            self.peak = max(self.peak, proc_status(self.pid, "VmRSS"))
            time.sleep(self.every)


async def flood(port: int, clients: int, size: int) -> dict:
    """``clients`` flooders at once beside one participant; then one more participant."""
    url = f"ws://127.0.0.1:{port}"
    during = Participant(lambda: url, link_pid="flood-during", seed=1)
    walk = asyncio.create_task(during.run(timeout=240))
    t0 = time.monotonic()
    results = await asyncio.gather(*(flood_one(port, size) for _ in range(clients)),
                                   return_exceptions=True)
    flood_s = time.monotonic() - t0
    await walk
    after = Participant(lambda: url, link_pid="flood-after", seed=2)
    await after.run(timeout=240)
    codes = collections.Counter(str(r[0]) if isinstance(r, tuple) else type(r).__name__
                                for r in results)
    sent = [r[1] for r in results if isinstance(r, tuple)]
    return {"flood_s": round(flood_s, 2), "close_codes": dict(codes),
            "max_payload_written_mib": round(max(sent, default=0) / 2**20, 3),
            "participant_during_flood_done": during.done,
            "participant_during_flood_error": during.error,
            "participant_after_flood_done": after.done,
            "participant_after_flood_error": after.error}


def main(argv: list[str] | None = None) -> dict:
    """Run the benchmark; print and return its JSON."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--clients", type=int, default=200)
    ap.add_argument("--frame-mib", type=int, default=49)
    ap.add_argument("--limit-mib", type=float, default=300.0,
                    help="the bound the server's peak RSS must stay under")
    ap.add_argument("--out", type=Path, default=None)
    args = ap.parse_args(argv)
    with tempfile.TemporaryDirectory(prefix="ppa-flood-") as tmp:
        study = Path(tmp) / "study"
        shutil.copytree(STUDY, study)
        server = Server(study, free_port(), log=Path(tmp) / "server.log").start()
        try:
            assert server.proc is not None
            pid = server.proc.pid
            time.sleep(1.0)
            before = proc_status(pid, "VmRSS")
            sampler = Sampler(pid)
            sampler.start()
            res = asyncio.run(flood(server.port, args.clients, args.frame_mib << 20))
            sampler.halt.set()
            sampler.join()
            out = {"benchmark": "study_flood", "study": str(STUDY.relative_to(ROOT)),
                   "clients": args.clients, "frame_mib": args.frame_mib,
                   "offered_mib": args.clients * args.frame_mib,
                   "server_rss_mib_before": round(before, 1),
                   "server_rss_mib_peak": round(sampler.peak, 1),
                   "server_vmhwm_mib": round(proc_status(pid, "VmHWM"), 1),
                   "server_rss_mib_after": round(proc_status(pid, "VmRSS"), 1),
                   "limit_mib": args.limit_mib, **res}
            out["under_limit"] = out["server_vmhwm_mib"] < args.limit_mib
        finally:
            server.stop()
    text = json.dumps(out, indent=1)
    print(text)
    if args.out:
        args.out.write_text(text + "\n")
    return out


if __name__ == "__main__":
    main()
