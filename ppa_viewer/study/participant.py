"""One participant's browser tab: identification, the page shown, and what a click does.

Every page is a modal that the participant cannot dismiss; the page's script
(:func:`ppa_viewer.study.texts.study_js`) hides everything else. The viser layer only
draws (:mod:`ppa_viewer.study.pages`): every rule lives in :class:`core.study.session.Session`.

A participant is recognised by ``client.local_storage`` (id + secret resume token), so a
reload or a reconnect — even to a restarted server — resumes at the next unanswered page. A
recruitment link ``?pid=ID`` sets the id of a new participant; ``?preview=1`` (or
``?preview=prototype`` / ``?preview=blackbox``) walks through the study on a throwaway
in-memory database: nothing is stored, counted or balanced.
"""

from __future__ import annotations

import asyncio
import html
import os
import traceback
import uuid
from collections.abc import Callable
from typing import TYPE_CHECKING, Any

import viser
from viser import _messages  # viser internal, pinned <1.2 in pyproject.toml

from core.errors import PPAError
from core.study.session import GROUPS, InvalidInput, Session, View, check_admin_token
from ppa_viewer.study import pages, pages_qc
from ppa_viewer.study.playback import parse_report, playback_js
from ppa_viewer.study.texts import link_js, link_keys, study_js, visibility_js

if TYPE_CHECKING:
    from ppa_viewer.study.app import StudyApp

_DEBUG = bool(os.environ.get("PPA_STUDY_DEBUG"))
IDENTIFY_WAIT = 2.0
"""Seconds (on the event loop, no thread held) to wait for a browser's stored id before the
consent page is shown anyway; a later reply still resumes the participant."""
REPLY_WAIT = 30.0
"""Seconds after which a browser that never answered is no longer waited for."""
CONSENT_WAIT = 10.0
"""Seconds the consent click waits for the browser to answer (or to keep its credentials)."""
REDIRECT_DELAY = 4.0
"""Seconds the last page shows (the debrief, the code) before the browser goes on to the
panel's completion URL."""
TITLES = {"instructions": "title_instructions", "practice": "title_practice",
          "comprehension": "title_comprehension"}
"""The title label of the pages titled by their kind (the others: ``title_page``)."""


def warn(text: str) -> str:
    """An error line on a page."""
    return f"<span style='color:#c92a2a'>⚠ {html.escape(text)}</span>"


def _retrieve(fut: asyncio.Future) -> None:
    if not fut.cancelled():
        fut.exception()


