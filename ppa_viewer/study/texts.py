"""What the study's browser side runs (the texts participants read are in the study config:
:class:`core.study.config.ParticipantSpec`, its labels :data:`core.study.labels.LABELS`)."""

from __future__ import annotations

LINK_JS = """(() => { try {
  const q = new URLSearchParams(window.location.search);
  const keys = %s;
  for (const [name, key] of keys) {
    const k = "viser-user:" + key, v = q.get(name);
    if (v !== null) { localStorage.setItem(k, v); } else { localStorage.removeItem(k); }
  }
} catch (e) {} })();"""
"""Keeps the link's parameters (``[[name, key], ...]``) in localStorage for the server to read
(:func:`link_js`); a parameter the link lacks is removed."""
LINK_KEYS = {"sig": "ppa_link_sig", "preview": "ppa_link_preview", "admin": "ppa_link_admin"}
"""The link's own parameters (besides the ids): the signature, a preview and its admin token."""


def link_keys(params: dict[str, str]) -> list[tuple[str, str]]:
    """``(URL parameter, localStorage key)`` of the ids (``params``: id key -> parameter name,
    :meth:`core.study.config.ParticipantSpec.link_params`) and of :data:`LINK_KEYS`."""
    return [(name, f"ppa_link_{key}") for key, name in params.items()] + list(LINK_KEYS.items())


def link_js(params: dict[str, str]) -> str:
    """:data:`LINK_JS` for the study's id parameters."""
    import json

    return LINK_JS % json.dumps(link_keys(params))


VISIBILITY_JS = """(() => {
  const uuid = %s, flag = "__ppaVisibility";
  if (window[flag] === uuid) { return; }
  window[flag] = uuid;
  let n = 0;
  const send = () => {
    if (window[flag] !== uuid) { return; }
    // viser internal, pinned <1.2 in pyproject.toml
    const m = window.__viserMutable;
    n += 1;  // a new value each time: viser passes on changes only
    try {
      m.sendMessage({type: "GuiUpdateMessage", uuid: uuid,
                     updates: {value: document.visibilityState + ":" + n}});
    } catch (e) { /* not connected: a reconnect shows the page again anyway */ }
  };
  document.addEventListener("visibilitychange", send);
})();"""
"""Tells the server when the tab is hidden (another tab, a minimised window, a locked phone)
and shown again, through a hidden text input: ``"hidden:<n>"`` / ``"visible:<n>"``. The page's
active time stops while hidden (:func:`core.study.session.active_seconds`)."""


def visibility_js(uuid: str) -> str:
    """:data:`VISIBILITY_JS` reporting to the text input ``uuid``."""
    import json

    return VISIBILITY_JS % json.dumps(uuid)


