"""Viewer benchmark: 100k states, cached projection, headless Chromium.

Measures (JSON on stdout, and ``--out``):

* ``first_frame_s``: from spawning ``python -m ppa_viewer.app RUN`` to the first rendered
  frame with the point cloud in headless Chromium (browser already running; goal <= 10 s),
  split into ``server_ready_s`` (HTTP answers) and the page's share;
* ``click_ms``: server time from a scene click to the filled panel (ray pick over all
  states, explanation, frame, panel and scene updates), from the server's own log, for
  the browser's random clicks that hit a state; ``click_ms_ws`` the same for clicks aimed
  at random states through viser's websocket protocol (goal <= 100 ms);
* ``server_rss_mb`` / ``server_peak_rss_mb``: the server process's memory.

The synthetic run (``ppa_viewer.app.synthetic``, stand-in discovery) and its projection
cache are built first and not timed. Usage::

    python -m benchmarks.viewer --n 100000 --method umap --out /tmp/viewer_bench.json
"""

from __future__ import annotations

import argparse
import json
import os
import re
import socket
import subprocess
import sys
import threading
import time
import urllib.request
from pathlib import Path

import numpy as np

from tests.viewer.browser import SCENE_READY, TWO_FRAMES, browser_page

ROOT = Path(__file__).resolve().parents[1]



def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def build_run(run: Path, n: int, method: str) -> dict:
    from core.data.projection import ProjectionParams
    from ppa_viewer.app.data import load_run
    from ppa_viewer.app.state import ProjectionStore
    from ppa_viewer.app.synthetic import write_standin_discovery, write_synthetic_dataset

    t0 = time.perf_counter()
    if not (run / "dataset" / "manifest.json").exists():
        write_synthetic_dataset(run, n=n, d=64, n_classes=4, episode_len=500, numbered_frames=False)
        write_standin_discovery(run, n_patches=64)
    t1 = time.perf_counter()
    data = load_run(run)
    proj = ProjectionStore(data).get("z", ProjectionParams(method=method))  # type: ignore[arg-type]
    return {"build_run_s": round(t1 - t0, 1), "projection_s": round(time.perf_counter() - t1, 1),
            "projection_was_cached": proj.cached}


def rss_mb(pid: int) -> tuple[float, float]:
    txt = Path(f"/proc/{pid}/status").read_text()
    get = lambda k: int(re.search(rf"{k}:\s+(\d+) kB", txt).group(1)) / 1024  # noqa: E731
    return round(get("VmRSS"), 1), round(get("VmHWM"), 1)


def point_pixels(page, n: int) -> list[tuple[float, float]]:
    """``n`` pixels of the scene (left of the panel) drawn in a class colour."""
    import cv2

    from ppa_viewer.app.data import class_colors

    buf = np.frombuffer(page.screenshot(timeout=120_000), np.uint8)  # slow on a loaded machine
    img = cv2.cvtColor(cv2.imdecode(buf, cv2.IMREAD_COLOR), cv2.COLOR_BGR2RGB).astype(int)
    img[:, 860:] = 255
    mask = np.zeros(img.shape[:2], bool)
    for rgb in class_colors(4):
        mask |= (np.abs(img - rgb[None, None]) <= 12).all(-1)
    ys, xs = np.nonzero(mask)
    pick = np.random.default_rng(0).choice(len(xs), min(n, len(xs)), replace=False)
    return [(float(xs[i]), float(ys[i])) for i in pick]


def ws_clicks(run: Path, method: str, n: int) -> dict:
    """Server click -> panel time for clicks aimed at random states, sent over viser's websocket
    protocol by a Python client (the browser's random clicks often land between states)."""
    from ppa_viewer.app.server import App, ViewConfig
    from tests.viewer.conftest import WsClient, wait_for

    app = App(ViewConfig(run=run, port=0, projection=method))  # type: ignore[arg-type]
    ws = WsClient(app.url)
    try:
        wait_for(lambda: len(app.sessions) == 1, what="session")
        s = next(iter(app.sessions.values()))
        rng = np.random.default_rng(1)
        for i in rng.choice(s.st.data.n, n, replace=False):
            k = len(s.timings)
            o = s.st.coords[i] + np.array([1.9, -1.9, 1.3])
            ws.click(o, s.st.coords[i] - o)
            wait_for(lambda k=k: len(s.timings) > k, what="click handled")
        t = np.array(s.timings)
        return {"n": len(t), "median": round(float(np.median(t)), 1),
                "p90": round(float(np.percentile(t, 90)), 1), "max": round(float(t.max()), 1)}
    finally:
        ws.close()
        app.stop()


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--n", type=int, default=100_000)
    ap.add_argument("--run", type=Path, default=Path("/tmp/ppa_viewer_bench_run"))
    ap.add_argument("--method", choices=("umap", "pca"), default="umap")
    ap.add_argument("--clicks", type=int, default=30)
    ap.add_argument("--out", type=Path, default=None)
    args = ap.parse_args()

    res: dict = {"n_states": args.n, "projection": args.method, **build_run(args.run, args.n, args.method)}
    port = free_port()
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    lines: list[str] = []
    with browser_page() as page:
        t0 = time.perf_counter()
        proc = subprocess.Popen([sys.executable, "-m", "ppa_viewer.app", str(args.run), "--port", str(port),
                                 "--projection", args.method, "--verbose"], cwd=ROOT, env=env,
                                stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
        reader = threading.Thread(target=lambda: [lines.append(ln) for ln in proc.stdout], daemon=True)
        reader.start()
        try:
            url = f"http://127.0.0.1:{port}/"
            while True:
                try:
                    urllib.request.urlopen(url, timeout=1).read(16)
                    break
                except OSError:
                    if proc.poll() is not None:
                        raise RuntimeError("server died:\n" + "".join(lines)) from None
                    time.sleep(0.05)
            res["server_ready_s"] = round(time.perf_counter() - t0, 2)
            page.goto(url)
            page.wait_for_function(SCENE_READY, timeout=120_000)
            page.evaluate(TWO_FRAMES)
            res["first_frame_s"] = round(time.perf_counter() - t0, 2)
            page.wait_for_function("() => window.__viserPointer && window.__viserPointer.hasSceneClickFilter()")
            for x, y in point_pixels(page, args.clicks):  # aim at drawn states
                page.mouse.click(x, y)
                page.wait_for_timeout(250)
            page.wait_for_timeout(1000)
            res["server_rss_mb"], res["server_peak_rss_mb"] = rss_mb(proc.pid)
        finally:
            proc.terminate()
            proc.wait(10)
            reader.join(5)
    hits = [float(m.group(1)) for ln in lines
            if (m := re.search(r"click -> panel ([\d.]+) ms \(state (\d+)\)", ln))]
    misses = sum("(state None)" in ln for ln in lines)
    res["clicks"] = {"hits": len(hits), "misses": misses}
    if hits:
        h = np.array(hits)
        res["click_ms"] = {"median": round(float(np.median(h)), 1), "p90": round(float(np.percentile(h, 90)), 1),
                           "max": round(float(h.max()), 1)}
    res["click_ms_ws"] = ws_clicks(args.run, args.method, args.clicks)
    res["goals"] = {"first_frame_s<=10": res.get("first_frame_s", 1e9) <= 10,
                    "click_ms_median<=100": res["click_ms_ws"]["median"] <= 100}
    out = json.dumps(res, indent=2)
    print(out)
    if args.out:
        args.out.write_text(out + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
