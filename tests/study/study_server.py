"""Run ``ppa study serve`` in a subprocess (so a test can SIGKILL it)."""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _listening(port: int) -> bool:
    with socket.socket() as s:
        s.settimeout(0.2)
        return s.connect_ex(("127.0.0.1", port)) == 0


class Server:
    """A study server in its own process.

    Parameters
    ----------
    study:
        STUDY directory.
    port, admin_port:
        Ports (admin 0: none).
    db:
        Database URL ('' for the study's SQLite file).
    """

    def __init__(self, study: Path, port: int, admin_port: int = 0, db: str = "",
                 log: Path | None = None):
        self.study, self.port, self.admin_port, self.db = study, port, admin_port, db
        self.log = log or study.parent / f"server-{port}.log"
        self.proc: subprocess.Popen | None = None

    def start(self, timeout: float = 60.0) -> Server:
        cmd = [sys.executable, "-m", "ppa_viewer.study", "serve", str(self.study),
               "--port", str(self.port), "--admin-port", str(self.admin_port)]
        if self.db:
            cmd += ["--db", self.db]
        env = dict(os.environ, PYTHONUNBUFFERED="1")
        with open(self.log, "ab") as log:
            self.proc = subprocess.Popen(cmd, cwd=ROOT, stdout=log, stderr=subprocess.STDOUT,
                                         env=env)
        end = time.time() + timeout
        while time.time() < end:
            if self.proc.poll() is not None:
                raise RuntimeError(f"server exited: {self.log.read_text()[-2000:]}")
            if "ready" in self.log.read_text() and _listening(self.port):
                return self
            time.sleep(0.1)
        raise TimeoutError(f"server did not start: {self.log.read_text()[-2000:]}")

    @property
    def url(self) -> str:
        return f"ws://127.0.0.1:{self.port}"

    def kill(self) -> None:
        """SIGKILL: no clean shutdown, no flush."""
        assert self.proc is not None
        os.kill(self.proc.pid, signal.SIGKILL)
        self.proc.wait(10)
        self.log.write_text(self.log.read_text().replace("ready", "(killed)"))

    def stop(self) -> None:
        if self.proc is not None and self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(10)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(5)
