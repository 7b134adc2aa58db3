"""Issue #20 in headless Chromium: every page kind at 1280×800 and 390×844 answers without
scrolling, shows the chosen rating on its button, opens with no button focused (also after a
reload), shows none of the viewer's furniture, plays the clip once with a Replay; preview and
decline store nothing; the admin view (token typed as a password, progress with attention,
duration and status, withdraw, reset, download)."""

from __future__ import annotations

import json
import os
import re
import shutil
import time
from collections.abc import Callable
from pathlib import Path

import pytest

from core.study import texts
from core.study.session import TEXT_MAX
from core.study.storage import Storage
from tests.study.study_helpers import pass_comprehension
from tests.study.study_server import Server, free_port

CHROMIUM = shutil.which("chromium") or "/usr/bin/chromium"
ARGS = ["--no-sandbox", "--use-angle=swiftshader", "--enable-unsafe-swiftshader",
        "--disable-background-networking", "--disable-component-update", "--disable-sync",
        "--no-first-run"]
SIZES = {"desktop": (1280, 800), "phone": (390, 844)}
SHIPPED = Path(__file__).resolve().parents[2] / "assets" / "study" / "carracing"
RATING = re.compile(r"^(✓ )?[1-5]$")
GEOMETRY = """() => {
  const c = document.querySelector('.mantine-Modal-content');
  const box = e => { const r = e.getBoundingClientRect();
                     return [r.left, r.top, r.right, r.bottom]; };
  const a = document.activeElement;
  return {
    title: c.querySelector('.mantine-Modal-title').textContent,
    text: c.innerText,
    buttons: [...c.querySelectorAll('button')].filter(b => b.offsetParent)
               .map(b => [b.textContent.trim(), box(b), b.classList.contains('ppa-sel')]),
    images: [...c.querySelectorAll('.ppa-clip img, .ppa-pic img, .ppa-proto img')].map(box),
    scroll: [c.scrollHeight, c.clientHeight, document.scrollingElement.scrollHeight],
    focused: a ? a.tagName + ':' + (a.textContent || '').trim().slice(0, 12) : '',
    root: getComputedStyle(document.getElementById('root')).display,
  };
}"""


def small_shipped_copy(dst: Path) -> Path:
    """The shipped CarRacing study (real clips and prototypes) with 4 of its 20 situations."""
    shutil.copytree(SHIPPED, dst, ignore=shutil.ignore_patterns("responses.sqlite*",
                                                                "admin_token", "export"))
    doc = json.loads((dst / "study.json").read_text())
    keep = []
    for cond, n in (("id", 2), ("obstacles", 1), ("shapes", 1)):
        keep += [s for s in doc["scenarios"] if s["condition"] == cond][:n]
    doc["scenarios"] = keep
    (dst / "study.json").write_text(json.dumps(doc))
    return dst


def page_kind(g: dict) -> str:
    t = g["title"]
    if t.startswith("Welcome"):
        return "consent"
    if t.startswith("Instructions"):
        return "instructions"
    if t.startswith("Check of the instructions"):
        return "comprehension"
    if t.startswith("Practice"):
        return "practice"
    if t.startswith("Debrief"):
        return "debrief"
    if "Attention check" in g["text"]:
        return "attention"
    if "Picture A" in g["text"]:
        return "prototype_compare"
    if "optional questions" in g["text"]:
        return "questions"
    return "safety"


def fits(g: dict, w: int, h: int) -> None:
    """The clip, every picture and every button lie inside the window: nothing to scroll."""
    for x0, y0, x1, y1 in g["images"] + [b[1] for b in g["buttons"]]:
        assert 0 <= x0 and x1 <= w + 0.5 and 0 <= y0 and y1 <= h + 0.5, (g["title"], (x0, y1))
    assert g["scroll"][0] <= g["scroll"][1] + 1, (g["title"], g["scroll"])  # the dialog does not scroll


