"""Issue #28 part 1: the two groups differ by the explanation only.

Both groups' clip pages are drawn from the page-building function (no client, no server) for
every scenario of the shipped study, and their texts compared: outside the explanation block
(``ppa-explain``) they are the same, and both read the same true sentence about the agent,
built from the study's policy card. The paper's wording stays available as a replication
choice."""

from __future__ import annotations

import json
import shutil
from html.parser import HTMLParser
from pathlib import Path

from core.study import texts
from core.study.config import ParticipantSpec
from core.study.studydir import HEURISTIC_NAME, LEGACY_BLACKBOX_TEXT, Item, Study
from ppa_viewer.study.pages import situation_html

SHIPPED = Path(__file__).resolve().parents[2] / "assets" / "study" / "carracing"


class _Text(HTMLParser):
    """The visible text of a page, split into outside and inside the explanation block."""

    def __init__(self) -> None:
        super().__init__()
        self.outside: list[str] = []
        self.inside: list[str] = []
        self.depth = 0  # > 0 inside ppa-explain

    def handle_starttag(self, tag, attrs):
        if tag == "div" and (self.depth or "ppa-explain" in (dict(attrs).get("class") or "")):
            self.depth += 1
        if tag == "img":
            (self.inside if self.depth else self.outside).append(f"[img {dict(attrs)['src']}]")

    def handle_endtag(self, tag):
        if tag == "div" and self.depth:
            self.depth -= 1

    def handle_data(self, data):
        if data.strip():
            (self.inside if self.depth else self.outside).append(data.strip())


def page_text(study: Study, item: Item, group: str) -> _Text:
    p = _Text()
    p.feed(situation_html(study, item, group, lambda rel, alt="": f'<img src="{rel}" alt="{alt}">'))
    return p


def scenario_items(study: Study) -> list[Item]:
    return [it for it in study.sequence("prototype", 0) if it.kind in ("scenario", "practice")]


def test_groups_differ_only_by_the_explanation():
    study = Study(SHIPPED)
    card = json.loads((SHIPPED / "policy_card.json").read_text())
    agent = texts.agent_description(card)
    assert "DAgger" in agent and "47,592" in agent and "millions" not in agent
    items = scenario_items(study)
    assert len(items) == len(study.scenarios) + 1  # + practice
    for item in items:
        proto, black = page_text(study, item, "prototype"), page_text(study, item, "blackbox")
        assert proto.outside == black.outside, item.id
        assert agent in " ".join(proto.outside)
        assert black.inside == [texts.NO_EXPLANATION]
        assert sum(s.startswith("[img prototypes/") for s in proto.inside) == len(
            study.prototypes)
        for page in (proto, black):
            assert "millions" not in " ".join(page.outside + page.inside)
    assert study.comparison_name == HEURISTIC_NAME


def test_the_papers_wording_is_an_explicit_replication_choice(tmp_path):
    flow = ParticipantSpec.from_dict({"agent_description": "paper",
                                      "agent_description_groups": ["blackbox"]})
    study = Study(SHIPPED, flow=flow)
    item = scenario_items(study)[0]
    black, proto = page_text(study, item, "blackbox"), page_text(study, item, "prototype")
    assert texts.AGENT_PAPER in " ".join(black.outside)
    assert texts.AGENT_PAPER not in " ".join(proto.outside)
    # own text, and nothing at all
    own = Study(SHIPPED, flow=ParticipantSpec.from_dict({"agent_description": "A *car*."}))
    assert "car" in page_text(own, item, "prototype").outside
    none = Study(SHIPPED, flow=ParticipantSpec.from_dict({"agent_description": ""}))
    assert page_text(none, item, "blackbox").outside == page_text(none, item,
                                                                  "prototype").outside


def test_a_study_built_before_reads_the_neutral_blackbox_text(tmp_path):
    root = tmp_path / "old"
    shutil.copytree(SHIPPED, root)
    doc = json.loads((root / "study.json").read_text())
    doc["blackbox_text"] = LEGACY_BLACKBOX_TEXT
    doc.pop("comparison_set")
    (root / "study.json").write_text(json.dumps(doc))
    (root / "policy_card.json").unlink()
    study = Study(root)
    assert study.blackbox_text == texts.NO_EXPLANATION
    assert study.comparison_name == HEURISTIC_NAME
    assert study.agent_text("prototype") == "The car learned to drive in this simulator."


def test_a_curated_set_replaces_the_heuristic_prototypes(tmp_path):
    import pytest

    from core.errors import PPAError
    from core.study.scenarios import write_curated_prototypes

    shutil.copy(SHIPPED / "prototypes" / "p01.jpg", tmp_path / "mine.jpg")
    (tmp_path / "curated.json").write_text(json.dumps([{"class_name": "left",
                                                        "image": "mine.jpg"}]))
    rows = write_curated_prototypes(tmp_path / "curated.json", tmp_path / "out",
                                    ["gas", "brake", "left", "right"])
    assert rows == [{"id": "h01", "class": 2, "class_name": "left", "image": "prototypes/h01.jpg",
                     "source": "heuristic", "curated_from": "mine.jpg"}]
    assert (tmp_path / "out" / "prototypes" / "h01.jpg").read_bytes()[:2] == b"\xff\xd8"
    (tmp_path / "bad.json").write_text(json.dumps([{"class_name": "jump", "image": "mine.jpg"}]))
    with pytest.raises(PPAError, match="record 0 needs class_name"):
        write_curated_prototypes(tmp_path / "bad.json", tmp_path / "out", ["left"])


def test_the_prototype_marked_is_the_one_the_decision_rests_on(tmp_path):
    """Each clip page of the prototype group marks the scenario's most similar prototype (and
    only it), tagged in words; a study built before it marks the current action's."""
    import re

    from core.study.session import Study
    from ppa_viewer.study.pages import situation_html
    from tests.study.study_helpers import make_synthetic_study

    root = make_synthetic_study(tmp_path / "s", n_id=2, n_ood=2, compare=True)
    study = Study(root)
    img = lambda src, alt="": f'<img src="{src}" alt="{alt}">'  # noqa: E731
    label = study.flow.label("most_similar")
    for sc in study.scenarios:
        item = type("Item", (), {"kind": "scenario", "data": sc})()
        page = situation_html(study, item, "prototype", img)
        marked = re.findall(r'<div class="ppa-proto ppa-now" role="listitem"><img src="([^"]+)"', page)
        want = next(p["image"] for p in study.prototypes if p["id"] == sc["nearest_prototype"])
        assert marked == [want] and page.count("ppa-nowtag") == 1 and label in page
        assert "ppa-now" not in situation_html(study, item, "blackbox", img)
    old = dict(study.scenarios[0], nearest_prototype=None, action_name="gas")
    page = situation_html(study, type("Item", (), {"kind": "scenario", "data": old})(), "prototype", img)
    assert study.flow.label("current_action") in page and label not in page
