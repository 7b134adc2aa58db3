"""The study in the browser: viser in study mode (the participants' server and the admin's).

Participants (:mod:`ppa_viewer.study.participant`) see one page at a time, drawn by
:mod:`ppa_viewer.study.pages`, and nothing of the viewer — no explorer, no scene controls,
no share button (share requests are refused on the server). The admin view
(:mod:`ppa_viewer.study.admin`) runs on its own port, behind the study's admin token.
"""

from __future__ import annotations

import asyncio
import base64
import contextlib
import html
import ipaddress
import os
import sys
import threading
import time
from collections.abc import Callable
from typing import Any

import viser
from viser import _messages  # viser internal, pinned <1.2 in pyproject.toml

from core.errors import PPAError
from core.study.config import StudyServeConfig, db_url
from core.study.session import (
    Study,
    StudyFileError,
    StudyService,
    ensure_admin_token,
)
from core.study.storage import Storage
from ppa_viewer.study.admin import AdminLockout, AdminUI, connection_key, progress_html
from ppa_viewer.study.participant import ParticipantUI

__all__ = ["MAX_MESSAGE", "MAX_QUEUE", "StudyApp", "bind_warning", "serve"]

MAX_MESSAGE = 64 * 1024
"""Bytes of one browser → server websocket message at most (viser's own limit is 50 MiB).

The pages send GUI updates (a click, a choice, a typed answer of at most
:data:`core.study.session.TEXT_MAX` characters, so at most ~8 KiB), camera and pointer
messages and localStorage answers (~300 bytes): measured in ``tests/study/test_study_limits.py``.
A longer message closes its connection (code 1009) before it is buffered whole."""
MAX_QUEUE = 8
"""Incoming frames buffered per connection (so at most ``MAX_QUEUE * MAX_MESSAGE`` bytes)."""

_SERVE_LOCK = threading.Lock()


@contextlib.contextmanager
def _capped_websockets(max_size: int, max_queue: int):
    """Make the ``websockets`` servers created meanwhile take ``max_size`` and ``max_queue``.

    viser internal, pinned <1.2 in pyproject.toml: ``viser.infra._infra.WebsockServer``
    calls ``websockets.asyncio.server.serve(..., max_size=50 MiB)`` from its background
    thread before :meth:`ViserServer.__init__` returns; viser has no option for it. A
    viser that no longer goes through that call is refused (the cap would be silently lost).
    """
    import websockets.asyncio.server as ws_server

    real = ws_server.serve
    used = []

    def serve(*args: Any, **kw: Any) -> Any:
        kw["max_size"], kw["max_queue"] = max_size, max_queue
        used.append(True)
        return real(*args, **kw)

    with _SERVE_LOCK:
        ws_server.serve = serve  # type: ignore[misc,assignment]
        try:
            yield
        finally:
            ws_server.serve = real  # type: ignore[misc]
    if not used:
        raise RuntimeError("viser no longer creates its websocket server with "
                           "websockets.asyncio.server.serve: the study's message cap "
                           "(ppa_viewer.study.app.MAX_MESSAGE) cannot be applied")


def capped_server(host: str, port: int, label: str) -> viser.ViserServer:
    """A :class:`viser.ViserServer` whose websocket takes :data:`MAX_MESSAGE` at most."""
    with _capped_websockets(MAX_MESSAGE, MAX_QUEUE):
        return viser.ViserServer(host=host, port=port, label=label, verbose=False)


def play_once(gif: bytes) -> bytes:
    """``gif`` without its looping block (NETSCAPE2.0): browsers play it once and stop on
    the last frame, the moment the participant judges (studies built before looped)."""
    tag = b"\x21\xff\x0bNETSCAPE2.0\x03\x01"
    at = gif.find(tag)
    if at < 0 or gif[at + len(tag) + 2:at + len(tag) + 3] != b"\x00":
        return gif
    return gif[:at] + gif[at + len(tag) + 3:]


