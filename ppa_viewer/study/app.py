"""The study in the browser: viser in study mode.

Every page is a modal that the participant cannot dismiss (consent, each situation, the
attention check, the prototype ratings, the debrief); nothing else is on the page — no
explorer, no scene controls, no share button (share requests are refused on the server).
The viser layer only draws: every rule (current page only, ratings 1–5, Next gated, nothing
stored twice) lives in :class:`core.study.session.Session`.

A participant is recognised by ``client.local_storage`` (id + secret resume token), so a
reload or a reconnect — even to a restarted server — resumes at the next unanswered page. A
recruitment link ``?pid=ID`` sets the id of a new participant. The admin view runs on its
own port and shows live progress only after the study's admin token is entered.
"""

from __future__ import annotations

import asyncio
import base64
import html
import ipaddress
import os
import sys
import threading
import time
import traceback
import uuid
from collections.abc import Callable
from typing import Any

import viser
from viser import _messages

from core.errors import PPAError
from core.study.config import StudyServeConfig, db_url
from core.study.session import (
    LIKERT,
    QUESTIONS,
    InvalidInput,
    Item,
    Session,
    Study,
    StudyFileError,
    StudyService,
    View,
    check_admin_token,
    ensure_admin_token,
)
from core.study.storage import Storage
from ppa_viewer.study.texts import CONSENT_MD, DEBRIEF_MD, LINK_JS, NO_STORAGE, UNAVAILABLE

OPTIONS = ("1", "2", "3", "4", "5")
_DEBUG = bool(os.environ.get("PPA_STUDY_DEBUG"))
IDENTIFY_WAIT = 2.0
"""Seconds (on the event loop, no thread held) to wait for a browser's stored id before the
consent page is shown anyway; a later reply still resumes the participant."""
REPLY_WAIT = 30.0
"""Seconds after which a browser that never answered is no longer waited for."""
CONSENT_WAIT = 10.0
"""Seconds the consent click waits for the browser to answer (or to keep its credentials)."""


def _warn(text: str) -> str:
    return f"<span style='color:#c92a2a'>⚠ {html.escape(text)}</span>"


def _retrieve(fut: asyncio.Future) -> None:
    if not fut.cancelled():
        fut.exception()


def _guard_gui_updates(client: viser.ClientHandle, refused: Callable[[], None]) -> None:
    """Drop GUI updates that viser's frontend never sends (anything but ``{"value": scalar}``).

    viser applies every property of a ``GuiUpdateMessage`` to its state and asserts unknown
    ones (a traceback per forged message); a participant's browser only ever sends values.
    """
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


