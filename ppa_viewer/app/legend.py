"""Legends beside the scene: every marker drawn, and the colour bar of a continuous colouring.

:func:`marker_legend_html` names every kind of marker the client's scene holds now (read
from its scene-node names: ``/selection/point`` is the clicked state, ``/live/trail`` the live
agent's path, and so on, see :mod:`ppa_viewer.app.scene`); :func:`colour_bar_html` replaces
the class legend while the states are coloured by a value. Pure HTML, no viser.
"""

from __future__ import annotations

import html

from ppa_viewer.app.colouring import VIRIDIS, Colouring
from ppa_viewer.app.scene import (
    BOX_RGB,
    CURRENT_RGB,
    LIVE_RGB,
    NEAREST_RGB,
    SELECTED_RGB,
)

CLASS_COLOUR = None  # a marker drawn in its prototype's class colour

# kind -> (swatch shape, colour or CLASS_COLOUR, text); shapes: dot, ring, line, arrow, square, disc
MARKERS: dict[str, tuple[str, tuple[int, int, int] | None, str]] = {
    "selected": ("dot", SELECTED_RGB, "clicked state"),
    "nearest": ("ring", NEAREST_RGB, "its nearest prototype"),
    "box": ("dot", BOX_RGB, "box selection"),
    "trajectory": ("line", (150, 150, 150), "its episode (bold: ±15 steps)"),
    "current": ("ring", CURRENT_RGB, "step shown"),
    "prototype": ("dot", CLASS_COLOUR, "prototype (click it)"),
    "frame": ("square", CLASS_COLOUR, "prototype's frame"),
    "leader": ("line", CLASS_COLOUR, "line from a frame to its prototype"),
    "theta_q": ("dot", (90, 90, 90), "learned proxy θ_q"),
    "theta_m": ("dot", (150, 150, 150), "momentum twin θ_m"),
    "arrows": ("arrow", (90, 90, 90), "proxy arrows θ_q → θ_m → prototype"),
    "patches": ("disc", CLASS_COLOUR, "local patch (PCA plane)"),
    "live": ("line", LIVE_RGB, "live agent and its trail"),
    "curated": ("ring", CLASS_COLOUR, "state marked as a curated prototype (Curate tab)"),
}

_LEAF = {"point": "selected", "outline": "selected", "nearest": "nearest", "box": "box",
         "line": "trajectory", "window": "trajectory", "current": "current", "marker": "prototype",
         "frame": "frame", "leader": "leader", "theta_q": "theta_q", "theta_m": "theta_m", "arrows": "arrows",
         "agent": "live", "trail": "live"}


def marker_kind(node: str) -> str | None:
    """The :data:`MARKERS` kind of a scene node name; ``None`` for the states themselves and
    for group nodes (``/prototypes/3``); ``"?"`` for a node no legend entry describes."""
    parts = node.strip("/").split("/")
    if parts[0] in ("", "states") or len(parts) == 1:
        return None
    if parts[0] == "patches":
        return "patches"
    if parts[0] == "curation":
        return "curated" if len(parts) > 2 else None
    if parts[0] == "prototypes" and len(parts) == 2:
        return None  # the group node of one prototype
    return _LEAF.get(parts[-1], "?")


def drawn_kinds(nodes: list[str]) -> list[str]:
    """The marker kinds among ``nodes``, in :data:`MARKERS` order (unknown ones dropped)."""
    kinds = {marker_kind(n) for n in nodes}
    return [k for k in MARKERS if k in kinds]


def _swatch(shape: str, rgb: tuple[int, int, int] | None) -> str:
    col = "linear-gradient(90deg,#1f77b4,#ff7f0e,#2ca02c)" if rgb is None else "rgb({},{},{})".format(*rgb)
    base = "display:inline-block;vertical-align:middle;"
    if shape == "dot":
        return f'<span style="{base}width:10px;height:10px;border-radius:5px;background:{col};' \
               'box-shadow:0 0 0 1px #555"></span>'
    if shape == "ring":
        c = col if rgb is not None else "#888"
        return f'<span style="{base}width:8px;height:8px;border-radius:5px;border:2px solid {c};' \
               'box-shadow:0 0 0 1px #555"></span>'
    if shape == "line":
        return f'<span style="{base}width:16px;height:3px;background:{col}"></span>'
    if shape == "arrow":
        return f'<span style="{base}color:{col};font-weight:bold">→</span>'
    if shape == "square":
        return f'<span style="{base}width:10px;height:8px;border:2px solid #1f77b4;background:#eee">' \
               '</span>'
    return f'<span style="{base}width:14px;height:9px;border-radius:7px;background:{col};opacity:0.45">' \
           '</span>'  # disc


def marker_legend_html(nodes: list[str]) -> str:
    """One wrapping line with a swatch and a name for every kind of marker in ``nodes``."""
    items = [f'<span style="display:inline-block;margin:1px 9px 1px 0;white-space:nowrap">'
             f'{_swatch(shape, rgb)} {html.escape(text, quote=False)}</span>'
             for shape, rgb, text in (MARKERS[k] for k in drawn_kinds(nodes))]
    if not items:
        return ""
    return ('<div style="font-size:0.76em;line-height:1.35;padding:0 0.7em;color:#444">'
            + "".join(items) + "</div>")


def _fmt(v: float) -> str:
    return f"{v:.3g}" if abs(v) < 1e4 else f"{v:.3e}"


def colour_bar_html(c: Colouring) -> str:
    """The colouring's legend: its categories, or a viridis bar from ``lo`` to ``hi``."""
    title = f'<div style="margin-bottom:2px"><b>colour:</b> {html.escape(c.title, quote=False)}</div>'
    if c.categories:
        body = "".join(f'<span style="display:inline-block;margin:1px 8px 1px 0;white-space:nowrap">'
                       f'{_swatch("dot", rgb)} {html.escape(text, quote=False)}</span>' for rgb, text in c.categories)
    elif c.hi == c.lo:  # one value everywhere: a bar from it to itself says nothing
        body = f"<div>every state: {_fmt(c.lo)}</div>"
    else:
        stops = ",".join("rgb({},{},{})".format(*(int(v) for v in rgb)) for rgb in VIRIDIS)
        body = (f'<div style="display:flex;align-items:center;gap:6px"><span>{_fmt(c.lo)}</span>'
                f'<span style="flex:1;height:10px;border-radius:3px;background:linear-gradient(90deg,'
                f'{stops})"></span><span>{_fmt(c.hi)}</span></div>')
    return ('<div style="font-size:0.82em;line-height:1.3;padding:0 0.7em">' + title + body + "</div>")
