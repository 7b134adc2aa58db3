"""The organiser's view (its own port, behind the study's admin token): live progress with
consent and finish times, durations, last activity, attention results and drop-outs; withdraw
or reset a participant; download the export; the preview links."""

from __future__ import annotations

import html
import io
import logging
import math
import tempfile
import threading
import time
import zipfile
from pathlib import Path
from typing import TYPE_CHECKING, Any

import viser

from core.errors import PPAError
from core.study.session import GROUPS, InvalidInput, check_admin_token
from ppa_viewer.study.participant import warn
from ppa_viewer.study.texts import study_js

if TYPE_CHECKING:
    from ppa_viewer.study.app import StudyApp

log = logging.getLogger("ppa.study.admin")
ERASE_CONFIRM = "Confirm: erase for good"
"""The admin view's second click of an erasure."""


class AdminLockout:
    """Wrong admin tokens, counted per websocket connection and per remote address.

    After ``tries`` wrong tokens in a row a key (a connection, an address: a reload is a new
    connection from the same address) is locked out for ``base_s``, doubled at each further
    lockout of that key up to ``max_s``. While locked, every token is refused, the right one
    too; a right token outside a lockout clears the connection's and the address's count.

    Parameters
    ----------
    tries:
        Wrong tokens allowed before a lockout.
    base_s, max_s:
        The first lockout, and the longest.
    clock:
        Monotonic seconds (tests may pass their own).
    """

    def __init__(self, tries: int = 5, base_s: float = 30.0, max_s: float = 3600.0,
                 clock: Any = time.monotonic):
        self.tries, self.base_s, self.max_s, self.clock = tries, base_s, max_s, clock
        self._lock = threading.Lock()
        self._wrong: dict[str, int] = {}
        self._strikes: dict[str, int] = {}
        self._until: dict[str, float] = {}

    def locked(self, keys: tuple[str, ...]) -> float:
        """Seconds the longest lockout among ``keys`` still lasts (0: none)."""
        now = self.clock()
        with self._lock:
            return max([0.0, *(self._until.get(k, 0.0) - now for k in keys)])

    def wrong(self, keys: tuple[str, ...]) -> float:
        """Count a wrong token for ``keys``; the lockout it starts in seconds (0: none)."""
        now = self.clock()
        longest = 0.0
        with self._lock:
            for k in keys:
                self._wrong[k] = self._wrong.get(k, 0) + 1
                if self._wrong[k] >= self.tries:
                    strikes = self._strikes.get(k, 0)
                    span = min(self.max_s, self.base_s * 2 ** min(strikes, 32))
                    self._strikes[k] = strikes + 1
                    self._wrong[k] = 0
                    self._until[k] = max(self._until.get(k, 0.0), now + span)
                    longest = max(longest, span)
        if longest:
            log.warning("admin view: %s locked out for %.0f s after %d wrong tokens",
                        " and ".join(keys), longest, self.tries)
        return longest

    def forget(self, key: str) -> None:
        """Drop everything about ``key`` (a closed connection: its id never comes back; its
        address keeps its own count and lockout)."""
        with self._lock:
            for d in (self._wrong, self._strikes, self._until):
                d.pop(key, None)

    def right(self, keys: tuple[str, ...]) -> None:
        """The right token: forget the wrong ones of ``keys`` (not their lockout history)."""
        with self._lock:
            for k in keys:
                self._wrong.pop(k, None)


def _t(ts: float | None, fmt: str = "%m-%d %H:%M") -> str:
    return time.strftime(fmt, time.localtime(ts)) if ts else "–"


def _dur(s: float | None) -> str:
    if s is None:
        return "–"
    return f"{int(s // 60)}:{int(s % 60):02d}"


