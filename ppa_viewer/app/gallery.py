"""Clickable gallery pictures: viser's GUI images take no clicks, so the gallery is HTML.

Each picture is an ``<img data-ppa-proto="k">`` inside a GUI HTML element. :data:`GALLERY_JS`
runs once in the page and listens for clicks on such pictures; a click sends ``"k:n"`` (the
prototype's position and a running count, so a second click on the same picture is a new
value) to a hidden text input with viser's own ``sendMessage`` (``window.__viserMutable``, a
viser internal, pinned ``<1.2`` in pyproject.toml, as :mod:`.panel_probe` uses it). The
server reads it with :func:`parse_pick`. No viser imports here.
"""

from __future__ import annotations

import base64
import html
import json

import cv2
import numpy as np

ATTR = "data-ppa-proto"

GALLERY_JS = """(() => {
  const uuid = %(uuid)s, flag = "__ppaGalleryPick";
  if (window[flag] === uuid) { return; }
  const first = window[flag] === undefined;
  window[flag] = uuid;
  let n = 0;
  if (!first) { return; }  // the listener is there: it reads the current uuid
  document.addEventListener("click", (e) => {
    const el = e.target && e.target.closest ? e.target.closest("[%(attr)s]") : null;
    const m = window.__viserMutable;
    if (!el || !m || !m.sendMessage) { return; }
    n += 1;
    m.sendMessage({type: "GuiUpdateMessage", uuid: window[flag],
                   updates: {value: el.getAttribute("%(attr)s") + ":" + n}});
  }, true);
})();"""


def gallery_js(uuid: str) -> str:
    """:data:`GALLERY_JS` reporting to the hidden text input ``uuid``."""
    return GALLERY_JS % {"uuid": json.dumps(uuid), "attr": ATTR}


def picture_html(img: np.ndarray, k: int, label: str, quality: int = 85) -> str:
    """A gallery entry: ``label`` above the clickable picture of prototype ``k`` (RGB uint8)."""
    ok, buf = cv2.imencode(".jpg", cv2.cvtColor(np.ascontiguousarray(img), cv2.COLOR_RGB2BGR),
                           [cv2.IMWRITE_JPEG_QUALITY, quality])
    if not ok:
        raise ValueError(f"cannot encode the frame of prototype {k} ({img.shape}) as JPEG")
    src = "data:image/jpeg;base64," + base64.b64encode(buf.tobytes()).decode()
    return (f'<div style="padding:0 0.6em 0.5em"><div style="font-size:0.85em">'
            f'{html.escape(label)}</div><img {ATTR}="{int(k)}" src="{src}" '
            f'title="select this prototype" alt="{html.escape(label)}" '
            f'style="max-width:100%;height:auto;display:block;cursor:pointer"></div>')


def parse_pick(text: str) -> int | None:
    """The prototype position of a ``"k:n"`` pick, or ``None`` for anything else."""
    head, _, count = str(text).partition(":")
    if not head.isdigit() or not count.isdigit():
        return None
    return int(head)
