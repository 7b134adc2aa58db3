"""How long the README's main job takes to show the viewer: first start and second start.

Runs ``ppa explore POLICY --run DIR`` as a subprocess, twice, while a competing CPU-bound
process (a Python busy loop, bounded in time and killed at the end) occupies one of the
machine's cores, and polls ``http://127.0.0.1:PORT/`` until the viewer answers:

* ``first_start_s``: a fresh run directory (collect → discover → PW-Nets → viewer); the
  server is left running until its background UMAP is fitted and cached
  (``umap_background_s``, from the spawn), then stopped;
* ``second_start_s``: the same command again, every stage and the UMAP cached.

``*_ready_s`` is when the server printed its URL (the run is loaded and a connecting client is
drawn at once); ``*_events`` the times of the log lines (what the start spent its time on).
Prints JSON. Loopback only. Usage (from the repository root)::

    python -m benchmarks.first_start                       # 10k steps, 200 epochs: minutes
    python -m benchmarks.first_start --steps 2000 --epochs 5 --keep /tmp/run
    python -m benchmarks.first_start --run /tmp/run --second-only   # a prepared run
"""

from __future__ import annotations

import argparse
import json
import os
import re
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
import urllib.request
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
HOST = "127.0.0.1"
BUSY_LOOP = "import time\nend = time.monotonic() + {seconds}\nwhile time.monotonic() < end:\n    pass\n"


def free_port() -> int:
    """A free TCP port on the loopback interface."""
    with socket.socket() as s:
        s.bind((HOST, 0))
        return int(s.getsockname()[1])


def answers(url: str) -> bool:
    """True when ``url`` answers an HTTP GET (any status)."""
    try:
        with urllib.request.urlopen(url, timeout=1.0) as r:
            return r.status < 500
    except OSError:
        return False


class Server:
    """One ``ppa explore`` subprocess; its stdout lines are kept with their arrival times."""

    def __init__(self, args: list[str], env: dict[str, str]) -> None:
        self.t0 = time.monotonic()
        self.proc = subprocess.Popen([sys.executable, "-m", "ppa_viewer.cli", "explore", *args],
                                     cwd=ROOT, env=env, stdout=subprocess.PIPE,
                                     stderr=subprocess.STDOUT, text=True, bufsize=1)
        self.lines: list[tuple[float, str]] = []
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()

    def _read(self) -> None:
        assert self.proc.stdout is not None
        for line in self.proc.stdout:
            self.lines.append((time.monotonic() - self.t0, line.rstrip()))

    def first(self, pattern: str) -> tuple[float, re.Match[str]] | None:
        for t, line in list(self.lines):
            m = re.search(pattern, line)
            if m:
                return t, m
        return None

    def wait_line(self, pattern: str, timeout: float) -> tuple[float, re.Match[str]] | None:
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            hit = self.first(pattern)
            if hit is not None:
                return hit
            if self.proc.poll() is not None:
                time.sleep(0.2)  # let the reader drain the last lines
                return self.first(pattern)
            time.sleep(0.05)
        return None

    def wait_http(self, port: int, timeout: float) -> float | None:
        """Seconds from the spawn until the viewer answers on ``port``."""
        end = time.monotonic() + timeout
        url = f"http://{HOST}:{port}/"
        while time.monotonic() < end and self.proc.poll() is None:
            if answers(url):
                return time.monotonic() - self.t0
            time.sleep(0.1)
        return None

    def stop(self) -> None:
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGINT)  # the viewer stops its server on Ctrl-C
            try:
                self.proc.wait(15)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(15)
        self._reader.join(5)

    def tail(self, n: int = 15) -> list[str]:
        return [line for _, line in self.lines[-n:]]


def stages(server: Server) -> dict[str, float | str]:
    """``{stage: seconds | "cached"}`` from the pipeline's log lines."""
    out: dict[str, float | str] = {}
    for _, line in server.lines:
        m = re.match(r"\[([\w ]+)\] (?:done in ([\d.]+) s|(cached)\b)", line)
        if m:
            out[m.group(1)] = float(m.group(2)) if m.group(2) else "cached"
    return out


def events(server: Server) -> dict[str, float]:
    """Arrival time of each pipeline / viewer log line, keyed by its first words."""
    out: dict[str, float] = {}
    for t, line in server.lines:
        for m in re.finditer(r"(\[[\w ]+\]( \w+)?|PPA Viewer)", line):
            out.setdefault(m.group(0), round(t, 2))
    return out


