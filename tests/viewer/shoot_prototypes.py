"""Screenshots of the prototype views on a real run, for the docs (issue #27): a prototype
selected by a click on its frame (with its trust figures), the Compare tab, the Curate tab
with a set marked and saved (into the run given: use a copy).

    python -m tests.viewer.shoot_prototypes RUN OUT [PREFIX] [PROJECTION]
"""

from __future__ import annotations

import sys
from pathlib import Path

from .browser import (
    camera_settled,
    clear_frame,
    dismiss_notifications,
    gui_input,
    scene_pixel,
    shown,
    viewer_page,
)
from .conftest import wait_for


def shoot_prototypes(run: Path, out: Path, prefix: str = "viewer",
                     projection: str = "pca") -> list[Path]:
    """Take the three screenshots into ``out``; returns their paths."""
    out.mkdir(parents=True, exist_ok=True)
    shots = [out / f"{prefix}_{name}.png" for name in ("prototype_trust", "compare", "curate")]
    with viewer_page(run, projection=projection, point_size=0.02) as (app, page, s):
        dismiss_notifications(page)
        wait_for(lambda: s.panel_free is not None and s.last_fit.free == s.panel_free,
                 what="the fit beside the panel")
        cam = camera_settled(s, page)
        k = clear_frame(s, cam)
        page.mouse.click(*scene_pixel(page, s.draw.frame_handles[k].position, cam))
        wait_for(lambda: s.proto_selected == k, what="the frame click")
        shown(page, "seed support")
        page.wait_for_timeout(1500)
        page.screenshot(path=str(shots[0]))
        page.get_by_text("Prototypes", exact=True).click()
        page.get_by_text("Compare", exact=True).click()
        shown(page, "Shared states")
        page.wait_for_timeout(700)
        page.screenshot(path=str(shots[1]))
        page.get_by_text("Prototypes", exact=True).click()
        page.get_by_text("Curate", exact=True).click()
        for c, name in enumerate(s.st.data.ds.class_names):
            if c:
                gui_input(page, s.curate.gui_class).click()
                page.get_by_role("option", name=name, exact=True).click()
                wait_for(lambda n=name: s.curate.gui_class.value == n, what=f"class {name}")
            rows = s.curate.cur.class_rows(c)
            page.get_by_text("most typical", exact=True).click()
            for j in range(s.curate.cur.k):
                if j:
                    page.get_by_text("next ▶", exact=True).click()
                wait_for(lambda i=int(rows[j]): s.st.selected == i, what=f"{name}'s state")
                page.get_by_text("Mark selected state", exact=True).click()
                shown(page, f"marked state {int(rows[j])}")
        gui_input(page, s.curate.gui_who).fill("docs")
        wait_for(lambda: s.curate.gui_who.value == "docs", what="the name")
        page.get_by_text("Save curated set", exact=True).click()
        shown(page, "Saved ")
        page.wait_for_timeout(700)
        page.screenshot(path=str(shots[2]))
    return shots


if __name__ == "__main__":
    args = sys.argv[1:]
    for p in shoot_prototypes(Path(args[0]), Path(args[1]), *(args[2:4])):
        print(p)
