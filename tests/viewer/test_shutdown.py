"""The served viewer stops on Ctrl-C within seconds, says which port it took, and says that a
positional argument goes without its flag."""

from __future__ import annotations

import re
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

from ppa_viewer.app.server import App, ViewConfig
from ppa_viewer.cli import main

from .conftest import WsClient

ROOT = Path(__file__).resolve().parents[2]

# `ppa view` as the console script runs it; once a client is connected, the served session
# starts a UMAP fit from its View tab (Apply), which runs for seconds: the moment a Ctrl-C
# used to wait for (Python joins thread-pool workers at exit)
SERVE = """
import sys, threading, time
import ppa_viewer.app.server as server
from ppa_viewer.cli import main
init = server.App.__init__
def apply_umap_on_connect(self, *a, **k):
    init(self, *a, **k)
    def go():
        while not self.sessions:
            time.sleep(0.02)
        s = next(iter(self.sessions.values()))
        s.gui_method.value = "umap"
        s.gui_apply.value = True  # a button: its callback runs as a click's would
        print("APPLIED", flush=True)
    threading.Thread(target=go, daemon=True).start()
server.App.__init__ = apply_umap_on_connect
sys.exit(main(["view", sys.argv[1], "--port", "0", "--projection", "pca", "--no-cache"]))
"""


def test_ctrl_c_stops_a_served_viewer_within_seconds(tmp_path) -> None:
    from ppa_viewer.app.synthetic import write_synthetic_dataset

    # enough states that the UMAP fit outlasts the test's wait by seconds, numba compiled or not
    write_synthetic_dataset(tmp_path, n=8000, d=16, n_classes=3, numbered_frames=False)
    # Ctrl-C as a terminal delivers it: a shell's background job (`pytest ... &`) starts with
    # SIGINT ignored, and Python keeps an ignored SIGINT ignored in every child it starts
    p = subprocess.Popen([sys.executable, "-c", SERVE, str(tmp_path)], cwd=ROOT, stdout=subprocess.PIPE,
                         stderr=subprocess.STDOUT, text=True,
                         preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    ws = None
    try:
        url = None
        t0 = time.monotonic()
        while url is None and time.monotonic() - t0 < 60:
            m = re.search(r"PPA Viewer for .* at (http://\S+)", p.stdout.readline())
            url = m.group(1) if m else None
        assert url, "the viewer never said where it serves"
        ws = WsClient(url)
        while "APPLIED" not in p.stdout.readline():
            pass
        time.sleep(4.0)  # the UMAP fit is under way (umap imported, numba compiling or fitting)
        t0 = time.monotonic()
        p.send_signal(signal.SIGINT)
        out, _ = p.communicate(timeout=30)
        took = time.monotonic() - t0
    finally:
        if ws is not None:
            ws.close()
        if p.poll() is None:
            p.kill()
            p.wait()
    assert p.returncode == 130 and "ppa view: interrupted" in out
    assert took < 3.0, f"Ctrl-C took {took:.1f} s to stop the viewer"


def test_a_busy_port_says_where_it_serves(syn_run) -> None:
    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        port = taken.getsockname()[1]
        lines: list[str] = []
        app = App(ViewConfig(run=syn_run, port=port, projection="pca"), log=lines.append)
        try:
            got = app.server.get_port()
            assert got != port
            assert lines[0] == f"port {port} busy, serving on {got}"
        finally:
            app.stop()


def test_a_free_port_says_nothing_about_ports(syn_run) -> None:
    lines: list[str] = []
    app = App(ViewConfig(run=syn_run, port=0, projection="pca"), log=lines.append)
    app.stop()
    assert not any("busy" in line for line in lines)


@pytest.mark.parametrize(("argv", "line"), [
    (["explore", "--policy", "X"], "ppa explore: error: POLICY is positional: write `ppa explore X`, "
                                   "not `ppa explore --policy X`"),
    (["view", "--run=runs/cp"], "ppa view: error: RUN is positional: write `ppa view runs/cp`, "
                                "not `ppa view --run runs/cp`"),
])
def test_a_positional_given_as_a_flag_says_so(argv, line, capsys) -> None:
    assert main(argv) == 2
    assert capsys.readouterr().err.strip() == line
