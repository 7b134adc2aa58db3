"""In headless Chromium: click a prototype's frame and a gallery picture and the panel names
that prototype with its trust figures; the frames follow the camera; the Compare tab; a set
curated by clicks, saved."""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np
import pytest

from .browser import (
    CHROMIUM,
    camera_settled,
    clear_frame,
    dismiss_notifications,
    gui_input,
    scene_pixel,
    shown,
    viewer_page,
)
from .conftest import wait_for
from .test_compare import compare_run
from .test_prototypes import TRUST, add_trust

SHOTS = Path(__file__).parent / "screenshots"
LOOK = {"point_size": 0.03, "patches": 0}

pytestmark = [pytest.mark.slow,
              pytest.mark.skipif(not os.path.exists(CHROMIUM), reason=f"{CHROMIUM} is not installed "
                                 "(apt-get install chromium): no real-browser test")]


def full_run(syn_run: Path, dest: Path) -> Path:
    """The synthetic run with stored numbers (test_compare) and trust records on ppa's set."""
    return add_trust(compare_run(syn_run, dest))


def test_frame_and_gallery_clicks_select_the_prototype(syn_run, tmp_path) -> None:
    SHOTS.mkdir(exist_ok=True)
    run = full_run(syn_run, tmp_path / "run")
    with viewer_page(run, projection="pca", **LOOK) as (app, page, s):
        dismiss_notifications(page)
        wait_for(lambda: s.panel_free is not None and s.last_fit.free == s.panel_free,
                 what="the fit beside the measured panel")
        cam = camera_settled(s, page)
        # the frames face the page's camera (the server turned them to what the page reported)
        for h in s.draw.frame_handles.values():
            assert abs(float(np.dot(h.wxyz, cam.wxyz))) == pytest.approx(1.0, abs=1e-4)
        p, names = s.st.protos, s.st.data.ds.class_names
        k = clear_frame(s, cam)
        x, y = scene_pixel(page, s.draw.frame_handles[k].position, cam)
        page.mouse.click(x, y)
        wait_for(lambda: s.proto_selected == k, what=f"the click on prototype {k}'s frame")
        cname = names[int(p.label[k])]
        page.get_by_role("heading", name=f"Prototype of {cname}").wait_for(timeout=30_000)
        shown(page, f"prototype of {cname}: state {int(p.index[k])}")
        t = TRUST[k]
        shown(page, f"{t['seed_support']:.2f} — {t['seeds_agreeing']} of {t['seeds']} seeds")
        assert s.st.selected == int(p.index[k])
        page.wait_for_timeout(800)
        page.screenshot(path=str(SHOTS / "prototype_selected.png"))

        # a gallery picture: another prototype
        j = next(j for j in range(len(p)) if j != k and p.valid[j])
        page.get_by_text("Prototypes", exact=True).click()
        page.locator(f'img[data-ppa-proto="{j}"]').click()
        wait_for(lambda: s.proto_selected == j, what=f"the gallery click on prototype {j}")
        page.get_by_text("State", exact=True).first.click()
        cj = names[int(p.label[j])]
        page.get_by_role("heading", name=f"Prototype of {cj}").wait_for(timeout=30_000)
        assert f"| typicality | {TRUST[j]['typicality']:.2f}" in s.gui_panel.content
        shown(page, f"{TRUST[j]['typicality']:.2f} — share of {cj}'s training states")

        # orbit the camera with the mouse: the frames turn with it
        before = np.asarray(s.client.camera.wxyz)
        page.mouse.move(250, 400)
        page.mouse.down()
        page.mouse.move(330, 340, steps=12)
        page.mouse.up()
        wait_for(lambda: abs(float(np.dot(s.client.camera.wxyz, before))) < 0.9999,
                 what="the orbited camera reported")
        wait_for(lambda: all(abs(float(np.dot(h.wxyz, s.client.camera.wxyz))) > 1 - 1e-6
                             for h in s.draw.frame_handles.values()),
                 what="the frames facing the orbited camera")

        # the Compare tab: the stored numbers side by side
        page.get_by_text("Prototypes", exact=True).click()
        page.get_by_text("Compare", exact=True).click()
        shown(page, "212.35 ± 3.21")
        shown(page, "heuristic and kmeans are the very same states")
        page.wait_for_timeout(500)
        page.screenshot(path=str(SHOTS / "compare.png"))


def test_a_set_curated_by_clicks_is_saved(syn_run, tmp_path) -> None:
    SHOTS.mkdir(exist_ok=True)
    import shutil

    run = shutil.copytree(syn_run, tmp_path / "run", ignore=shutil.ignore_patterns("cache"))
    with viewer_page(run, projection="pca", **LOOK) as (app, page, s):
        dismiss_notifications(page)
        page.get_by_text("Prototypes", exact=True).click()
        page.get_by_text("Curate", exact=True).click()
        cur, names = s.curate.cur, s.st.data.ds.class_names
        picks = []
        for c, name in enumerate(names):
            if c:
                gui_input(page, s.curate.gui_class).click()
                page.get_by_role("option", name=name, exact=True).click()
                wait_for(lambda n=name: s.curate.gui_class.value == n, what=f"class {name} chosen")
            page.get_by_text("most typical", exact=True).click()
            want = int(cur.class_rows(c)[0])
            wait_for(lambda w=want: s.st.selected == w, what=f"{name}'s most typical state")
            page.get_by_text("Mark selected state", exact=True).click()
            shown(page, f"marked state {want} as a '{name}' prototype")
            picks.append(want)
            if c == 0:  # saving an incomplete set: refused, nothing written
                gui_input(page, s.curate.gui_who).fill("Grace")
                wait_for(lambda: s.curate.gui_who.value == "Grace", what="the curator's name")
                page.get_by_text("Save curated set", exact=True).click()
                shown(page, f"'{names[1]}' has 0 of its K = 1 prototypes")
                assert not (run / "pwnet" / "human").exists()
        page.get_by_text("Save curated set", exact=True).click()
        shown(page, f"Saved {len(names)} prototypes by Grace")
        page.wait_for_timeout(500)
        page.screenshot(path=str(SHOTS / "curate.png"))
    doc = json.loads((run / "pwnet" / "human" / "prototypes.json").read_text())
    assert [r["index"] for r in doc["prototypes"]] == picks and doc["curation"]["curator"] == "Grace"