class ParticipantUI:
    """What one browser tab shows; rebuilt from the session's :class:`View`.

    Nothing here blocks a worker thread on the browser: the browser's stored credentials
    are requested on the event loop; a browser that never answers sees the consent page,
    and is never a participant (rows are created at consent).
    """

    def __init__(self, app: StudyApp, client: viser.ClientHandle):
        self.app = app
        self.client = client
        self.session: Session | None = None
        self.modal: Any = None
        self.lock = asyncio.Lock()
        self.answer_md: dict[str, Any] = {}
        self.next_btn: Any = None
        self.error_md: Any = None
        self.page = 0
        """Incremented with every page drawn: events of a replaced page are ignored."""
        self.phase = ""
        self.identity: tuple[str | None, str | None, str | None] | None = None
        self.identified = asyncio.Event()
        self.task: asyncio.Task | None = None

    # -- the browser's storage, without blocking ----------------------------------------------
    def _ls_request(self, key: str) -> asyncio.Future:
        """Ask the browser for a localStorage value; the future holds the reply."""
        fut: asyncio.Future = asyncio.get_running_loop().create_future()
        request_uuid = uuid.uuid4().hex
        conn = self.client._websock_connection
        msg_cls = _messages.LocalStorageGetItemResponseMessage

        def got(_client_id: int, message: Any) -> None:
            if message.request_uuid != request_uuid or fut.done():
                return
            if message.error is not None:
                fut.set_exception(RuntimeError(f"localStorage: {message.error}"))
            else:
                fut.set_result(message.value)

        def forget(_f: asyncio.Future) -> None:
            try:
                conn.unregister_handler(msg_cls, got)
            except (ValueError, AssertionError):
                pass

        conn.register_handler(msg_cls, got)
        fut.add_done_callback(forget)
        conn.queue_message(_messages.LocalStorageGetItemRequestMessage(
            key=key, request_uuid=request_uuid))
        self.client.flush()
        return fut

    # -- identification -----------------------------------------------------------------------
    async def start(self) -> None:
        """Identify the participant (local storage, link) and show their page."""
        self.client._websock_connection.queue_message(
            _messages.RunJavascriptMessage(source=LINK_JS))  # runs before the reads below
        replies = asyncio.gather(*(self._ls_request(k)
                                   for k in ("ppa_pid", "ppa_token", "ppa_link_pid")))
        replies.add_done_callback(_retrieve)  # a browser that left: no "never retrieved" log
        try:
            done, _ = await asyncio.wait({replies}, timeout=IDENTIFY_WAIT)
            if not done:  # a slow (or silent) browser: consent now, resume if it answers
                async with self.lock:
                    await asyncio.to_thread(self._safely, self._show_consent)
                done, _ = await asyncio.wait({replies}, timeout=REPLY_WAIT)
            if not done:
                replies.cancel()
                return
            try:
                pid, token, link = replies.result()
            except RuntimeError:  # the browser blocks localStorage
                return
            self.identity = (pid, token, link or None)
            async with self.lock:
                await asyncio.to_thread(self._safely, self._identify)
        finally:
            if not replies.done():
                replies.cancel()
            self.identified.set()

    def _identify(self, _event: Any = None) -> None:
        assert self.identity is not None
        try:
            self.session, _ = self.app.service.connect(*self.identity)
        except InvalidInput as e:
            self._message("Cannot continue", str(e))
            return
        view = self.session.view()
        if view.phase != "consent" or self.phase != "consent":
            self.render(view)

    def _show_consent(self) -> None:
        if self.phase != "consent":
            self.render(View("consent", ""))

    def _retry(self, _event: Any = None) -> None:
        if self.session is not None:
            self.render(self.session.view())
        elif self.identity is not None:
            self._identify()
        else:
            self._show_consent()

    def _message(self, title: str, text: str, retry: bool = False) -> None:
        self._close()
        self.phase = "message"
        self.modal = self.client.gui.add_modal(title)
        with self.modal:
            self.client.gui.add_markdown(text)
            if retry:
                self.client.gui.add_button("Retry").on_click(self._wrap(self._retry))

    def _close(self) -> None:
        self.page += 1
        if self.modal is not None:
            self.modal.close()
            self.modal = None
        self.answer_md, self.next_btn, self.error_md = {}, None, None

    # -- pages -------------------------------------------------------------------------------
    def render(self, view: View) -> None:
        """Show ``view`` (a fresh modal per page)."""
        self._close()
        self.phase = view.phase
        gui = self.client.gui
        if view.phase == "consent":
            self.modal = gui.add_modal("Welcome")
            with self.modal:
                gui.add_markdown(CONSENT_MD)
                page = self.page

                async def agree(event: viser.GuiEvent) -> None:
                    await self._agree(event, page)

                gui.add_button("I agree", color="green").on_click(agree)
                self.error_md = gui.add_markdown("")
            return
        if view.phase == "done":
            assert self.session is not None
            self.modal = gui.add_modal("Debrief")
            with self.modal:
                gui.add_markdown(DEBRIEF_MD.format(pid=self.session.pid))
            return
        item = view.item
        assert item is not None
        self.modal = gui.add_modal(f"Page {view.position + 1} of {view.total}")
        with self.modal:
            self._item_body(item, view)
            for q in item.questions:
                gui.add_markdown(f"**{QUESTIONS[q]}**  \n1 = {LIKERT[0]} … 5 = {LIKERT[4]}")
                group = gui.add_button_group("Rating", OPTIONS)
                group.value = ""  # no option preselected: the first click always registers
                group.on_click(self._wrap(self._choose, item.id, q))
                self.answer_md[q] = gui.add_markdown(self._answer_text(view.answers.get(q)))
            self.error_md = gui.add_markdown("")
            self.next_btn = gui.add_button("Next", disabled=not view.can_next)
            self.next_btn.on_click(self._wrap(self._next, item.id))

    def _item_body(self, item: Item, view: View) -> None:
        gui = self.client.gui
        study = self.app.service.study
        img = self.app.image_html
        if item.kind == "scenario":
            gui.add_markdown("Watch the car (red, at the bottom centre). The clip ends at the "
                             "moment you judge.")
            gui.add_html(img(item.data["clip"]))
            if view.group == "prototype":
                action = item.data.get("action_name", "")
                lead = (f"Here it is about to **{html.escape(action)}**. " if action else "")
                gui.add_markdown(f"**How the car decides.** {lead}It compares what it sees with "
                                 "these typical situations it learned, one per action"
                                 + (" (its current action is outlined):" if action else ":"))
                cells = "".join(
                    '<div style="text-align:center;font-size:12px;flex:1;padding:2px;'
                    + ("outline:3px solid #1c7ed6;border-radius:4px" if p["class_name"] == action
                       else "") + '">'
                    f'{img(p["image"])}'
                    f'<br/>{html.escape(p["class_name"])}</div>' for p in study.prototypes)
                gui.add_html(f'<div style="display:flex;gap:6px">{cells}</div>')
            else:
                gui.add_markdown(f"*{study.blackbox_text}*")
        elif item.kind == "attention":
            gui.add_markdown("**Attention check.** To show that you read the questions, please "
                             f"choose **{item.data['value']}** for both questions below.")
        else:
            gui.add_markdown("**Prototype.** The car learned this typical situation for the "
                             f"action **{html.escape(item.data['class_name'])}**.")
            gui.add_html(img(item.data["image"], "60%"))

    @staticmethod
    def _answer_text(value: int | None) -> str:
        if value is None:
            return "*Not answered yet.*"
        return f"Your answer: **{value}** ({LIKERT[value - 1]})"

    # -- events ------------------------------------------------------------------------------
    def _wrap(self, fn: Callable[..., None], *args: Any) -> Callable[[viser.GuiEvent], Any]:
        page = self.page

        async def handler(event: viser.GuiEvent) -> None:
            if _DEBUG:
                print(f"[study] client {self.client.client_id} {fn.__name__}{args} "
                      f"value={getattr(event.target, 'value', None)!r}", flush=True)
            async with self.lock:  # in order, one at a time per tab
                if page != self.page:
                    return  # a click on a page already replaced (a double click on Next)
                await asyncio.to_thread(self._safely, fn, event, *args)

        return handler

    def _safely(self, fn: Callable[..., None], *args: Any) -> None:
        """Run ``fn``; every failure ends on the page as a message, never a blank page."""
        try:
            fn(*args)
        except InvalidInput as e:
            self.app.refused += 1
            if self.error_md is not None:
                self.error_md.content = _warn(str(e))
            else:
                self._message("Cannot continue", str(e))
        except PPAError as e:  # storage trouble: nothing was stored, say so, keep the page
            print(f"[study] client {self.client.client_id}: {e}", flush=True)
            self._unavailable()
        except Exception:  # a bug: logged, and the participant can still retry
            traceback.print_exc()
            self._unavailable()

    def _unavailable(self) -> None:
        if self.error_md is not None:
            self.error_md.content = _warn(UNAVAILABLE)
        else:
            self._message("Please wait", UNAVAILABLE, retry=True)

    async def _agree(self, _event: viser.GuiEvent, page: int) -> None:
        """The consent click: wait (on the loop) for the browser, keep its credentials, store."""
        try:
            await asyncio.wait_for(self.identified.wait(), CONSENT_WAIT)
        except asyncio.TimeoutError:
            pass
        async with self.lock:
            if page != self.page:
                return
            s = self.session
            if s is None:
                if self.identity is None:  # the browser never answered: it keeps nothing
                    self.app.refused += 1
                    if self.error_md is not None:
                        self.error_md.content = _warn(NO_STORAGE)
                else:  # storage failed while identifying: say so (the retry is a click away)
                    await asyncio.to_thread(self._safely, self._identify)
                return
            if s.participant is None and not s.stored:  # the browser keeps them first
                ls = self.client.local_storage
                ls.set_item("ppa_pid", s.pid)
                ls.set_item("ppa_token", s.token)
                try:
                    kept = await asyncio.wait_for(self._ls_request("ppa_token"), CONSENT_WAIT)
                except (asyncio.TimeoutError, RuntimeError):
                    kept = None
                if kept != s.token:
                    self.app.refused += 1
                    if self.error_md is not None:
                        self.error_md.content = _warn(NO_STORAGE)
                    return
                s.stored = True
            await asyncio.to_thread(self._safely, self._consent)

    def _consent(self) -> None:
        assert self.session is not None
        self.render(self.session.consent())

    def _choose(self, event: viser.GuiEvent, item_id: str, question: str) -> None:
        assert self.session is not None
        if event.target.value == "":  # the reset below (no option chosen), not a click
            return
        try:
            view = self.session.choose(item_id, question, event.target.value)
        except Exception:
            event.target.value = ""  # refused or not stored: the same choice must click again
            raise
        if view.item is None or view.item.id != item_id:
            self.render(view)
            return
        if question in self.answer_md:
            self.answer_md[question].content = self._answer_text(view.answers.get(question))
        if self.error_md is not None:
            self.error_md.content = ""
        if self.next_btn is not None:
            self.next_btn.disabled = not view.can_next

    def _next(self, _event: viser.GuiEvent, item_id: str) -> None:
        assert self.session is not None
        self.render(self.session.next(item_id))


