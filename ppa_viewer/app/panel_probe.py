"""The page tells the server where the GUI panel is: the part of the canvas beside it.

viser reports a client's canvas in drawing-buffer pixels: CSS pixels times the device pixel
ratio, which is 2 on most laptop screens and which viser lowers while frames are slow. The
panel floats over the canvas at a fixed CSS width, and the user may drag it. So the camera
message cannot say how much of the canvas the panel covers. A wrong guess puts data under
the panel: at a ratio of 2 the guess leaves out a sixth of the canvas instead of a third.

:data:`PROBE_JS` runs in the page. Every quarter second it measures the panel (the
mantine ``Paper`` around :data:`PANEL_MARK`, an empty element the GUI adds) against the
canvas, in CSS pixels. When the free interval changes it sends it to a hidden text input,
as JSON ``{"u0": .., "u1": .., "drawn": ..}``: the widest stretch of canvas width the panel
leaves free, as shares of the width from the left, and whether the page has drawn the states
(their scene node exists and two animation frames have passed since: the server holds back
CPU-heavy work, such as the PW-Net's torch import, until then, see :func:`parse_drawn`). It uses the page's own ``window.__viserMutable``
(the canvas and viser's ``sendMessage``; a viser internal, hence the pin ``viser>=1.1.1,<1.2``
in pyproject.toml). Without it the page sends nothing, and the server
keeps :func:`ppa_viewer.app.camera.free_fraction`'s guess. No viser imports here.
"""

from __future__ import annotations

import json

PANEL_MARK = "ppa-panel-mark"
"""DOM id of the empty element the GUI adds to the panel (the probe finds the panel by it)."""

PANEL_MARK_HTML = f'<span id="{PANEL_MARK}"></span>'

PROBE_JS = """(() => {
  const uuid = %(uuid)s, flag = "__ppaPanelProbe";
  if (window[flag] === uuid) { return; }
  window[flag] = uuid;
  let last = null, drawn = false, waiting = false;
  const measure = () => {
    if (window[flag] !== uuid) { clearInterval(timer); return; }
    // viser internal, pinned <1.2 in pyproject.toml
    const m = window.__viserMutable, mark = document.getElementById(%(mark)s);
    if (!m || !m.canvas || !m.sendMessage || !mark) { return; }
    const c = m.canvas.getBoundingClientRect();
    if (c.width <= 0) { return; }
    const tree = window.__viserSceneTree;
    if (!drawn && !waiting && tree && Object.keys(tree.getState()).includes("/states")) {
      waiting = true;  // drawn once two frames have passed with the states in the scene
      requestAnimationFrame(() => requestAnimationFrame(() => { drawn = true; measure(); }));
    }
    const paper = mark.closest(".mantine-Paper-root") || mark.parentElement;
    const p = paper.getBoundingClientRect();
    let u0 = 0, u1 = 1;
    if (mark.offsetParent !== null && p.width > 0 && p.height > 0) {  // shown, not folded
      const a = Math.max(0, (p.left - c.left) / c.width), b = Math.min(1, (p.right - c.left) / c.width);
      if (b > a) { if (a >= 1 - b) { u1 = a; } else { u0 = b; } }  // the wider side
    }
    const r = (v) => Math.round(v * 1000) / 1000, now = {u0: r(u0), u1: r(u1), drawn: drawn};
    if (last && last.drawn === now.drawn && Math.abs(last.u0 - now.u0) < 0.002
        && Math.abs(last.u1 - now.u1) < 0.002) { return; }
    try {
      m.sendMessage({type: "GuiUpdateMessage", uuid: uuid, updates: {value: JSON.stringify(now)}});
      last = now;
    } catch (e) { /* not connected (yet): the next tick tries again */ }
  };
  const timer = setInterval(measure, 250);
  measure();
})();"""


def probe_js(uuid: str) -> str:
    """:data:`PROBE_JS` reporting to the text input ``uuid``."""
    return PROBE_JS % {"uuid": json.dumps(uuid), "mark": json.dumps(PANEL_MARK)}


def parse_free(text: str) -> tuple[float, float] | None:
    """The ``(u0, u1)`` a probe sent, or ``None`` for anything else (an empty or foreign value).

    The interval must lie in 0..1 and span at least a tenth of the canvas (a panel wider
    than that is not worth fitting beside: the whole canvas is used then).
    """
    try:
        d = json.loads(text)
        u0, u1 = float(d["u0"]), float(d["u1"])
    except (ValueError, TypeError, KeyError):
        return None
    if not (0.0 <= u0 < u1 <= 1.0):
        return None
    return (u0, u1) if u1 - u0 >= 0.1 else (0.0, 1.0)


def parse_drawn(text: str) -> bool:
    """Whether a probe's message says the page has drawn the states (``False`` for anything
    else: an empty or foreign value, or a page without the probe)."""
    try:
        return json.loads(text).get("drawn") is True
    except (ValueError, TypeError, AttributeError):
        return False