def _guard_gui_updates(client: viser.ClientHandle, refused: Callable[[], None]) -> None:
    """Drop GUI updates that viser's frontend never sends (anything but ``{"value": scalar}``).

    viser applies every property of a ``GuiUpdateMessage`` to its state and asserts unknown
    ones (a traceback per forged message); a participant's browser only ever sends values.
    """
    # viser internal, pinned <1.2 in pyproject.toml: _websock_connection, _incoming_handlers
    conn = client._websock_connection
    handlers = conn._incoming_handlers.get(_messages.GuiUpdateMessage, [])
    for i, cb in enumerate(handlers):
        if getattr(cb, "__self__", None) is not client.gui:
            continue

        async def guarded(client_id: int, message: _messages.GuiUpdateMessage,
                          _cb: Any = cb) -> None:
            updates = message.updates
            if not isinstance(updates, dict) or set(updates) != {"value"} \
                    or not isinstance(updates["value"], (str, bool, int, float)):
                refused()
                return
            await _cb(client_id, message)

        handlers[i] = guarded


class StudyApp:
    """The participants' server and the admin server of one study.

    Parameters
    ----------
    study, storage:
        The built study and its database.
    host, port, admin_port:
        Where to listen (``admin_port`` 0: no admin view). A busy port is replaced by the
        next free one: :attr:`port` and :attr:`admin_port` are the ports served.
    admin_lockout_s:
        The first lockout of an admin tab / address after 5 wrong tokens (doubled at each
        further one, at most an hour); see :class:`ppa_viewer.study.admin.AdminLockout`.
    """

    MIME = {".gif": "image/gif", ".jpg": "image/jpeg", ".jpeg": "image/jpeg",
            ".png": "image/png", ".webp": "image/webp"}

    def __init__(self, study: Study, storage: Storage, host: str = "127.0.0.1",
                 port: int = 8080, admin_port: int = 8081, admin_lockout_s: float = 30.0):
        self.service = StudyService(study, storage)
        self.preview_service = StudyService.for_preview(study)
        """Previews (``?preview=1``): a throwaway in-memory database."""
        self.refused = 0
        self._media = self._load_media(study)
        self.admin_lockout = AdminLockout(base_s=admin_lockout_s)
        self.server = capped_server(host, port, "Study")
        self.port: int = self.server.get_port()
        self._lock_down(self.server)
        self.uis: dict[int, ParticipantUI] = {}
        self.server.on_client_connect(self._on_connect)
        self.server.on_client_disconnect(self._on_disconnect)
        self.admin: viser.ViserServer | None = None
        self.admin_port: int = 0
        self.admin_views: dict[int, AdminUI] = {}
        if admin_port:
            self.admin = capped_server(host, admin_port, "Study admin")
            self.admin_port = self.admin.get_port()
            self._lock_down(self.admin)
            self.admin.on_client_connect(self._on_admin)
            self.admin.on_client_disconnect(self._on_admin_left)
            threading.Thread(target=self._refresh_admin, daemon=True).start()

    @staticmethod
    def _load_media(study: Study) -> dict[str, str]:
        """Every clip and image, base64-encoded once at start (no disk reads per page)."""
        media = {}
        for rel in study.media():
            path = study.file(rel)
            try:
                data = path.read_bytes()
                if rel.lower().endswith(".gif"):
                    data = play_once(data)
                media[rel] = base64.b64encode(data).decode()
            except OSError as e:
                raise StudyFileError(f"study file {path} cannot be read: {e.strerror}") from e
        return media

    def image_html(self, rel: str, width: str = "100%", alt: str = "") -> str:
        """An ``<img>`` of the study file ``rel`` (a clip or a prototype image) with its
        alternative text ``alt`` (the study config's labels)."""
        mime = self.MIME.get(os.path.splitext(rel)[1].lower(), "image/gif")
        return (f'<img src="data:{mime};base64,{self._media[rel]}" '
                f'alt="{html.escape(alt, quote=True)}" style="width:{width};'
                'image-rendering:pixelated;border-radius:4px" />')

    @staticmethod
    def remote_address(server: viser.ViserServer | None, client: viser.ClientHandle) -> str:
        """The peer address of ``client``'s websocket ('' when unknown). Behind a reverse
        proxy, it is the proxy's."""
        try:  # viser internal, pinned <1.2 in pyproject.toml: _websock_server._live_connections
            conn = server._websock_server._live_connections[client.client_id]  # type: ignore
            return str(conn.remote_address[0])
        except (AttributeError, KeyError, IndexError, TypeError):
            return ""

    def _refuse(self) -> None:
        self.refused += 1

    @staticmethod
    def _lock_down(server: viser.ViserServer) -> None:
        server.gui.configure_theme(show_share_button=False, show_logo=False)
        server.gui.main_panel.minimize()
        server.scene.world_axes.visible = False
        server.scene.set_up_direction("+z")

        def refuse(*_a, **_k) -> None:
            return None

        server.request_share_url = refuse  # type: ignore[method-assign]

    async def _on_connect(self, client: viser.ClientHandle) -> None:
        # on the event loop, returning at once: no worker thread waits on a browser
        ui = ParticipantUI(self, client)
        self.uis[client.client_id] = ui
        _guard_gui_updates(client, self._refuse)
        ui.task = asyncio.get_running_loop().create_task(ui.start())

    async def _on_disconnect(self, client: viser.ClientHandle) -> None:
        ui = self.uis.pop(client.client_id, None)
        if ui is not None:
            if ui.task is not None:
                ui.task.cancel()
            await asyncio.to_thread(ui.left)

    # -- admin -----------------------------------------------------------------------------------
    def _on_admin(self, client: viser.ClientHandle) -> None:
        _guard_gui_updates(client, self._refuse)
        AdminUI(self, client)

    def _on_admin_left(self, client: viser.ClientHandle) -> None:
        self.admin_views.pop(client.client_id, None)
        self.admin_lockout.forget(connection_key(client))

    def progress_markdown(self) -> str:
        """Live progress as the admin view shows it (HTML; admin only)."""
        return progress_html(self)

    def _refresh_admin(self) -> None:
        while True:
            time.sleep(2.0)
            for view in list(self.admin_views.values()):
                try:
                    view.refresh()
                except PPAError:
                    continue

    def stop(self) -> None:
        """Stop both servers."""
        self.server.stop()
        if self.admin is not None:
            self.admin.stop()


