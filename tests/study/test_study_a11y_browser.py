"""Issue #28.8 in headless Chromium at 1280×800 and 390×844: every page kind passes our
accessibility audit (``tests/study/a11y.py``: WCAG AA text contrast by the relative-luminance
formula, alternative texts, named buttons, the rating rows as labelled groups, the page's
language) and axe-core's WCAG 2.1 A/AA rules (where installed: the ``test`` extra), before its
answers and once they are chosen; the prototypes are shown at a
readable size with the current action marked by more than an outline; a dropped connection
is said in words, and the page carries on once the server is back."""

from __future__ import annotations

import re
import time
from pathlib import Path

import numpy as np
import pytest

from core.study.labels import LABELS
from tests.study.a11y import AUDIT_JS, audit, axe_source, axe_violations, contrast_ratios, flatten
from tests.study.study_helpers import pass_comprehension
from tests.study.study_server import Server
from tests.study.test_study_pages_browser import (  # noqa: F401  (fixtures)
    SIZES,
    chromium,
    served,
    walk,
)

SCREENSHOTS = Path(__file__).resolve().parents[1] / "viewer" / "screenshots"
AXE = axe_source()
MIN_PROTO_PX = {"desktop": 220, "phone": 140}
"""The prototypes' width at least (they were 148 px on a desktop, 85 px on a phone)."""


def naive_ratio(c1, c2) -> float:
    """WCAG 2.1's contrast ratio of two sRGB colours (0-255), one channel at a time."""
    def lum(c):
        lin = []
        for v in c:
            s = v / 255
            lin.append(s / 12.92 if s <= 0.04045 else ((s + 0.055) / 1.055) ** 2.4)
        return 0.2126 * lin[0] + 0.7152 * lin[1] + 0.0722 * lin[2]

    hi, lo = max(lum(c1), lum(c2)), min(lum(c1), lum(c2))
    return (hi + 0.05) / (lo + 0.05)


def test_the_contrast_kernel_is_the_wcag_formula():
    rng = np.random.default_rng(0)
    fg, bg = rng.integers(0, 256, (400, 3)), rng.integers(0, 256, (400, 3))
    assert np.allclose(contrast_ratios(fg, bg), [naive_ratio(a, b) for a, b in zip(fg, bg)],
                       rtol=1e-12)
    assert naive_ratio((0, 0, 0), (255, 255, 255)) == pytest.approx(21.0)
    white = (255, 255, 255)  # the figures: Mantine's blue 6 and gray 6 with white
    assert naive_ratio((0x22, 0x8B, 0xE6), white) == pytest.approx(3.55, abs=0.01)
    assert naive_ratio((0x86, 0x8E, 0x96), white) == pytest.approx(3.32, abs=0.01)
    assert naive_ratio((0x18, 0x64, 0xAB), white) >= 4.5  # what the pages use instead
    # layers composite over white, the text over them: black at 50 % on white is mid grey
    text, back = flatten([0, 0, 0, 0.5], [[255, 0, 0, 0.0]])
    assert np.allclose(text, 127.5) and np.allclose(back, 255)


def _check(page, size: str, shots: Path, seen: dict):
    def check(kind: str, answered: bool) -> None:
        found = page.evaluate(AUDIT_JS)
        assert audit(found) == [], (size, kind, answered, audit(found))
        if AXE is not None:
            assert axe_violations(page, AXE) == [], (size, kind, answered)
            seen["axe"] = seen.get("axe", 0) + 1
        if not answered:
            seen[kind] = found
        if kind in ("practice", "safety") and not answered:
            widths = page.evaluate("() => [...document.querySelectorAll('.ppa-proto img')]"
                                   ".map(i => Math.round(i.getBoundingClientRect().width))")
            assert len(widths) == 4 and min(widths) >= MIN_PROTO_PX[size], widths
            seen[f"{kind}_proto_px"] = widths
            if kind == "safety":  # the action is named on the picture, not shown by colour alone
                tag = page.locator(".ppa-proto.ppa-now .ppa-nowtag")
                assert tag.count() == 1 and LABELS["most_similar"] in tag.inner_text()
                page.screenshot(path=str(shots / f"study_safety_{size}.png"))
        if kind == "prototype_compare" and not answered:
            page.screenshot(path=str(shots / f"study_compare_{size}.png"))
    return check


@pytest.mark.slow
@pytest.mark.parametrize("size", sorted(SIZES))
def test_every_page_passes_the_accessibility_audit(chromium, served, tmp_path, size):  # noqa: F811
    study, server = served
    w, h = SIZES[size]
    SCREENSHOTS.mkdir(parents=True, exist_ok=True)
    page = chromium.new_page(viewport={"width": w, "height": h})
    page.goto(f"http://127.0.0.1:{server.port}/?pid=a11y{size}")
    agree = page.get_by_role("button", name=LABELS["agree"])
    agree.wait_for(timeout=60_000)
    time.sleep(0.5)
    seen: dict = {}
    check = _check(page, size, SCREENSHOTS, seen)
    check("consent", False)  # "I agree", "I do not agree": 3.32:1 before
    title = page.locator(".mantine-Modal-title").inner_text()
    agree.click()
    page.wait_for_function("t => document.querySelector('.mantine-Modal-title').textContent"
                           " !== t", arg=title, timeout=30_000)
    time.sleep(0.4)
    walk(page, w, h, tmp_path, size, reload_at="", check=check)
    assert {"consent", "instructions", "practice", "safety", "attention", "prototype_compare",
            "questions", "debrief"} <= set(seen)
    rated = seen["safety"]
    groups = {tuple(b["group"]) for b in rated["buttons"] if b["rating"]}
    assert groups == {("group", LABELS["question_safety"]),
                      ("group", LABELS["question_confidence"])}
    assert {m["alt"] for m in rated["media"]} >= {LABELS["clip_alt"]}
    print(size, "prototype widths px", seen["practice_proto_px"], seen["safety_proto_px"],
          "axe-core runs", seen.get("axe", "none (not installed)"))


@pytest.mark.slow
def test_a_dropped_connection_is_said_and_the_page_carries_on(chromium, served):  # noqa: F811
    study, server = served
    page = chromium.new_page(viewport={"width": 1280, "height": 800})
    page.goto(f"http://127.0.0.1:{server.port}/?pid=offline01")
    page.get_by_role("button", name=LABELS["agree"]).click()
    page.get_by_role("button", name=LABELS["start"]).wait_for(timeout=30_000)
    assert page.locator(".ppa-offline").count() == 0
    server.kill()
    note = page.get_by_role("alert").filter(has_text=LABELS["connection_lost"])
    note.wait_for(timeout=30_000)
    assert audit(page.evaluate(AUDIT_JS)) == []  # the notice is readable too
    SCREENSHOTS.mkdir(parents=True, exist_ok=True)
    page.screenshot(path=str(SCREENSHOTS / "study_offline_desktop.png"))
    again = Server(study, server.port, server.admin_port).start()
    try:
        page.locator(".ppa-offline").wait_for(state="detached", timeout=60_000)
        page.get_by_role("button", name=LABELS["start"]).click()
        pass_comprehension(page)  # the shipped study checks the instructions (studyqc)
        page.get_by_role("heading", name=re.compile(re.escape(LABELS["title_practice"]))) \
            .wait_for(timeout=30_000)
    finally:
        again.stop()