#: The study's page: only the current page, no viewer furniture (control panel, scene,
#: notifications such as the software-WebGL warning), a page-sized dialog laid out for desktop
#: and phone, the chosen rating shown on its button, no button focused when a page opens, a
#: clip that replays on request, and the admin token typed as a password.
STUDY_CSS = """
#root { display: none !important; }
.mantine-Notifications-root { display: none !important; }
body { background: #f1f3f5 !important; }
.mantine-Modal-overlay { background: #f1f3f5 !important; backdrop-filter: none !important; }
.mantine-Modal-root { --modal-size: min(1040px, calc(100vw - 12px)) !important; }
.mantine-Modal-inner { padding: 6px !important; align-items: flex-start !important; }
.mantine-Modal-content { max-height: calc(100dvh - 12px) !important; margin-top: 0 !important; }
.mantine-Modal-header { min-height: 0 !important; padding: 10px 14px 2px !important; }
.mantine-Modal-title { font-weight: 600 !important; }
.mantine-Modal-body { padding: 0 6px 8px !important; }
.mantine-Modal-body div[style*="width: 7.25em"] { display: none !important; }
.mantine-Modal-body p { margin-top: 0.2em !important; margin-bottom: 0.35em !important; }
/* the page's blocks (viser pads each with --mantine-spacing-xs): closer, so a clip page with
   its instruction, the current-action tag and the wait note still fits the window */
.mantine-Modal-body > div > div > div[style*="padding-bottom"] { padding-bottom: 4px !important; }
.mantine-Modal-body .mantine-Button-root { min-height: 32px; font-size: 14px; }
.mantine-Modal-body button.ppa-sel { background: #1864ab !important; color: #fff !important; }
/* WCAG AA contrast (4.5:1 for text): Mantine's blue 6 on white is 3.56:1, its gray 6 3.32:1 */
.mantine-Modal-root, .ppa-offline {
  --mantine-primary-color-filled: #1864ab !important;
  --mantine-primary-color-filled-hover: #174a80 !important;
  --mantine-color-blue-outline: #1864ab !important;
  --mantine-color-blue-filled: #1864ab !important;
  --mantine-color-blue-filled-hover: #174a80 !important;
  --mantine-color-green-filled: #2b8a3e !important;
  --mantine-color-green-filled-hover: #237032 !important;
  --mantine-color-gray-filled: #495057 !important;
  --mantine-color-gray-filled-hover: #343a40 !important;
}
.ppa-offline { position: fixed; top: 0; left: 0; right: 0; z-index: 100000; padding: 10px 14px;
  background: #c92a2a; color: #fff; font: 600 15px/1.35 system-ui, sans-serif;
  text-align: center; }
[data-autofocus]:focus { outline: none; }
.ppa-page { font-size: 14px; line-height: 1.35; }
.ppa-row { display: flex; gap: 14px; align-items: flex-start; }
.ppa-clip { flex: 0 0 340px; text-align: center; }
.ppa-page > p { max-width: 82ch; }
.ppa-clip img, .ppa-pic img, .ppa-proto img { width: 100%; display: block;
  image-rendering: pixelated; border-radius: 4px; }
.ppa-cap { font-size: 12px; color: #495057; margin-top: 2px; }
.ppa-replay { font-size: 12px; padding: 1px 8px; margin-left: 4px; border: 1px solid #adb5bd;
  border-radius: 4px; background: #fff; cursor: pointer; }
.ppa-side { flex: 1; min-width: 0; }
.ppa-told { font-size: 15px; margin: 2px 0 6px; }
.ppa-agent { margin: 0 0 4px; }
/* the prototypes at a readable size: 2 x 2, each up to 236 px wide (was 4 in a row, 148 px) */
.ppa-protos { display: grid; grid-template-columns: repeat(2, minmax(0, 236px)); gap: 6px 12px;
  margin-top: 6px; }
.ppa-proto { position: relative; text-align: center; font-size: 13px; padding: 2px;
  border-radius: 5px; }
.ppa-act { display: block; }
.ppa-proto.ppa-now { outline: 3px solid #1864ab; font-weight: 700; }
.ppa-nowtag { position: absolute; top: 5px; left: 5px; padding: 1px 6px; border-radius: 3px;
  background: #1864ab; color: #fff; font-size: 12px; font-weight: 700; }
.ppa-pics { display: flex; gap: 14px; justify-content: center; }
.ppa-pic { flex: 0 1 290px; text-align: center; font-weight: 600; }
.ppa-scale { font-size: 12px; color: #495057; }
.ppa-admin table { border-collapse: collapse; font-size: 12px; }
.ppa-admin td, .ppa-admin th { border-bottom: 1px solid #dee2e6; padding: 2px 6px;
  text-align: left; white-space: nowrap; }
.ppa-admin { overflow-x: auto; max-height: 60vh; overflow-y: auto; }
@media (max-width: 640px) {
  .ppa-page { font-size: 13px; }
  /* the clip with what the car does and the agent's sentence beside it; the prototypes
     below, across the page, 2 x 2 */
  .ppa-row { display: grid; grid-template-columns: min(180px, 47vw) 1fr; gap: 2px 8px;
    align-items: start; }
  .ppa-side { display: contents; }
  .ppa-clip { grid-column: 1; grid-row: 1 / span 3; }
  .ppa-told, .ppa-agent { grid-column: 2; font-size: 13px; }
  .ppa-explain { grid-column: 1 / -1; }
  .ppa-cap { font-size: 11px; }
  .ppa-told { font-size: 14px; margin: 0 0 2px; }
  .ppa-protos { grid-template-columns: repeat(2, minmax(0, 156px)); justify-content: center;
    gap: 2px 8px; margin-top: 2px; }
  .ppa-proto { font-size: 12px; padding: 1px; }
  .ppa-nowtag { font-size: 11px; top: 3px; left: 3px; }
  .ppa-pics { gap: 8px; }
  /* the admin table as one card per participant: no sideways scrolling on a phone */
  .ppa-admin table, .ppa-admin tbody, .ppa-admin tr, .ppa-admin td { display: block; }
  .ppa-admin tr.ppa-head { display: none; }
  .ppa-admin tr { border-bottom: 1px solid #adb5bd; padding: 4px 0; }
  .ppa-admin td { border: none; padding: 0 4px; white-space: normal; }
  .ppa-admin td::before { content: attr(data-label) ": "; color: #868e96; }
}
"""

