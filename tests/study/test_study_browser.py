"""One participant completes the study in headless Chromium, by clicking (playwright)."""

from __future__ import annotations

import os
import re
import shutil
import time
from pathlib import Path

import pytest

from core.study.session import Study
from core.study.storage import Storage
from tests.study.study_helpers import pass_comprehension, small_spec
from tests.study.study_server import Server, free_port

CHROMIUM = shutil.which("chromium") or "/usr/bin/chromium"
ARGS = ["--no-sandbox", "--use-angle=swiftshader", "--enable-unsafe-swiftshader",
        "--disable-background-networking", "--disable-component-update", "--disable-sync",
        "--no-first-run"]
TITLE = re.compile(r"^Page (\d+) of (\d+)$")
VISIBILITY = ("() => { Object.defineProperty(document, 'visibilityState', {value: '%s', "
              "configurable: true}); document.dispatchEvent(new Event('visibilitychange')); }")


def _page_no(page) -> tuple[int, int]:
    loc = page.get_by_text(TITLE)
    loc.wait_for(timeout=30_000)
    m = TITLE.match(loc.inner_text().strip())
    assert m
    return int(m.group(1)), int(m.group(2))


def _answer_page(page, shots: Path | None = None, value: str = "4") -> None:
    """Choose ``value`` in every rating row of the page, then Next."""
    n_groups = page.get_by_text("not answered yet").count()
    nxt = page.get_by_role("button", name="Next", exact=True)
    assert nxt.is_disabled()  # Next is gated until every question is answered
    for i in range(n_groups):
        # row i's button (its label turns into "✓ 4" once chosen): not the first "4" left,
        # which is row i's own until the relabel arrives
        page.get_by_role("button", name=re.compile(rf"^(✓ )?{value}$")).nth(i).click()
        page.get_by_text(re.compile(r"your answer: " + value)).nth(i).wait_for(timeout=15_000)
    if shots is not None:
        page.screenshot(path=str(shots), full_page=True)
    try:
        page.wait_for_function("() => [...document.querySelectorAll('button')].some("
                               "b => b.innerText.trim() === 'Next' && !b.disabled)", timeout=30_000)
    except Exception as e:  # say what the page shows (a flaky run is traced from this)
        text = page.locator(".mantine-Modal-content").last.inner_text()
        raise AssertionError(f"Next never enabled after answering {n_groups} rows; the page "
                             f"shows: {text!r}") from e
    title = page.locator(".mantine-Modal-title").inner_text()
    nxt.click()
    # wait for the next page: the old modal closes after the server commits
    page.wait_for_function("t => { const e = document.querySelector('.mantine-Modal-title');"
                           " return e && e.textContent !== t; }", arg=title, timeout=30_000)


def _start(page) -> None:
    """Instructions (Start), the check of them, then the practice clip."""
    page.get_by_role("button", name="Start").click()
    pass_comprehension(page)
    page.get_by_role("heading", name=re.compile("^Practice")).wait_for(timeout=30_000)
    _answer_page(page)


@pytest.mark.slow
def test_participant_completes_study_in_chromium(carracing_run, tmp_path):
    if not Path(CHROMIUM).exists():
        pytest.skip("chromium is not installed (apt-get install chromium)")
    sync_api = pytest.importorskip("playwright.sync_api")
    from core.study.scenarios import build

    policy, run = carracing_run
    spec = small_spec(tmp_path, policy, run, frame_size=192, n_id=1, max_episodes=1)
    build(spec)
    study_dir = Path(spec.out)
    shots = Path(os.environ.get("PPA_STUDY_SHOTS", tmp_path / "shots"))
    shots.mkdir(parents=True, exist_ok=True)
    port, admin_port = free_port(), free_port()
    server = Server(study_dir, port, admin_port).start()
    try:
        with sync_api.sync_playwright() as p:
            browser = p.chromium.launch(executable_path=CHROMIUM, args=ARGS)
            ctx = browser.new_context(viewport={"width": 1280, "height": 900})
            page = ctx.new_page()
            page.goto(f"http://127.0.0.1:{port}/?pid=chromium01")
            agree = page.get_by_role("button", name="I agree")
            agree.wait_for(timeout=60_000)
            page.screenshot(path=str(shots / "study_consent.png"))
            # the consent cannot be dismissed: Escape and a click outside change nothing
            page.keyboard.press("Escape")
            page.mouse.click(20, 880)
            assert agree.is_visible()
            agree.click()
            _start(page)
            k, total = _page_no(page)
            assert k == 1
            # the tab hidden for a while (another tab, a locked phone), then shown again
            t_hide = time.time()
            page.evaluate(VISIBILITY % "hidden")
            store = Storage(study_dir / "responses.sqlite")
            for _ in range(150):  # the server logs it (not a fixed wait: CI may be busy)
                if any(e[2] == "left" and e[1] >= t_hide for e in store.events("chromium01")):
                    break
                time.sleep(0.1)
            time.sleep(1.0)
            t_show = time.time()
            page.evaluate(VISIBILITY % "visible")
            _answer_page(page, shots / "study_scenario.png")
            assert _page_no(page)[0] == 2
            page.reload()  # a reload is a new client: it resumes at the next unanswered page
            assert _page_no(page)[0] == 2
            while True:
                k, total = _page_no(page)
                if k == total:  # the optional questions
                    page.get_by_role("button", name="Submit").click()
                    break
                attention = page.get_by_text("Attention check").count() > 0
                last = page.get_by_text("Picture A").count() > 0
                _answer_page(page, shots / "study_prototype.png" if last else None,
                             "2" if attention else "4")
            page.get_by_text("you have finished the study").wait_for(timeout=30_000)
            page.screenshot(path=str(shots / "study_debrief.png"))
            assert page.get_by_text("Share").count() == 0

            # the admin view: nothing without the token, live progress with it
            admin = ctx.new_page()
            admin.goto(f"http://127.0.0.1:{admin_port}/")
            box = admin.locator(".mantine-Modal-content input").first
            box.wait_for(timeout=60_000)
            box.fill("not-the-token")
            box.press("Enter")
            admin.get_by_role("button", name="Open").click()
            admin.get_by_text("admin token is missing or wrong").wait_for(timeout=15_000)
            assert admin.get_by_text("chromium01").count() == 0
            box.fill((study_dir / "admin_token").read_text().strip())
            box.press("Enter")
            admin.get_by_role("button", name="Open").click()
            admin.get_by_text("chromium01").wait_for(timeout=15_000)
            admin.screenshot(path=str(shots / "study_admin.png"))
            browser.close()
    finally:
        server.stop()
    storage = Storage(study_dir / "responses.sqlite")
    rows = storage.responses()
    assert {r["pid"] for r in rows} == {"chromium01"}
    # the page said so: the time away is cut out of page 1's active time
    ev = storage.events("chromium01")
    left = [e for e in ev if e[2] == "left" and t_hide <= e[1] <= t_show]
    assert len(left) == 1, ev
    assert any(e[2] == "shown" and e[3] == left[0][3] and t_show <= e[1] <= t_show + 10 for e in ev)
    study = Study(study_dir)
    n_compare = len(study.compare_classes())  # PPA vs heuristic, one page per class
    assert total == len(study.scenarios) + 1 + n_compare + 1  # + attention, + questions
    assert len(rows) == 2 * (len(study.scenarios) + 1 + 1) + 2 * n_compare  # + practice
    assert all(r["value"] in (2, 4) for r in rows)
