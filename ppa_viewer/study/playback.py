"""The clip's play-through and replays, reported by the page to the server.

A clip page's rating buttons are drawn disabled (when the study asks for it:
``[participants] require_play``); the page's script (:data:`PLAYBACK_JS`) reports
``played:<page>:<n>`` once the clip has played for its length (the GIF's frame delays:
:func:`core.study.clips.gif_seconds`) and ``replay:<page>:<n>`` at each Replay, through a hidden
text input. The server logs both (:meth:`core.study.session.Session.played`, ``replayed``),
refuses a "played" report sooner than the clip's length, and only then enables the buttons.
"""

from __future__ import annotations

import html
import json

from core.study.labels import LABELS

PLAYBACK_JS = """(() => {
  const uuid = %s, flag = "__ppaPlayback";
  if (window[flag] === uuid) { return; }
  window[flag] = uuid;
  let n = 0, timer = null, last = null;
  const send = (what, page) => {
    if (window[flag] !== uuid) { return; }
    n += 1;  // a new value each time: viser passes on changes only
    try {  // viser internal, pinned <1.2 in pyproject.toml
      window.__viserMutable.sendMessage({type: "GuiUpdateMessage", uuid: uuid,
                                         updates: {value: what + ":" + page + ":" + n}});
    } catch (e) { /* not connected: the page is drawn again on reconnect */ }
  };
  const arm = (clip) => {  // the clip (re)starts now: played once its length has passed
    clearTimeout(timer);
    const ms = 1000 * parseFloat(clip.dataset.seconds || "0");
    timer = setTimeout(() => { if (clip.isConnected) { send("played", clip.dataset.page); } },
                       ms);
  };
  const start = (clip) => {
    const img = clip.querySelector("img");
    const ready = img && img.decode ? img.decode().catch(() => null) : Promise.resolve();
    ready.then(() => arm(clip));
  };
  const look = () => {
    const clip = document.querySelector(".mantine-Modal-body .ppa-clip[data-page]");
    if (clip && clip !== last) { last = clip; start(clip); }
  };
  document.addEventListener("click", (ev) => {
    const b = ev.target.closest && ev.target.closest(".ppa-replay");
    const clip = b && b.closest(".ppa-clip");
    if (!clip || !clip.dataset.page) { return; }
    send("replay", clip.dataset.page);
    arm(clip);
  });
  new MutationObserver(look).observe(document.body, {childList: true, subtree: true});
  look();
})();"""
"""Reports a clip page's play-through and replays to the hidden text input ``uuid``."""

WAIT_NOTE = LABELS["wait_clip"]
"""The note above a clip's closed ratings (the study's ``wait_clip`` label; this, its English default)."""
"""Shown above the ratings of a clip page until its clip has played."""


def playback_js(uuid: str) -> str:
    """:data:`PLAYBACK_JS` reporting to the text input ``uuid``."""
    return PLAYBACK_JS % json.dumps(uuid)


def mark_clip(page_html: str, item_id: str, seconds: float) -> str:
    """``page_html`` with its clip marked for :data:`PLAYBACK_JS`: the page's id and the
    clip's length in seconds."""
    attrs = (f' data-page="{html.escape(item_id, quote=True)}" '
             f'data-seconds="{seconds:.3f}"')
    return page_html.replace('<div class="ppa-clip">', f'<div class="ppa-clip"{attrs}>', 1)


def parse_report(value: str) -> tuple[str, str] | None:
    """``(what, page)`` of a report ``what:page:n`` (``what``: played or replay); ``None``
    for anything else."""
    parts = str(value).split(":")
    if len(parts) != 3 or parts[0] not in ("played", "replay") or not parts[2].isdigit():
        return None
    return parts[0], parts[1]
