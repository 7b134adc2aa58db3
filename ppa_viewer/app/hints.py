"""What the panel says beside the data: legend, placeholders, notes on prototype sets.

Small pure helpers for :mod:`ppa_viewer.app.ui` (no viser imports): the compact class legend
shown at the top of the panel, placeholder frames (before the first click, while a state's
frame and explanation are fetched), and the note on prototype sets that share states.
"""

from __future__ import annotations

import cv2
import numpy as np

from ppa_viewer.app.data import PrototypeSet

LABEL_MAX = 16  # GUI labels longer than this wrap in viser's label column (large panel)


def legend_html(names: list[str], palette: np.ndarray, greyed: set[int]) -> str:
    """One line of coloured dots and class names; greyed-out classes are faded.

    Parameters
    ----------
    names : class names.
    palette : [C, 3] uint8 class colours.
    greyed : classes drawn in grey.
    """
    items = []
    for c, name in enumerate(names):
        r, g, b = (int(v) for v in palette[c])
        style = "opacity:0.35;" if c in greyed else ""
        items.append(f'<span style="display:inline-block;margin:1px 8px 1px 0;white-space:nowrap;'
                     f'{style}"><span style="display:inline-block;width:11px;height:11px;'
                     f'border-radius:6px;background:rgb({r},{g},{b});vertical-align:middle">'
                     f'</span> {name}</span>')
    return '<div style="font-size:0.82em;line-height:1.3;padding:0 0.7em">' + "".join(items) + "</div>"


def placeholder_frame(lines: tuple[str, ...], size: int = 96) -> np.ndarray:
    """A light frame with centred grey text: what the frame slot shows while it has no frame.

    Parameters
    ----------
    lines : one or two short lines (e.g. ``("loading", "state 12")``).
    size : side in pixels.

    Returns
    -------
    [size, size, 3] uint8.
    """
    img = np.full((size, size, 3), 244, np.uint8)
    cv2.rectangle(img, (2, 2), (size - 3, size - 3), (200, 200, 200), 1)
    font, scale, th = cv2.FONT_HERSHEY_SIMPLEX, 0.36 * size / 96, 1
    heights = [cv2.getTextSize(t, font, scale, th)[0] for t in lines]
    y = (size - sum(h for _, h in heights) - 8 * (len(lines) - 1)) // 2
    for text, (w, h) in zip(lines, heights, strict=True):
        y += h
        cv2.putText(img, text, ((size - w) // 2, y), font, scale, (110, 110, 110), th, cv2.LINE_AA)
        y += 8
    return img


NO_FRAME_YET = ("click a state", "to see its frame")


def loading_frame(i: int) -> np.ndarray:
    """The frame slot while state ``i``'s frame and explanation are being fetched."""
    return placeholder_frame(("loading...", f"state {i}"))  # cv2's fonts are ASCII only


def overlap_note(sets: dict[str, PrototypeSet]) -> str:
    """Markdown on sets merged as identical and on sets sharing some states ('' if none).

    Parameters
    ----------
    sets : the offered sets (after :func:`ppa_viewer.app.data.merge_identical`).
    """
    lines = [f"_{' and '.join((p.source, *p.also))} ground the very same states: one entry._"
             for p in sets.values() if p.also]
    items = list(sets.values())
    for a, p in enumerate(items):
        for q in items[a + 1:]:
            shared = len(set(p.index[p.valid].tolist()) & set(q.index[q.valid].tolist()))
            if shared:
                lines.append(f"_{p.name} and {q.name} share {shared} of "
                             f"{min(len(p), len(q))} prototype states._")
    return "\n\n".join(lines)