def bind_warning(host: str) -> str | None:
    """A warning when ``host`` is reachable from other machines (``None`` for loopback)."""
    name = host.strip("[]")
    if name == "localhost":
        return None
    try:
        if ipaddress.ip_address(name).is_loopback:
            return None
    except ValueError:
        pass  # a host name: it may resolve to anything
    return (f"warning: --host {host} serves beyond this machine without TLS: the admin token "
            "and the participants' resume tokens cross the network in cleartext. Bind "
            "127.0.0.1 and put a TLS reverse proxy in front of both ports (README, 'User study').")


def serve(cfg: StudyServeConfig, block: bool = True) -> StudyApp:
    """``ppa study serve``: serve a study until interrupted.

    Everything is checked before a port opens: the study's files (every clip and image
    exists inside STUDY), the admin token, and a writable database. The URLs printed are
    the ones served (viser moves to the next port when one is busy).
    """
    import faulthandler
    import signal

    study = Study(cfg.study)
    ensure_admin_token(study.root)
    storage = Storage(db_url(cfg.study, cfg.db), synchronous=cfg.synchronous, writable=True)
    app = StudyApp(study, storage, cfg.host, cfg.port, cfg.admin_port, cfg.admin_lockout)
    if hasattr(signal, "SIGUSR1"):  # `kill -USR1 PID` prints every thread's stack
        try:
            faulthandler.register(signal.SIGUSR1)
        except (OSError, ValueError):  # stderr is no file (captured, in tests)
            pass
    warning = bind_warning(cfg.host)
    if warning:
        print(warning, file=sys.stderr, flush=True)
    if app.port != cfg.port:
        print(f"warning: port {cfg.port} is in use; participants are served on {app.port} "
              "(recruitment links must use it)", file=sys.stderr, flush=True)
    if cfg.admin_port and app.admin_port != cfg.admin_port:
        print(f"warning: admin port {cfg.admin_port} is in use; the admin view is on "
              f"{app.admin_port}", file=sys.stderr, flush=True)
    print(f"study: http://{cfg.host}:{app.port}/  (recruitment links: ?pid=ID)", flush=True)
    if cfg.admin_port:
        print(f"admin: http://{cfg.host}:{app.admin_port}/  (token in {cfg.study}/admin_token)",
              flush=True)
    print("ready", flush=True)
    if block:
        try:
            while True:
                time.sleep(3600)
        except KeyboardInterrupt:
            app.stop()
    return app