def progress_html(app: StudyApp) -> str:
    """The summary and the per-participant table (newest 200), as HTML."""
    rows = app.service.progress()
    n = len(rows)
    by = {g: sum(r["group"] == g for r in rows) for g in GROUPS}
    state = {k: sum(r["status"] == k for r in rows)
             for k in ("active", "finished", "dropped out", "withdrawn", "excluded")}
    failed = sum(r["attention_passed"] is False for r in rows)
    durs = sorted(r["duration_s"] for r in rows if r["duration_s"] is not None)
    median = _dur(durs[len(durs) // 2]) if durs else "–"
    head = (f"<b>{n} participants</b> ({by['prototype']} prototype, {by['blackbox']} black-box): "
            f"{state['finished']} finished, {state['active']} active, {state['dropped out']} "
            f"dropped out, {state['withdrawn']} withdrawn, {state['excluded']} excluded, "
            f"{len(app.service.storage.erasures())} erased; {failed} failed the attention check; "
            f"median duration {median} — {time.strftime('%H:%M:%S')}")
    cols = ("participant", "group", "status", "answered", "consent", "finished", "duration",
            "last activity", "attention", "code")
    body = []
    for r in rows[-200:][::-1]:
        att = {True: "passed", False: "failed", None: "–"}[r["attention_passed"]]
        status = r["status"] + (" (access reset)" if r["reset"] else "")
        cells = (r["pid"], r["group"], status, f"{r['answered']}/{r['total']}",
                 _t(r["consented"]), _t(r["finished"]), _dur(r["duration_s"]),
                 _t(r["last_activity"], "%m-%d %H:%M:%S"), att, r["completion_code"] or "–")
        body.append("<tr>" + "".join(f'<td data-label="{k}">{html.escape(str(c))}</td>'
                                     for k, c in zip(cols, cells, strict=True)) + "</tr>")
    table = ('<table><tr class="ppa-head">' + "".join(f"<th>{c}</th>" for c in cols) + "</tr>"
             + "".join(body) + "</table>")
    return f'<div class="ppa-page">{head}</div><div class="ppa-admin">{table}</div>'


def export_zip(app: StudyApp) -> bytes:
    """``ppa study export``'s files, zipped (for the Download button)."""
    from core.study.export import export

    with tempfile.TemporaryDirectory() as tmp:
        export(app.service.study, app.service.storage, Path(tmp) / "responses")
        buf = io.BytesIO()
        with zipfile.ZipFile(buf, "w", zipfile.ZIP_DEFLATED) as z:
            for f in sorted(Path(tmp).iterdir()):
                z.write(f, f.name)
    return buf.getvalue()


def connection_key(client: viser.ClientHandle) -> str:
    """The lockout key of an admin tab's websocket connection."""
    return f"connection {client.client_id}"


class AdminUI:
    """One organiser's tab of the admin view."""

    def __init__(self, app: StudyApp, client: viser.ClientHandle):
        self.app = app
        self.client = client
        self.table: Any = None
        self.pending_erase: str | None = None
        """The participant of a first Erase click, awaiting the confirmation."""
        gui = client.gui
        from viser import _messages  # viser internal, pinned <1.2 in pyproject.toml

        # viser internal, pinned <1.2 in pyproject.toml
        client._websock_connection.queue_message(_messages.RunJavascriptMessage(
            source=study_js()))
        self.modal = gui.add_modal("Study admin")
        with self.modal:
            gui.add_html('<div class="ppa-page ppa-secret" data-autofocus tabindex="-1">Enter '
                         "the token from <code>STUDY/admin_token</code>.</div>")
            self.token = gui.add_text("Admin token", "")
            self.status = gui.add_markdown("")
            gui.add_button("Open").on_click(self._open)

    def _keys(self) -> tuple[str, ...]:
        """This tab's connection and its remote address (the lockout's keys)."""
        keys = [connection_key(self.client)]
        address = self.app.remote_address(self.app.admin, self.client)
        if address:
            keys.append(f"address {address}")
        return tuple(keys)

    def _open(self, _event: Any) -> None:
        lockout = self.app.admin_lockout
        keys = self._keys()
        left = lockout.locked(keys)
        if left > 0:
            self.status.content = warn(f"too many wrong tokens: try again in "
                                       f"{math.ceil(left)} s")
            self.app.refused += 1
            return
        try:
            check_admin_token(self.app.service.study.root, self.token.value)
        except InvalidInput as e:
            span = lockout.wrong(keys)
            self.status.content = warn(str(e) + (f"; too many wrong tokens: try again in "
                                                 f"{math.ceil(span)} s" if span else ""))
            self.app.refused += 1
            return
        lockout.right(keys)
        self.modal.close()
        gui = self.client.gui
        with gui.add_modal("Study progress (live)"):
            port = self.app.port
            gui.add_html(f'<div class="ppa-page" data-autofocus tabindex="-1">Preview (nothing '
                         f"stored): <code>:{port}/?preview=prototype&amp;admin=TOKEN</code>, "
                         f"<code>:{port}/?preview=blackbox&amp;admin=TOKEN</code> "
                         "(TOKEN: the admin token)</div>")
            self.table = gui.add_html(progress_html(self.app))
            gui.add_markdown("**A participant** (id from the table): *withdraw* stops them "
                             "(their answers stay, left out of the export unless "
                             "`--include-withdrawn`); *erase answers* deletes every answer of "
                             "theirs on their request (asks to confirm); *reset access* lets "
                             "the next browser that opens their link (`?pid=ID`) continue "
                             "where they left off.")
            self.pid = gui.add_text("Participant", "")
            gui.add_button("Withdraw", color="red").on_click(self._withdraw)
            gui.add_button("Reset access").on_click(self._reset)
            gui.add_button("Erase answers…", color="red").on_click(self._ask_erase)
            self.confirm = gui.add_button(ERASE_CONFIRM, color="red", visible=False)
            self.confirm.on_click(self._erase)
            self.message = gui.add_markdown("")
            gui.add_button("Download the export (.zip)", color="green").on_click(self._download)
        self.app.admin_views[self.client.client_id] = self

    def _act(self, what: str) -> None:
        pid = str(self.pid.value).strip()
        try:
            if what == "withdraw":
                self.app.service.withdraw(pid)
                done = f"`{pid}` is withdrawn."
            else:
                self.app.service.reset_access(pid)
                done = (f"Access of `{pid}` is reset: send them their link "
                        f"(`?pid={pid}`) to open in any browser.")
        except InvalidInput as e:
            self.message.content = warn(str(e))
            return
        except PPAError as e:
            self.message.content = warn(str(e))
            return
        self.message.content = done
        self.refresh()

    def _ask_erase(self, _event: Any) -> None:
        """Erase, step one: name the participant and what goes; the confirm button appears."""
        pid = str(self.pid.value).strip()
        if not pid or self.app.service.storage.participant(pid) is None:
            self.message.content = warn(f"no participant {pid[:80]!r}")
            return
        self.pending_erase = pid
        self.confirm.visible = True
        self.message.content = (f"**Erase `{pid}` for good?** Every answer, optional answer and "
                                "event of theirs is deleted (an audit row keeps the time of "
                                f"the erasure, no answer); this cannot be undone. Press "
                                f"**{ERASE_CONFIRM}** to go on.")

    def _erase(self, _event: Any) -> None:
        """Erase, step two (confirmed): the participant named in step one, if still named."""
        pid = str(self.pid.value).strip()
        pending, self.pending_erase = self.pending_erase, None
        self.confirm.visible = False
        if pid != pending:
            self.message.content = warn("the participant field changed since Erase: press "
                                        "Erase answers… again")
            return
        try:
            self.app.service.erase(pid)
        except PPAError as e:  # InvalidInput too
            self.message.content = warn(str(e))
            return
        self.message.content = f"`{pid}` is erased: none of their answers is stored any more."
        self.refresh()

    def _withdraw(self, _event: Any) -> None:
        self._act("withdraw")

    def _reset(self, _event: Any) -> None:
        self._act("reset")

    def _download(self, _event: Any) -> None:
        try:
            data = export_zip(self.app)
        except PPAError as e:
            self.message.content = warn(str(e))
            return
        name = f"{self.app.service.study.root.name}-export-{time.strftime('%Y%m%d-%H%M')}.zip"
        self.client.send_file_download(name, data, save_immediately=True)
        self.message.content = f"Downloaded `{name}`."

    def refresh(self) -> None:
        """Redraw the table."""
        if self.table is not None:
            self.table.content = progress_html(self.app)