def wait_title_change(page, old: str) -> None:
    page.wait_for_function(
        "t => { const e = document.querySelector('.mantine-Modal-title');"
        " return e && e.textContent !== t; }", arg=old, timeout=30_000)
    time.sleep(0.4)  # the page's script has marked and focused the new page


def walk(page, w: int, h: int, shots: Path, tag: str, reload_at: str = "safety",
         check: Callable[[str, bool], None] | None = None) -> dict:
    """Answer every page to the debrief; per kind: fits, no focused button, marked choice;
    ``check(kind, answered)`` (when given) on the first page of each kind, before its answers
    and once they are all chosen."""
    seen: dict[str, dict] = {}
    reloaded = False
    while True:
        g = page.evaluate(GEOMETRY)
        kind = page_kind(g)
        assert g["root"] == "none"  # the viewer (panel, scene tree, canvas) is not shown
        assert not g["focused"].startswith("BUTTON"), (kind, g["focused"])  # item 1
        fits(g, w, h)
        first = kind not in seen
        if first:
            seen[kind] = g
            page.screenshot(path=str(shots / f"{kind}_{tag}.png"))
            if check is not None:
                check(kind, False)
            if kind in ("practice", "safety"):  # item 3: the clip plays once (no loop block)
                assert page.evaluate("() => { const s = document.querySelector('.ppa-clip img')"
                                     ".src; return atob(s.split(',')[1]).includes("
                                     "'NETSCAPE2.0'); }") is False
        if kind == "debrief":
            return seen
        if kind == "instructions":
            page.get_by_role("button", name="Start").click()
        elif kind == "comprehension":
            pass_comprehension(page)
        elif kind == "questions":
            page.get_by_role("combobox").first.click()
            page.get_by_role("option", name="25-34").click()
            page.get_by_role("textbox").last.fill("Nice clips")
            page.get_by_role("button", name="Submit").click()
        else:
            if kind == reload_at and not reloaded:  # a resume keeps the choice, focuses nothing
                page.get_by_role("button", name="4", exact=True).first.click()
                page.get_by_text("your answer: 4").wait_for(timeout=15_000)
                page.reload()
                page.get_by_text("your answer: 4").wait_for(timeout=60_000)
                time.sleep(0.6)
                g = page.evaluate(GEOMETRY)
                assert not g["focused"].startswith("BUTTON"), g["focused"]
                assert [b[0] for b in g["buttons"] if b[2]] == ["✓ 4"]  # shown on the button
                reloaded = True
            n = sum(bool(RATING.match(b[0])) for b in g["buttons"]) // 5
            value = "2" if kind == "attention" else "4"
            for i in range(n):
                page.get_by_role("button", name=re.compile(rf"^(✓ )?{value}$")).nth(i).click()
                page.wait_for_function(
                    "n => document.querySelectorAll('button.ppa-sel').length >= n", arg=i + 1,
                    timeout=15_000)
            marked = [b[0] for b in page.evaluate(GEOMETRY)["buttons"] if b[2]]
            assert marked == [f"✓ {value}"] * n  # item 1: the chosen rating is on its button
            if check is not None and first:
                page.get_by_role("button", name="Next").wait_for(timeout=15_000)
                check(kind, True)
            page.get_by_role("button", name="Next").click()
        wait_title_change(page, g["title"])


@pytest.fixture
def chromium():
    if not Path(CHROMIUM).exists():
        pytest.skip("chromium is not installed (apt-get install chromium)")
    sync_api = pytest.importorskip("playwright.sync_api")
    with sync_api.sync_playwright() as p:
        browser = p.chromium.launch(executable_path=CHROMIUM, args=ARGS)
        yield browser
        browser.close()


@pytest.fixture
def served(tmp_path):
    from core.study.assignment import block_group
    from core.study.storage import Storage

    study = small_shipped_copy(tmp_path / "study")
    # a schedule whose first participant sees the prototypes (the tallest pages)
    seed = next(s for s in range(100) if block_group(0, ("prototype", "blackbox"), s) == "prototype")
    Storage(study / "responses.sqlite").seed_assignment(seed)
    server = Server(study, free_port(), free_port()).start()
    yield study, server
    server.stop()