STUDY_JS = """(() => {
  if (window.__ppaStudy) { return; }
  window.__ppaStudy = true;
  const style = document.createElement("style");
  style.textContent = %s;
  document.head.appendChild(style);
  let replays = 0, lastModal = null;
  document.addEventListener("click", (ev) => {
    const b = ev.target.closest && ev.target.closest(".ppa-replay");
    if (!b) { return; }
    const img = b.closest(".ppa-clip").querySelector("img");
    replays += 1;  // another URL: the browser starts the (play-once) animation again
    img.src = img.src.replace(/^data:image\\/gif;(r=\\d+;)?/, "data:image/gif;r=" + replays + ";");
  });
  const labelOf = (el) => {  // the text of the viser label beside a control (hidden here)
    for (let a = el.parentElement; a && !a.classList.contains("mantine-Modal-body");
         a = a.parentElement) {
      const l = a.querySelector(':scope > div[style*="width: 7.25em"]');
      if (l) { return l.textContent.trim(); }
    }
    return "";
  };
  const tidy = () => {
    const modal = document.querySelector(".mantine-Modal-content");
    if (modal && modal !== lastModal) {  // a new page: focus its heading, not a button
      lastModal = modal;
      const focus = () => {
        const a = document.activeElement;
        if (!a || a === document.body || a.tagName === "BUTTON") {
          const h = modal.querySelector("[data-autofocus]") || modal;
          if (!h.hasAttribute("tabindex")) { h.setAttribute("tabindex", "-1"); }
          h.focus({preventScroll: true});
        }
      };
      setTimeout(focus, 0); setTimeout(focus, 120); setTimeout(focus, 400);
    }
    for (const b of document.querySelectorAll(".mantine-Modal-body button")) {
      const t = b.textContent.trim();
      if (!/^(\\u2713 )?[1-5]$/.test(t)) { continue; }  // rating buttons only
      const sel = t.startsWith("\\u2713");
      if (sel !== b.classList.contains("ppa-sel")) { b.classList.toggle("ppa-sel", sel); }
      b.setAttribute("aria-pressed", sel ? "true" : "false");
      const row = b.parentElement;  // one question's five buttons: a group named by it
      if (row && !row.hasAttribute("role")) {
        row.setAttribute("role", "group");
        const name = labelOf(row);
        if (name) { row.setAttribute("aria-label", name); }
      }
    }
    for (const i of document.querySelectorAll(".mantine-Modal-body input")) {
      // a dropdown, a text box: named by its (hidden) viser label, the question
      if (i.type !== "hidden" && !i.hasAttribute("aria-label")) {
        const name = labelOf(i);
        if (name) { i.setAttribute("aria-label", name); }
      }
    }
    for (const i of document.querySelectorAll(".mantine-Modal-body input:not([type])")) {
      // a typed answer stays far under the server's message cap (ppa_viewer.study.app)
      if (!i.hasAttribute("maxlength")) { i.setAttribute("maxlength", "__TEXT_MAX__"); }
      const box = i.closest(".mantine-Modal-body");
      if (box && box.querySelector(".ppa-secret") && i.type !== "password") {
        i.type = "password";
      }
    }
  };
  new MutationObserver(tidy).observe(document.body, {childList: true, subtree: true,
                                                     characterData: true});
  tidy();
  document.documentElement.lang = __LANG__;
  // viser dims a page whose connection dropped (opacity 0.5) and nothing more: say so
  const offline = () => {
    const dim = document.querySelector('.mantine-Modal-body div[style*="opacity: 0.5"]');
    let note = document.querySelector(".ppa-offline");
    if (dim && !note) {
      note = document.createElement("div");
      note.className = "ppa-offline";
      note.setAttribute("role", "alert");
      note.textContent = __OFFLINE__;
      document.body.appendChild(note);
    } else if (!dim && note) {
      note.remove();
    }
  };
  setInterval(offline, 400);
})();"""

def study_js(language: str = "en", connection_lost: str = "") -> str:
    """:data:`STUDY_JS` with the stylesheet filled in, the page's ``language`` and the notice
    shown while the connection is lost (default: :data:`core.study.labels.LABELS`'s)."""
    import json

    from core.study.labels import LABELS
    from core.study.session import TEXT_MAX

    return (STUDY_JS % json.dumps(STUDY_CSS)).replace("__TEXT_MAX__", str(TEXT_MAX)).replace(
        "__LANG__", json.dumps(language)).replace(
        "__OFFLINE__", json.dumps(connection_lost or LABELS["connection_lost"]))
