"""Fixtures for the viewer tests: a synthetic run, a served app, a browserless client.

``WsClient`` speaks viser's websocket protocol from Python (msgpack messages with the
``viser-v<version>`` subprotocol), so GUI and scene callbacks run exactly as they do for a
browser, without one.
"""

from __future__ import annotations

import shutil
import threading
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path

import msgspec
import pytest
import viser
from viser import _messages
from websockets.sync.client import connect

from ppa_viewer.app.server import App, ViewConfig
from ppa_viewer.app.synthetic import write_standin_discovery, write_synthetic_dataset


@pytest.fixture(scope="session")
def syn_run(tmp_path_factory: pytest.TempPathFactory) -> Path:
    run = tmp_path_factory.mktemp("run")
    write_synthetic_dataset(run, n=400, d=12, n_classes=3, episode_len=50)
    write_standin_discovery(run, n_patches=20)
    return run


@pytest.fixture()
def fresh_run(syn_run: Path, tmp_path: Path) -> Path:
    """The synthetic run without any projection cache (a copy a test may write into)."""
    return Path(shutil.copytree(syn_run, tmp_path / "run", ignore=shutil.ignore_patterns("cache")))


@pytest.fixture(scope="session")
def bare_run(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A run with a dataset only (no discovery yet)."""
    run = tmp_path_factory.mktemp("bare")
    write_synthetic_dataset(run, n=200, d=8, n_classes=2)
    return run


def wait_for(pred: Callable[[], object], timeout: float = 30.0, what: str = "condition") -> None:
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout:
        if pred():
            return
        time.sleep(0.01)
    raise AssertionError(f"timed out waiting for {what}")


class WsClient:
    """A minimal viser client: connects, drains server messages, sends user events."""

    def __init__(self, url: str) -> None:
        self.ws = connect(url.replace("http", "ws"), subprotocols=[f"viser-v{viser.__version__}"],
                          max_size=None)
        self.n_received = 0
        self._t = threading.Thread(target=self._drain, daemon=True)
        self._t.start()
        # viser registers a client on its first camera message, as a browser sends on load
        self.camera((1.9, -1.9, 1.3), (1.0, 0.0, 0.0, 0.0), 1.0)

    def _drain(self) -> None:
        try:
            for _ in self.ws:
                self.n_received += 1
        except Exception:  # noqa: BLE001 - closed
            pass

    def send(self, msg: _messages.Message) -> None:
        self.ws.send(msgspec.msgpack.encode(msg.as_serializable_dict()))

    def click(self, origin, direction) -> None:
        self.send(_messages.ScenePointerMessage("click", tuple(map(float, origin)),
                                                tuple(map(float, direction)), ((0.5, 0.5),), None))

    def rect(self, smin, smax, modifier: str | None = "shift") -> None:
        self.send(_messages.ScenePointerMessage("rect-select", None, None, (tuple(smin), tuple(smax)),
                                                modifier))  # type: ignore[arg-type]

    def camera(self, position, wxyz, fov: float, width: int = 1280, height: int = 800,
               look_at=(0.0, 0.0, 0.0)) -> None:
        self.send(_messages.ViewerCameraMessage(tuple(wxyz), tuple(position), fov, 0.01, 100.0, height,
                                                width, tuple(map(float, look_at)), (0.0, 0.0, 1.0)))

    def set(self, handle, value) -> None:
        self.send(_messages.GuiUpdateMessage(handle._impl.uuid, {"value": value}))

    def close(self) -> None:
        self.ws.close()


@contextmanager
def serving(run: Path, **view: object) -> Iterator[tuple[App, WsClient, object]]:
    """Serve ``run`` (PCA, 5 patches, ``ViewConfig`` fields in ``view``) to one
    :class:`WsClient`; yields ``(app, client, its session)`` and stops both."""
    app = App(ViewConfig(run=run, port=0, **{"projection": "pca", "patches": 5, **view}))  # type: ignore[arg-type]
    client = WsClient(app.url)
    try:
        wait_for(lambda: len(app.sessions) == 1, what="the client session")
        yield app, client, next(iter(app.sessions.values()))
    finally:
        client.close()
        app.stop()


@pytest.fixture()
def served(syn_run: Path) -> Iterator[tuple[App, WsClient]]:
    with serving(syn_run) as (app, client, _):
        yield app, client