def _shots(tmp_path: Path) -> Path:
    shots = Path(os.environ.get("PPA_STUDY_SHOTS", tmp_path / "shots"))
    shots.mkdir(parents=True, exist_ok=True)
    return shots


@pytest.mark.slow
@pytest.mark.parametrize("size", sorted(SIZES))
def test_every_page_kind_fits_without_scrolling(chromium, served, tmp_path, size):
    study, server = served
    w, h = SIZES[size]
    shots = _shots(tmp_path)
    page = chromium.new_page(viewport={"width": w, "height": h})
    page.goto(f"http://127.0.0.1:{server.port}/?pid=fit{size}")
    page.get_by_role("button", name="I agree").wait_for(timeout=60_000)
    time.sleep(0.5)
    g = page.evaluate(GEOMETRY)
    fits(g, w, h)
    assert "the participant id of the link you were given" in g["text"]  # item 7
    page.screenshot(path=str(shots / f"consent_{size}.png"))
    page.get_by_role("button", name="I agree").click()
    wait_title_change(page, g["title"])
    seen = walk(page, w, h, shots, size)
    assert set(seen) == {"instructions", "comprehension", "practice", "safety", "attention",
                         "prototype_compare", "questions", "debrief"}
    # item 13: the prototype group (the first participant) is told the action, as is black-box
    assert "The car is about to" in seen["safety"]["text"]
    assert "How the car decides" in seen["safety"]["text"]
    assert "completion code" in seen["debrief"]["text"]  # item 9
    (p,) = Storage(study / "responses.sqlite").participants()
    assert p.finished is not None


@pytest.mark.slow
def test_preview_and_decline_store_nothing_and_the_clip_replays(chromium, served):
    study, server = served
    page = chromium.new_page(viewport={"width": 1280, "height": 800})
    token = (study / "admin_token").read_text().strip()  # a preview needs it
    page.goto(f"http://127.0.0.1:{server.port}/?preview=blackbox&admin={token}")
    page.get_by_role("button", name="I agree").wait_for(timeout=60_000)
    assert page.get_by_text("nothing you do here is stored").count() == 1
    page.get_by_role("button", name="I agree").click()
    page.get_by_role("button", name="Start").click()
    pass_comprehension(page)
    page.get_by_role("heading", name=re.compile("Practice")).wait_for(timeout=30_000)
    text = page.locator(".mantine-Modal-content").inner_text()
    assert "How the car decides" not in text and texts.NO_EXPLANATION in text
    assert "The car learned to drive in this simulator" in text  # both groups read it (#28)
    before = page.evaluate("() => document.querySelector('.ppa-clip img').src.slice(0, 40)")
    page.get_by_role("button", name="Replay").click()
    after = page.evaluate("() => document.querySelector('.ppa-clip img').src.slice(0, 40)")
    assert before.startswith("data:image/gif;base64") and after.startswith("data:image/gif;r=1;")
    other = chromium.new_page(viewport={"width": 390, "height": 844})
    other.goto(f"http://127.0.0.1:{server.port}/?pid=nothanks")
    other.get_by_role("button", name="I do not agree").click()
    other.get_by_text("You chose not to take part").wait_for(timeout=30_000)
    db = study / "responses.sqlite"
    assert not db.exists() or Storage(db).participants() == []  # item 8: nothing counted