class ParticipantUI:
    """What one browser tab shows; rebuilt from the session's :class:`View`.

    Nothing here blocks a worker thread on the browser: the browser's stored credentials
    are requested on the event loop; a browser that never answers sees the consent page,
    and is never a participant (rows are created at consent).
    """

    def __init__(self, app: StudyApp, client: viser.ClientHandle):
        self.app = app
        self.client = client
        self.gui = client.gui
        self.session: Session | None = None
        self.modal: Any = None
        self.lock = asyncio.Lock()
        self.answer_md: dict[str, Any] = {}
        self.groups: dict[str, Any] = {}
        self.inputs: dict[str, Any] = {}
        self.next_btn: Any = None
        self.error_md: Any = None
        self.wait_md: Any = None
        """The note that the ratings open once the clip has played (clip pages)."""
        self.page = 0
        """Incremented with every page drawn: events of a replaced page are ignored."""
        self.phase = ""
        self.waiting = False
        """True while the "Please wait" page (storage unavailable) is shown."""
        self.identity: tuple[str | None, str | None, str | None] | None = None
        self.link: dict[str, str | None] = {}
        """The link's parameters by key (``pid``, ``study``, ``session``, ``sig``, ...)."""
        self.identified = asyncio.Event()
        self.task: asyncio.Task | None = None
        self.link_pid: str | None = None
        self.preview: str | None = None
        """``None``, or the preview's group ('' for balanced)."""

    @property
    def service(self):
        """The study service this tab uses (the preview's in-memory one for a preview)."""
        return self.app.preview_service if self.preview is not None else self.app.service

    # -- the browser's storage, without blocking ----------------------------------------------
    def _ls_request(self, key: str) -> asyncio.Future:
        """Ask the browser for a localStorage value; the future holds the reply."""
        fut: asyncio.Future = asyncio.get_running_loop().create_future()
        request_uuid = uuid.uuid4().hex
        conn = self.client._websock_connection  # viser internal, pinned <1.2 in pyproject.toml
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
        conn = self.client._websock_connection  # viser internal, pinned <1.2 in pyproject.toml
        flow = self.app.service.study.flow
        conn.queue_message(_messages.RunJavascriptMessage(source=study_js(
            flow.language, flow.label("connection_lost"))))
        params = self.app.service.study.flow.link_params()
        conn.queue_message(_messages.RunJavascriptMessage(source=link_js(params)))  # before reads
        # the tab hidden and shown again: the page's active time stops meanwhile
        self._gui_visibility = self.gui.add_text("visibility", "", visible=False)
        self._gui_visibility.on_update(self._on_visibility)
        conn.queue_message(_messages.RunJavascriptMessage(
            source=visibility_js(self._gui_visibility._impl.uuid)))  # _impl: viser internal, pinned <1.2 in pyproject.toml
        # the clip's play-through and replays (ppa_viewer.study.playback)
        self._gui_playback = self.gui.add_text("playback", "", visible=False)
        self._gui_playback.on_update(self._on_playback)
        conn.queue_message(_messages.RunJavascriptMessage(
            source=playback_js(self._gui_playback._impl.uuid)))  # _impl: viser internal
        keys = [key for _, key in link_keys(params)]
        replies = asyncio.gather(*(self._ls_request(k) for k in ("ppa_pid", "ppa_token", *keys)))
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
                pid, token, *values = replies.result()
            except RuntimeError:  # the browser blocks localStorage
                return
            self.link = {k.removeprefix("ppa_link_"): v for k, v in zip(keys, values)}
            link, preview = self.link.get("pid"), self.link.get("preview")
            self.link_pid = link or None
            if preview is not None:
                if not self._admin_ok(self.link.get("admin")):
                    async with self.lock:
                        await asyncio.to_thread(self._message, self._label("title_preview"),
                                                self._label("preview_refused"))
                    return
                self.preview = preview if preview in GROUPS else ""
                pid = token = None  # a preview never resumes (nor touches) a participant
            self.identity = (pid, token, link or None)
            async with self.lock:
                await asyncio.to_thread(self._safely, self._identify)
        finally:
            if not replies.done():
                replies.cancel()
            self.identified.set()

    def redirect(self, url: str) -> None:
        """Send the browser to the panel's completion URL after :data:`REDIRECT_DELAY` (the
        last page's link stays, for a browser that blocks it)."""
        import json

        conn = self.client._websock_connection  # viser internal, pinned <1.2 in pyproject.toml
        conn.queue_message(_messages.RunJavascriptMessage(
            source=f"setTimeout(() => window.location.assign({json.dumps(url)}), "
                   f"{int(REDIRECT_DELAY * 1000)});"))
        self.client.flush()

    def _admin_ok(self, token: str | None) -> bool:
        """``token`` is the study's admin token (a preview needs it: ``&admin=``)."""
        try:
            check_admin_token(self.app.service.study.root, token)
        except (InvalidInput, OSError):
            return False
        return True

    def _identify(self, _event: Any = None) -> None:
        assert self.identity is not None
        try:
            self.session, _ = self.service.connect(
                *self.identity, sig=self.link.get("sig"),
                panel={k: self.link.get(k) for k in ("study", "session")})
        except InvalidInput as e:
            self._message(self._label("title_error"), str(e))
            return
        if self.preview:
            self.session.group_choice = self.preview
        view = self.session.resumed()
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
        self.modal = self.gui.add_modal(title)
        with self.modal:
            self.gui.add_html(pages.heading(pages.render_md(text)))
            if retry:
                self.gui.add_button(self._label("retry")).on_click(self.wrap(self._retry))

    def _close(self) -> None:
        self.page += 1
        self.waiting = False  # the "Please wait" page is (no longer) shown
        if self.modal is not None:
            self.modal.close()
            self.modal = None
        self.answer_md, self.groups, self.inputs = {}, {}, {}
        self.next_btn, self.error_md, self.wait_md = None, None, None

    def _label(self, key: str, **values: Any) -> str:
        """The study config's page string ``key`` (:meth:`ParticipantSpec.label`)."""
        return self.app.service.study.flow.label(key, **values)

    def _title(self, view: View) -> str:
        item = view.item
        if view.phase == "consent":
            title = self._label("title_consent")
        elif view.phase == "done":
            title = self._label("title_debrief")
        elif item is not None and item.kind in TITLES:
            title = self._label(TITLES[item.kind])
        else:
            title = self._label("title_page", number=view.number, count=view.count)
        return title + (self._label("preview_suffix") if self.preview is not None else "")

    # -- pages -------------------------------------------------------------------------------
    def render(self, view: View) -> None:
        """Show ``view`` (a fresh modal per page)."""
        self._close()
        self.phase = view.phase
        flow = self.app.service.study.flow
        if view.phase == "withdrawn":
            self._message(flow.label("title_withdrawn"),
                          flow.withdrawn_text.format(contact=flow.contact))
            return
        if view.phase == "erased":
            self._message("Withdrawn", flow.erased_text.format(contact=flow.contact))
            return
        if view.phase == "excluded":
            self._message("Thank you", flow.excluded_text.format(contact=flow.contact))
            return
        self.modal = self.gui.add_modal(self._title(view))
        with self.modal:
            if self.preview is not None:
                self.gui.add_markdown(flow.label("preview_note"))
            if view.phase == "consent":
                page = self.page

                async def agree(event: viser.GuiEvent) -> None:
                    await self._agree(event, page)

                pages.consent(self, agree, self.wrap(self.decline))
            elif view.phase == "done":
                pages.done(self, view)
            else:
                assert view.item is not None
                kind = view.item.kind
                if kind == "instructions":
                    pages.instructions(self, view)
                elif kind == "comprehension":
                    pages_qc.comprehension(self, view)
                elif kind == "questions":
                    pages.questions(self, view)
                else:
                    pages.rated(self, view)

    # -- events ------------------------------------------------------------------------------
    def wrap(self, fn: Callable[..., None], *args: Any) -> Callable[[viser.GuiEvent], Any]:
        """A callback for a control of the current page: in order, one at a time, and
        ignored once the page is replaced."""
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
                self.error_md.content = warn(str(e))
            else:
                self._message(self._label("title_error"), str(e))
        except PPAError as e:  # storage trouble: nothing was stored, say so, keep the page
            print(f"[study] client {self.client.client_id}: {e}", flush=True)
            self._unavailable()
        except Exception:  # a bug: logged, and the participant can still retry
            traceback.print_exc()
            self._unavailable()

    def _unavailable(self) -> None:
        if self.error_md is not None:
            self.error_md.content = warn(self._label("unavailable"))
        elif self.phase == "message" and self.waiting:
            return  # already saying so: keep that page (and its Retry button) as it is
        else:
            self._message(self._label("title_wait"), self._label("unavailable"), retry=True)
            self.waiting = True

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
                        self.error_md.content = warn(self._label("no_storage"))
                else:  # storage failed while identifying: say so (the retry is a click away)
                    await asyncio.to_thread(self._safely, self._identify)
                return
            if s.preview:
                s.stored = True  # a preview keeps nothing in the browser
            elif s.participant is None and not s.stored:  # the browser keeps them first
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
                        self.error_md.content = warn(self._label("no_storage"))
                    return
                s.stored = True
            await asyncio.to_thread(self._safely, self._consent)

    def _consent(self) -> None:
        assert self.session is not None
        self.render(self.session.consent())

    def decline(self, _event: viser.GuiEvent) -> None:
        """I do not agree: a thank-you page; nothing is stored."""
        flow = self.app.service.study.flow
        text = flow.decline.format(contact=flow.contact)
        if flow.decline_url:
            url = html.escape(flow.decline_url, quote=True)
            text += f"\n\n[{flow.label('return_to_panel')}]({url})"
        self._message(flow.label("title_declined"), text)
        self.phase = "declined"

    def choose(self, event: viser.GuiEvent, item_id: str, question: str) -> None:
        """A rating button: store the draft, mark the chosen button, gate Next."""
        assert self.session is not None
        raw = pages.rating_value(event.target.value)
        if raw == "":  # the reset below (no option chosen), not a click
            return
        try:
            view = self.session.choose(item_id, question, raw)
        except Exception:
            event.target.value = ""  # refused or not stored: the same choice must click again
            raise
        if view.item is None or view.item.id != item_id:
            self.render(view)
            return
        value = view.answers.get(question)
        if question in self.answer_md:
            self.answer_md[question].content = pages.question_text(
                self.app.service.study.flow, question, value)
        if question in self.groups:
            self.groups[question].options = pages.options(value)
        if self.error_md is not None:
            self.error_md.content = ""
        if self.next_btn is not None:
            self.next_btn.disabled = not view.can_next

    def next(self, _event: viser.GuiEvent, item_id: str) -> None:
        """Next (Start, Submit): submit the page, show the next one."""
        assert self.session is not None
        extra = {q: h.value for q, h in self.inputs.items()
                 if h.value != self.app.service.study.flow.label("choose_answer")} or None
        self.render(self.session.next(item_id, extra))

    async def _on_playback(self, _event: viser.GuiEvent) -> None:
        """The page reports its clip played to its end (the ratings open) or replayed."""
        report = parse_report(self._gui_playback.value)
        if report is None:
            self.app.refused += 1
            return
        async with self.lock:  # in order with the page's own events
            await asyncio.to_thread(self._safely, self.playback, *report)

    def playback(self, what: str, item_id: str) -> None:
        """Log a play-through (and open the ratings) or a replay of the current page's clip."""
        s = self.session
        if s is None or self.phase != "item":
            return  # a report of a page no longer shown
        try:
            view = s.played(item_id) if what == "played" else s.replayed(item_id)
        except InvalidInput:  # another page's (replaced meanwhile), or sooner than the clip
            self.app.refused += 1
            return
        if view.item is None or view.item.id != item_id:
            return
        if view.played and self.wait_md is not None and self.modal is not None:
            # viser 1.1.1's handle of a button group made disabled reads `disabled` False, so
            # assigning False sends nothing: a new row of buttons in each old one's place
            with self.modal:
                for q, row in list(self.groups.items()):
                    order = row.order
                    row.remove()
                    pages.rating_group(self, view.item, q, view.answers.get(q), order=order)
            if self.wait_md.content == self.app.service.study.flow.label("wait_clip"):
                self.wait_md.content = ""  # (an error shown meanwhile stays)
            self.wait_md = None

    def ask_erase(self, _event: viser.GuiEvent) -> None:
        """The debrief's Withdraw: the confirmation page (nothing is deleted yet)."""
        pages_qc.withdraw_confirm(self)

    def erase(self, _event: viser.GuiEvent) -> None:
        """Confirmed: delete every answer of the participant, show that it was done."""
        assert self.session is not None
        self.render(self.session.erase())

    def back_to_debrief(self, _event: viser.GuiEvent) -> None:
        """Not confirmed: the debrief again."""
        assert self.session is not None
        self.render(self.session.view())

    async def _on_visibility(self, _event: viser.GuiEvent) -> None:
        """The tab was hidden (``left``: active time stops) or shown again (``shown``)."""
        state = str(self._gui_visibility.value).split(":", 1)[0]
        if state not in ("hidden", "visible"):
            return
        async with self.lock:  # in order with the page's own events
            await asyncio.to_thread(self.left if state == "hidden" else self.shown_again)

    def shown_again(self) -> None:
        """The hidden tab is shown again: the current page's active time starts again."""
        self._best_effort("resumed")

    def left(self) -> None:
        """The tab went away: the page's active time stops."""
        self._best_effort("left")

    def _best_effort(self, method: str) -> None:
        """Log a time mark of :class:`Session` (``left``, ``resumed``); a failure is not the
        participant's problem (the mark only sharpens response times)."""
        if self.session is not None and self.session.participant is not None:
            try:
                getattr(self.session, method)()
            except PPAError:
                pass
