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
import os
import threading
import time
from pathlib import Path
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
    StudyService,
    View,
    check_admin_token,
    ensure_admin_token,
)
from core.study.storage import Storage

OPTIONS = ("1", "2", "3", "4", "5")
_DEBUG = bool(os.environ.get("PPA_STUDY_DEBUG"))
_LINK_JS = """(() => { try {
  const p = new URLSearchParams(window.location.search).get("pid");
  const k = "viser-user:ppa_link_pid";
  if (p !== null) { localStorage.setItem(k, p); } else { localStorage.removeItem(k); }
} catch (e) {} })();"""
CONSENT_MD = """**Consent to take part**

You are invited to a study on how people judge a self-driving car in a simple racing
simulator. You will watch short clips of the car and rate whether you think it will drive
safely. It takes about 10 minutes. Taking part is voluntary; you may stop at any time by
closing this page. We store your ratings and their timing under a random participant id,
with no name or contact details. They are used for research only.

By clicking **I agree** you confirm that you are 18 or older and agree to take part."""
DEBRIEF_MD = """**Thank you — you have finished the study.**

In some of the situations you saw, the car drove on roads like those it was trained on; in
others, the road had red obstacles or unusual sharp bends it had never seen, and there it
often failed. We study whether explanations of the car's decisions help people tell these
apart. Your answers are saved; you may close this page.

Your participant id: `{pid}`"""


def _img(path: Path, mime: str, width: str = "100%") -> str:
    data = base64.b64encode(path.read_bytes()).decode()
    return (f'<img src="data:{mime};base64,{data}" style="width:{width};image-rendering:'
            'pixelated;border-radius:4px" />')


class ParticipantUI:
    """What one browser tab shows; rebuilt from the session's :class:`View`."""

    def __init__(self, app: StudyApp, client: viser.ClientHandle):
        self.app = app
        self.client = client
        self.session: Session | None = None
        self.modal: Any = None
        self.lock = asyncio.Lock()
        self.answer_md: dict[str, Any] = {}
        self.next_btn: Any = None
        self.error_md: Any = None

    # -- identification -----------------------------------------------------------------------
    def start(self) -> None:
        """Identify the participant (local storage, link) and show their page."""
        ls = self.client.local_storage
        try:
            pid = ls.get_item("ppa_pid", timeout=15)
            token = ls.get_item("ppa_token", timeout=15)
            self.client._websock_connection.queue_message(
                _messages.RunJavascriptMessage(source=_LINK_JS))
            link = ls.get_item("ppa_link_pid", timeout=15)
        except (RuntimeError, TimeoutError):
            return  # the browser left or cannot store anything
        def remember(new_pid: str, new_token: str) -> None:
            ls.set_item("ppa_pid", new_pid)
            ls.set_item("ppa_token", new_token)
            if ls.get_item("ppa_token", timeout=15) != new_token:  # a round trip: it is kept
                raise InvalidInput("this browser does not keep data for this page (is "
                                   "localStorage disabled?); the study cannot resume without it")

        try:
            self.session, token = self.app.service.connect(pid, token, link or None, remember)
        except InvalidInput as e:
            self._message("Cannot continue", str(e))
            return
        except (RuntimeError, TimeoutError):
            return  # the browser left while we were storing its credentials
        self.render(self.session.view())

    def _message(self, title: str, text: str) -> None:
        self._close()
        self.modal = self.client.gui.add_modal(title)
        with self.modal:
            self.client.gui.add_markdown(text)

    def _close(self) -> None:
        if self.modal is not None:
            self.modal.close()
            self.modal = None
        self.answer_md, self.next_btn, self.error_md = {}, None, None

    # -- pages -------------------------------------------------------------------------------
    def render(self, view: View) -> None:
        """Show ``view`` (a fresh modal per page)."""
        self._close()
        gui = self.client.gui
        if view.phase == "consent":
            self.modal = gui.add_modal("Welcome")
            with self.modal:
                gui.add_markdown(CONSENT_MD)
                gui.add_button("I agree", color="green").on_click(self._wrap(self._consent))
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
        if item.kind == "scenario":
            gui.add_markdown("Watch the car (red, at the bottom centre). The clip ends at the "
                             "moment you judge.")
            gui.add_html(_img(study.file(item.data["clip"]), "image/gif"))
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
                    f'{_img(study.file(p["image"]), "image/jpeg")}'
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
            gui.add_html(_img(study.file(item.data["image"]), "image/jpeg", "60%"))

    @staticmethod
    def _answer_text(value: int | None) -> str:
        if value is None:
            return "*Not answered yet.*"
        return f"Your answer: **{value}** ({LIKERT[value - 1]})"

    # -- events ------------------------------------------------------------------------------
    def _wrap(self, fn, *args):
        async def handler(event: viser.GuiEvent) -> None:
            if _DEBUG:
                print(f"[study] client {self.client.client_id} {fn.__name__}{args} "
                      f"value={getattr(event.target, 'value', None)!r}", flush=True)
            async with self.lock:  # in order, one at a time per tab
                await asyncio.to_thread(self._safely, fn, event, *args)

        return handler

    def _safely(self, fn, event, *args) -> None:
        try:
            fn(event, *args)
        except InvalidInput as e:
            if self.error_md is not None:
                self.error_md.content = f"<span style='color:#c92a2a'>⚠ {html.escape(str(e))}</span>"
            self.app.refused += 1
        except PPAError as e:  # storage trouble: tell the participant, keep the page
            if self.error_md is not None:
                self.error_md.content = f"Could not save: {html.escape(str(e))}. Please retry."

    def _consent(self, _event) -> None:
        assert self.session is not None
        self.render(self.session.consent())

    def _choose(self, event, item_id: str, question: str) -> None:
        assert self.session is not None
        view = self.session.choose(item_id, question, event.target.value)
        if view.item is None or view.item.id != item_id:
            self.render(view)
            return
        if question in self.answer_md:
            self.answer_md[question].content = self._answer_text(view.answers.get(question))
        if self.error_md is not None:
            self.error_md.content = ""
        if self.next_btn is not None:
            self.next_btn.disabled = not view.can_next

    def _next(self, _event, item_id: str) -> None:
        assert self.session is not None
        self.render(self.session.next(item_id))


