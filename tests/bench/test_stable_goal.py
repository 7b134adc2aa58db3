"""The stable PPA against its goal (issue #25 item 4): core.bench.stable_goal."""

from __future__ import annotations

import json
import math
from pathlib import Path

import pytest

from core.bench.results_doc import Cell, load_envs
from core.bench.stable_goal import OVERLAP_GOAL, Z_GOAL, counts, goal_row, goal_table
from core.pwnet.sources.ppa_stable import design

ROOT = Path(__file__).resolve().parents[2]
DOCS = ROOT / "docs"
SHA = "ab" * 32


def _eval(sha: str = SHA, design_: str | None = None) -> dict:
    meta = {"design": design_ or design()}
    return {"trainings": [{"prototype_set": {"dataset": {"sha256": sha},
                                             "source_config": {"meta": meta}}}]}


def _quality(overlap: float = 0.9, zd: float = 0.1, agree: float = 0.5, heur: float = 0.4,
             clean: bool = True, sha: str = SHA, stable_source: bool = True,
             design_: str | None = None) -> dict:
    src = {"heuristic": {"agreement": heur}}
    if stable_source:
        src["ppa-stable"] = {"agreement": agree,
                             "stability": {"overlap": overlap, "z_distance": zd,
                                           "design": design_ or design()}}
    return {"dataset": {"sha256": sha}, "clean_tree": clean, "sources": src}


def _cell(mean: float, se: float, full: bool = True, design_: str | None = None) -> Cell:
    return Cell("m", mean, se, *((5, 30) if full else (2, 10)), raw=_eval(design_=design_))


@pytest.mark.parametrize("q, ok", [
    (_quality(), True),
    (_quality(clean=False), False),
    (_quality(sha="cd" * 32), False),
    (_quality(stable_source=False), False),
    (_quality(design_="9x9"), False),  # another vote design's measurement
    (None, False),
])
def test_counts_only_the_issues_measurement(q, ok):
    assert counts(q, _eval()) is ok


@pytest.mark.parametrize("overlap, zd, stable", [
    (OVERLAP_GOAL, 0.9, True),          # the overlap bound is inclusive
    (OVERLAP_GOAL - 1e-9, Z_GOAL, True),  # so is the z-distance bound
    (OVERLAP_GOAL - 1e-9, Z_GOAL + 1e-9, False),
    (1.0, 0.0, True),
])
def test_stability_goal_either_criterion(overlap, zd, stable):
    assert goal_row("e", _quality(overlap, zd), None, None, _eval()).stable is stable


def test_reward_z_is_the_se_of_the_difference():
    s, b = _cell(95.0, 3.0), _cell(100.0, 4.0)
    row = goal_row("e", _quality(), s, b, _eval())
    naive = (95.0 - 100.0) / (3.0 ** 2 + 4.0 ** 2) ** 0.5  # -1.0: not within one SE
    assert math.isclose(row.reward_z, naive)
    assert row.keeps_reward is False
    assert goal_row("e", _quality(), _cell(96.0, 3.0), b, _eval()).keeps_reward is True
    assert goal_row("e", _quality(), _cell(500.0, 3.0), b, _eval()).keeps_reward is True  # above


def test_reduced_cells_and_unmeasured_quality_are_not_judged():
    row = goal_row("e", _quality(clean=False), _cell(1.0, 1.0, full=False), _cell(1.0, 1.0),
                   _eval())
    assert (row.stable, row.agrees, row.keeps_reward) == (None, None, None)


def test_a_reward_cell_of_another_design_is_not_judged():
    row = goal_row("e", _quality(), _cell(1.0, 1.0, design_="9x9"), _cell(1.0, 1.0), _eval())
    assert row.keeps_reward is None
    assert goal_row("e", _quality(), _cell(1.0, 1.0), _cell(1.0, 1.0), _eval()).keeps_reward


def test_agreement_tie_counts_as_at_least():
    assert goal_row("e", _quality(agree=0.4, heur=0.4), None, None, _eval()).agrees is True
    assert goal_row("e", _quality(agree=0.39, heur=0.4), None, None, _eval()).agrees is False


@pytest.mark.parametrize("n_stable, n_unmeasured, word", [
    (5, 0, "met."), (4, 1, "not decided yet."), (4, 0, "missed."), (2, 2, "missed."),
])
def test_verdict(n_stable, n_unmeasured, word):
    rows = ([goal_row(f"s{i}", _quality(), None, None, _eval()) for i in range(n_stable)]
            + [goal_row(f"u{i}", None, None, None, _eval()) for i in range(n_unmeasured)]
            + [goal_row(f"f{i}", _quality(0.1, 0.9), None, None, _eval())
               for i in range(7 - n_stable - n_unmeasured)])
    text = goal_table(rows)
    assert text.count("\n| ") == 8  # header row (after the title line) and 7 envs
    assert text.endswith(f"the goal is 5 of 7: {word} Agreement at least the heuristic's on "
                         f"{7 - n_unmeasured} of {7 - n_unmeasured}; reward within one SE of the "
                         "black box or above on 0 of 0 at 5 × 30.")


def test_committed_rows_read_the_committed_jsons():
    """Every measured row of the docs is the stored JSON's numbers, read here independently."""
    for e in load_envs(DOCS / "runs"):
        path = DOCS / "quality" / f"{e.slug}.json"
        q = json.loads(path.read_text()) if path.exists() else None
        row = goal_row(e.name, q, e.m("ppa-stable"), e.m("blackbox"), e.m("ppa").raw)
        if row.overlap is None:
            continue
        st = q["sources"]["ppa-stable"]
        assert (row.overlap, row.z_distance, row.agreement) == (
            st["stability"]["overlap"], st["stability"]["z_distance"], st["agreement"])
        assert q["dataset"]["sha256"] == e.m("ppa").raw["trainings"][0]["prototype_set"][
            "dataset"]["sha256"]


def test_goal_summary_counts_the_measured_envs():
    from core.bench.stable_goal import goal_summary

    rows = [goal_row("a", _quality(), None, None, _eval()),
            goal_row("b", _quality(0.1, 0.9), None, None, _eval()),
            goal_row("c", None, None, None, _eval())]
    text = goal_summary(rows)
    assert "on 1 of the 2 envs measured so far (goal: 5 of 3;" in text
    assert f"a {design().replace('x', ' × ')} vote" in text
