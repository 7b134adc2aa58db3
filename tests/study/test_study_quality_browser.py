"""Issue #28 parts 5 and 6 in headless Chromium, on the shipped CarRacing study (real clips):
the rating buttons stay disabled until the clip has played to its end, replays are logged
with their times, a participant withdraws from the debrief (confirmed) and everything of theirs
is deleted, and the organiser erases a participant in two steps."""

from __future__ import annotations

import csv
import re
import time
from pathlib import Path

import pytest

from core.study import texts
from core.study.clips import gif_seconds
from core.study.export import export
from core.study.session import PLAY_SLACK, Study
from core.study.storage import Storage
from ppa_viewer.study.playback import WAIT_NOTE
from tests.study import test_study_pages_browser as pages_browser
from tests.study.study_helpers import pass_comprehension
from tests.study.test_study_pages_browser import wait_title_change, walk

chromium = pages_browser.chromium  # the fixtures: a Chromium, the shipped study served
served = pages_browser.served

SHOTS = Path(__file__).resolve().parents[1] / "viewer" / "screenshots"
RATINGS = """() => [...document.querySelectorAll('.mantine-Modal-body button')]
  .filter(b => /^(\\u2713 )?[1-5]$/.test(b.textContent.trim())).map(b => b.disabled)"""

pytestmark = pytest.mark.slow


def _agree(page, port: int, pid: str) -> None:
    page.goto(f"http://127.0.0.1:{port}/?pid={pid}")
    page.get_by_role("button", name="I agree").click()
    page.get_by_role("button", name="Start").click()
    pass_comprehension(page)
    page.get_by_role("heading", name=re.compile("Practice")).wait_for(timeout=30_000)


def test_ratings_open_only_after_the_clip_has_played_and_replays_are_logged(chromium,
                                                                            served, tmp_path):
    study, server = served
    SHOTS.mkdir(exist_ok=True)
    length = gif_seconds((study / "clips" / "practice.gif").read_bytes())
    assert length > 1.0
    page = chromium.new_page(viewport={"width": 1280, "height": 800})
    _agree(page, server.port, "play01")
    seen = time.monotonic()
    disabled = page.evaluate(RATINGS)
    assert len(disabled) == 10 and all(disabled)  # 2 questions x 5, none clickable yet
    assert page.get_by_text(WAIT_NOTE.strip("*")).count() == 1
    page.screenshot(path=str(SHOTS / "study_clip_not_played.png"))
    page.wait_for_function(f"() => ({RATINGS})().every(d => !d)", timeout=20_000)
    opened = time.monotonic() - seen
    assert opened >= length - PLAY_SLACK - 0.1, opened  # not before the clip's length
    assert page.get_by_text(WAIT_NOTE.strip("*")).count() == 0
    page.screenshot(path=str(SHOTS / "study_clip_played.png"))
    store = Storage(study / "responses.sqlite")
    ev = store.events("play01", "practice")
    shown = next(t for _, t, k, *_ in ev if k == "shown")
    played = [t for _, t, k, *_ in ev if k == "played"]
    assert len(played) == 1 and played[0] - shown >= length - PLAY_SLACK
    for n in (1, 2):
        page.get_by_role("button", name="Replay").click()
        deadline = time.monotonic() + 15
        while sum(e[2] == "replay" for e in store.events("play01", "practice")) < n:
            assert time.monotonic() < deadline, "the replay was not logged"
            time.sleep(0.1)
    time.sleep(length + 0.5)  # a replay's own play-through: still one "played"
    ev = store.events("play01", "practice")
    assert sum(e[2] == "played" for e in ev) == 1
    replays = [t for _, t, k, *_ in ev if k == "replay"]
    assert len(replays) == 2 and shown < replays[0] < replays[1]
    for q in range(2):  # rate, Next: the next clip's ratings are closed again
        page.get_by_role("button", name=re.compile(r"^(✓ )?4$")).nth(q).click()
        page.wait_for_function("n => document.querySelectorAll('button.ppa-sel').length >= n",
                               arg=q + 1, timeout=15_000)
    title = page.locator(".mantine-Modal-title").inner_text()
    page.get_by_role("button", name="Next").click()
    wait_title_change(page, title)
    assert all(page.evaluate(RATINGS))
    csv_path, _, _ = export(Study(study, check_files=False), store, tmp_path / "r")
    with csv_path.open(newline="") as f:
        rows = [r for r in csv.DictReader(f) if r["item"] == "practice"]
    assert len(rows) == 2 and {r["replays"] for r in rows} == {"2"}