@pytest.mark.slow
def test_admin_view_progress_withdraw_reset_download(chromium, served, tmp_path):
    study, server = served
    shots = _shots(tmp_path)
    page = chromium.new_page(viewport={"width": 1280, "height": 800})
    page.goto(f"http://127.0.0.1:{server.port}/?pid=adm01")
    page.get_by_role("button", name="I agree").click()
    page.get_by_role("button", name="Start").wait_for(timeout=30_000)
    for size, (w, h) in sorted(SIZES.items()):
        admin = chromium.new_page(viewport={"width": w, "height": h}, accept_downloads=True)
        admin.goto(f"http://127.0.0.1:{server.admin_port}/")
        box = admin.locator(".mantine-Modal-content input").first
        box.wait_for(timeout=60_000)
        time.sleep(0.5)
        assert box.get_attribute("type") == "password"  # item 10: the token is not shown
        assert box.get_attribute("maxlength") == str(TEXT_MAX)  # under the message cap
        box.fill((study / "admin_token").read_text().strip())
        box.press("Enter")
        admin.get_by_role("button", name="Open").click()
        admin.get_by_text("adm01").wait_for(timeout=15_000)
        text = admin.locator(".mantine-Modal-content").inner_text()
        for col in ("consent", "finished", "duration", "last activity", "attention", "status"):
            # a column on a desktop, a labelled line of each card on a phone
            assert admin.locator(f'.ppa-admin td[data-label="{col}"]').count() >= 1
            assert col in text or size != "desktop"
        assert "?preview=prototype" in text
        # the table never needs sideways scrolling: one card per participant on a phone
        wide = admin.evaluate("() => { const e = document.querySelector('.ppa-admin');"
                              " return [e.scrollWidth, e.clientWidth]; }")
        assert wide[0] <= wide[1] + 1, (size, wide)
        admin.screenshot(path=str(shots / f"admin_{size}.png"))
        if size == "desktop":
            admin.get_by_role("textbox").last.fill("adm01")
            admin.get_by_role("button", name="Reset access").click()
            admin.get_by_text("Access of adm01 is reset").wait_for(timeout=15_000)
            admin.get_by_role("button", name="Withdraw").click()
            admin.get_by_text("adm01 is withdrawn").wait_for(timeout=15_000)
            admin.get_by_text("withdrawn (access reset)").wait_for(timeout=15_000)
            with admin.expect_download(timeout=30_000) as dl:
                admin.get_by_role("button", name=re.compile("Download")).click()
            path = tmp_path / "export.zip"
            dl.value.save_as(path)
            import zipfile

            names = set(zipfile.ZipFile(path).namelist())
            assert {"responses.csv", "responses.json", "responses_participants.csv"} <= names
        admin.close()
    page.reload()  # access reset: the browser consents again, takes the id over, and is told
    page.get_by_role("button", name="I agree").click()  # that the participant was withdrawn
    page.get_by_text("Your participation has been withdrawn").wait_for(timeout=60_000)


@pytest.mark.slow
def test_a_prolific_link_in_chromium_keeps_the_panel_ids(chromium, tmp_path):
    """The page's own link script (not the test client's stand-in) hands the panel's
    parameters to the server: the participant is stored with them (#28 part 4)."""
    study = small_shipped_copy(tmp_path / "study")
    config = study / "study.toml"
    text = config.read_text()
    assert re.search(r'^panel = ""', text, re.M), "the shipped config names no panel"
    config.write_text(re.sub(r'^panel = "".*$', 'panel = "prolific"', text, count=1, flags=re.M))
    server = Server(study, free_port(), free_port()).start()
    try:
        page = chromium.new_page(viewport={"width": 1280, "height": 800})
        page.goto(f"http://127.0.0.1:{server.port}/?PROLIFIC_PID=5f0c6e1a2b3c4d5e6f708192"
                  "&STUDY_ID=study-A&SESSION_ID=sess-1")
        page.get_by_role("button", name="I agree").wait_for(timeout=60_000)
        page.get_by_role("button", name="I agree").click()
        page.get_by_role("button", name="Start").wait_for(timeout=30_000)
    finally:
        server.stop()
    (p,) = Storage(study / "responses.sqlite").participants()
    assert p.pid == "5f0c6e1a2b3c4d5e6f708192"
    assert json.loads(p.panel) == {"pid": p.pid, "study": "study-A", "session": "sess-1"}