class StudyApp:
    """The participants' server and the admin server of one study.

    Parameters
    ----------
    study, storage:
        The built study and its database.
    host, port, admin_port:
        Where to listen (``admin_port`` 0: no admin view). A busy port is replaced by the
        next free one: :attr:`port` and :attr:`admin_port` are the ports served.
    """

    MIME = {".gif": "image/gif", ".jpg": "image/jpeg", ".jpeg": "image/jpeg",
            ".png": "image/png", ".webp": "image/webp"}

    def __init__(self, study: Study, storage: Storage, host: str = "127.0.0.1",
                 port: int = 8080, admin_port: int = 8081):
        self.service = StudyService(study, storage)
        self.refused = 0
        self._media = self._load_media(study)
        self.server = viser.ViserServer(host=host, port=port, label="Study", verbose=False)
        self.port: int = self.server.get_port()
        self._lock_down(self.server)
        self.uis: dict[int, ParticipantUI] = {}
        self.server.on_client_connect(self._on_connect)
        self.server.on_client_disconnect(self._on_disconnect)
        self.admin: viser.ViserServer | None = None
        self.admin_port: int = 0
        self._admin_views: dict[int, Any] = {}
        if admin_port:
            self.admin = viser.ViserServer(host=host, port=admin_port, label="Study admin",
                                           verbose=False)
            self.admin_port = self.admin.get_port()
            self._lock_down(self.admin)
            self.admin.on_client_connect(self._on_admin)
            self.admin.on_client_disconnect(lambda c: self._admin_views.pop(c.client_id, None))
            threading.Thread(target=self._refresh_admin, daemon=True).start()

    @staticmethod
    def _load_media(study: Study) -> dict[str, str]:
        """Every clip and image, base64-encoded once at start (no disk reads per page)."""
        media = {}
        for rel in study.media():
            path = study.file(rel)
            try:
                media[rel] = base64.b64encode(path.read_bytes()).decode()
            except OSError as e:
                raise StudyFileError(f"study file {path} cannot be read: {e.strerror}") from e
        return media

    def image_html(self, rel: str, width: str = "100%") -> str:
        """An ``<img>`` of the study file ``rel`` (a clip or a prototype image)."""
        mime = self.MIME.get(os.path.splitext(rel)[1].lower(), "image/gif")
        return (f'<img src="data:{mime};base64,{self._media[rel]}" style="width:{width};'
                'image-rendering:pixelated;border-radius:4px" />')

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
        if ui is not None and ui.task is not None:
            ui.task.cancel()

    # -- admin -----------------------------------------------------------------------------------
    def _on_admin(self, client: viser.ClientHandle) -> None:
        _guard_gui_updates(client, self._refuse)
        gui = client.gui
        modal = gui.add_modal("Study admin")
        with modal:
            token = gui.add_text("Admin token", "")
            status = gui.add_markdown("Enter the token from `STUDY/admin_token`.")
            button = gui.add_button("Open")

        @button.on_click
        def _(_e) -> None:
            try:
                check_admin_token(self.service.study.root, token.value)
            except InvalidInput as e:
                status.content = f"<span style='color:#c92a2a'>⚠ {html.escape(str(e))}</span>"
                self.refused += 1
                return
            modal.close()
            with gui.add_modal("Study progress (live)"):
                self._admin_views[client.client_id] = gui.add_markdown(self.progress_markdown())

    def progress_markdown(self) -> str:
        """Live progress as a markdown table (admin only)."""
        rows = self.service.progress()
        groups = {g: sum(r["group"] == g for r in rows) for g in ("prototype", "blackbox")}
        done = sum(r["finished"] is not None for r in rows)
        lines = [f"**{len(rows)} participants** ({groups['prototype']} prototype, "
                 f"{groups['blackbox']} black-box), {done} finished — "
                 f"{time.strftime('%H:%M:%S')}", "",
                 "| participant | group | answered | started |", "|---|---|---|---|"]
        for r in rows[-200:]:
            lines.append(f"| `{r['pid']}` | {r['group']} | {r['answered']}/{r['total']} | "
                         f"{time.strftime('%H:%M', time.localtime(r['created']))} |")
        return "\n".join(lines)

    def _refresh_admin(self) -> None:
        while True:
            time.sleep(2.0)
            if not self._admin_views:
                continue
            try:
                text = self.progress_markdown()
            except PPAError:
                continue
            for md in list(self._admin_views.values()):
                md.content = text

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
    app = StudyApp(study, storage, cfg.host, cfg.port, cfg.admin_port)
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