def test_a_participant_withdraws_from_the_debrief_and_the_organiser_erases_in_two_steps(
        chromium, served, tmp_path):
    study, server = served
    SHOTS.mkdir(exist_ok=True)
    page = chromium.new_page(viewport={"width": 1280, "height": 800})
    page.goto(f"http://127.0.0.1:{server.port}/?pid=wd01")
    page.get_by_role("button", name="I agree").click()
    wait_title_change(page, "Welcome")
    walk(page, 1280, 800, SHOTS, "study_qc", reload_at="none")  # a shot of each page kind
    store = Storage(study / "responses.sqlite")
    assert store.participant("wd01").finished is not None
    page.get_by_role("button", name="Withdraw and delete my answers").click()
    page.get_by_text("this cannot be undone").wait_for(timeout=15_000)
    page.screenshot(path=str(SHOTS / "study_withdraw_confirm.png"))
    page.get_by_role("button", name="No, keep my answers").click()  # changed their mind
    page.get_by_role("button", name="Withdraw and delete my answers").wait_for(timeout=15_000)
    assert store.participant("wd01") is not None and store.erasures() == []
    page.get_by_role("button", name="Withdraw and delete my answers").click()
    page.get_by_role("button", name="Yes, delete my answers").click()
    page.get_by_text("every answer you gave has been deleted").wait_for(timeout=15_000)
    page.screenshot(path=str(SHOTS / "study_withdrawn_erased.png"))
    assert store.participant("wd01") is None
    assert [(e["pid"], e["requested_by"]) for e in store.erasures()] == [("wd01",
                                                                          "participant")]
    assert not [r for r in store.responses() if r["pid"] == "wd01"]
    assert not [e for e in store.events() if e[0] == "wd01"]
    page.reload()  # the browser still holds the id: it is told, nothing is stored again
    page.get_by_text(texts.ERASED.split("**")[1][:40]).wait_for(timeout=60_000)
    # the organiser: a second participant, erased in two steps
    other = chromium.new_page(viewport={"width": 1280, "height": 800})
    _agree(other, server.port, "wd02")
    admin = chromium.new_page(viewport={"width": 1280, "height": 800})
    admin.goto(f"http://127.0.0.1:{server.admin_port}/")
    box = admin.locator(".mantine-Modal-content input").first
    box.wait_for(timeout=60_000)
    box.fill((study / "admin_token").read_text().strip())
    admin.get_by_role("button", name="Open").click()
    admin.get_by_text("wd02").first.wait_for(timeout=15_000)
    assert admin.get_by_text("1 erased").count() == 1
    admin.get_by_role("textbox").last.fill("wd02")
    admin.get_by_role("button", name="Erase answers…").click()
    admin.get_by_text("Erase wd02 for good?").wait_for(timeout=15_000)
    admin.screenshot(path=str(SHOTS / "study_admin_erase_confirm.png"))
    assert store.participant("wd02") is not None  # one click deletes nothing
    admin.get_by_role("button", name="Confirm: erase for good").click()
    admin.get_by_text("wd02 is erased").wait_for(timeout=15_000)
    assert store.participant("wd02") is None
    assert [e["requested_by"] for e in store.erasures()] == ["participant", "organiser"]
    other.reload()
    other.get_by_text(texts.ERASED.split("**")[1][:40]).wait_for(timeout=60_000)