def start(args: list[str], env: dict[str, str], port: int, timeout: float) -> tuple[Server, dict]:
    """Spawn one start and wait for the viewer; returns the server (still running) and times."""
    srv = Server(args, env)
    up = srv.wait_http(port, timeout)
    if up is None:
        srv.stop()
        raise SystemExit(f"the viewer never answered on port {port}:\n" + "\n".join(srv.tail()))
    ready = srv.wait_line(r"PPA Viewer for .* at http", 60.0)
    return srv, {"start_s": round(up, 2), "ready_s": round(ready[0], 2) if ready else None}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--policy", default="assets/policies/LunarLander-v3")
    ap.add_argument("--steps", type=int, default=10_000)
    ap.add_argument("--epochs", type=int, default=200)
    ap.add_argument("--run", type=Path, default=None,
                    help="run directory (default: a fresh temporary one, removed at the end)")
    ap.add_argument("--keep", type=Path, default=None,
                    help="a fresh run directory that is kept afterwards (for --second-only)")
    ap.add_argument("--second-only", action="store_true",
                    help="measure only a cached start of --run (prepared before)")
    ap.add_argument("--port", type=int, default=0, help="viewer port (default: a free one)")
    ap.add_argument("--threads", type=int, default=1, help="--threads of ppa explore")
    ap.add_argument("--no-load", action="store_true", help="without the competing process")
    ap.add_argument("--timeout", type=float, default=3600.0, help="seconds allowed per start")
    a = ap.parse_args(argv)

    tmp = None
    if a.run is not None and a.keep is not None:
        ap.error("give --run or --keep, not both")
    run = a.run or a.keep
    if run is None:
        tmp = Path(tempfile.mkdtemp(prefix="ppa-first-start-"))
        run = tmp / "run"
    elif not a.second_only and run.exists() and any(run.iterdir()):
        ap.error(f"{run} is not empty: a first start needs a fresh run directory "
                 "(or pass --second-only)")
    port = a.port or free_port()
    env = dict(os.environ, PYTHONUNBUFFERED="1", OMP_NUM_THREADS=str(a.threads),
               NUMBA_NUM_THREADS=str(a.threads), MKL_NUM_THREADS=str(a.threads),
               OPENBLAS_NUM_THREADS=str(a.threads))
    env.setdefault("MUJOCO_GL", "egl")
    args = [a.policy, "--run", str(run), "--steps", str(a.steps), "--epochs", str(a.epochs),
            "--threads", str(a.threads), "--host", HOST, "--port", str(port), "--no-progress"]
    bound = 2 * a.timeout + 300
    load = None if a.no_load else subprocess.Popen(
        [sys.executable, "-c", BUSY_LOOP.format(seconds=bound)])
    out: dict[str, object] = {"policy": a.policy, "steps": a.steps, "epochs": a.epochs,
                              "run": str(run), "competing_load": load is not None,
                              "threads": a.threads, "cpu_count": os.cpu_count(),
                              "loadavg_before": os.getloadavg()[0]}
    try:
        if not a.second_only:
            srv, t = start(args, env, port, a.timeout)
            try:
                out["first_start_s"], out["first_ready_s"] = t["start_s"], t["ready_s"]
                fit = srv.wait_line(r"\[ppa view\] UMAP (ready in|failed)", a.timeout)
                out["umap_background_s"] = round(fit[0], 2) if fit else None
                out["umap_result"] = fit[1].group(1) if fit else "timeout"
            finally:
                srv.stop()
            out["stages"] = stages(srv)
            out["first_events"] = events(srv)
        srv, t = start(args, env, port, a.timeout)
        srv.stop()
        out["second_start_s"], out["second_ready_s"] = t["start_s"], t["ready_s"]
        out["second_stages"] = stages(srv)
        out["second_events"] = events(srv)
        out["second_fitted_umap"] = srv.first(r"UMAP fitting") is not None
    finally:
        if load is not None:
            load.kill()
            load.wait()
        if tmp is not None:
            shutil.rmtree(tmp, ignore_errors=True)
    out["loadavg_after"] = os.getloadavg()[0]
    print(json.dumps(out, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