class StudyApp:
    """The participants' server and the admin server of one study.

    Parameters
    ----------
    study, storage:
        The built study and its database.
    host, port, admin_port:
        Where to listen (``admin_port`` 0: no admin view).
    """

    def __init__(self, study: Study, storage: Storage, host: str = "127.0.0.1",
                 port: int = 8080, admin_port: int = 8081):
        self.service = StudyService(study, storage)
        self.refused = 0
        self.server = viser.ViserServer(host=host, port=port, label="Study", verbose=False)
        self._lock_down(self.server)
        self.uis: dict[int, ParticipantUI] = {}
        self.server.on_client_connect(self._on_connect)
        self.server.on_client_disconnect(lambda c: self.uis.pop(c.client_id, None))
        self.admin: viser.ViserServer | None = None
        self._admin_views: dict[int, Any] = {}
        if admin_port:
            self.admin = viser.ViserServer(host=host, port=admin_port, label="Study admin",
                                           verbose=False)
            self._lock_down(self.admin)
            self.admin.on_client_connect(self._on_admin)
            self.admin.on_client_disconnect(lambda c: self._admin_views.pop(c.client_id, None))
            threading.Thread(target=self._refresh_admin, daemon=True).start()

    @staticmethod
    def _lock_down(server: viser.ViserServer) -> None:
        server.gui.configure_theme(show_share_button=False, show_logo=False)
        server.gui.main_panel.minimize()
        server.scene.world_axes.visible = False
        server.scene.set_up_direction("+z")

        def refuse(*_a, **_k) -> None:
            return None

        server.request_share_url = refuse  # type: ignore[method-assign]

    def _on_connect(self, client: viser.ClientHandle) -> None:
        ui = ParticipantUI(self, client)
        self.uis[client.client_id] = ui
        ui.start()

    # -- admin -----------------------------------------------------------------------------------
    def _on_admin(self, client: viser.ClientHandle) -> None:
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


def serve(cfg: StudyServeConfig, block: bool = True) -> StudyApp:
    """``ppa study serve``: serve a study until interrupted."""
    import faulthandler
    import signal

    if hasattr(signal, "SIGUSR1"):  # `kill -USR1 PID` prints every thread's stack
        faulthandler.register(signal.SIGUSR1)
    study = Study(cfg.study)
    ensure_admin_token(study.root)
    storage = Storage(db_url(cfg.study, cfg.db), synchronous=cfg.synchronous)
    app = StudyApp(study, storage, cfg.host, cfg.port, cfg.admin_port)
    print(f"study: http://{cfg.host}:{cfg.port}/  (recruitment links: ?pid=ID)", flush=True)
    if cfg.admin_port:
        print(f"admin: http://{cfg.host}:{cfg.admin_port}/  (token in {cfg.study}/admin_token)",
              flush=True)
    print("ready", flush=True)
    if block:
        try:
            while True:
                time.sleep(3600)
        except KeyboardInterrupt:
            app.stop()
    return app
