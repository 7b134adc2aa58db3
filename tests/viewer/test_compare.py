"""The Compare tab: the stored evaluation and quality numbers of every set, side by side."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest

from ppa_viewer.app.compare import MEASURES, cell, compare_markdown, compare_numbers
from ppa_viewer.app.data import load_run

from .conftest import serving, wait_for


def _eval(method: str, reward: tuple[float, float], fid: tuple[float, float]) -> dict:
    """An eval document in ``ppa evaluate``'s layout (the fields the viewer reads, and more)."""
    return {"schema": "ppa-eval", "schema_version": 1, "method": method, "env_id": "Synthetic-v0",
            "reward": {"mean": reward[0], "se": reward[1], "per_training": [reward[0]] * 3,
                       "se_definition": "std of the per-training means (ddof=1) / sqrt(trainings)"},
            "fidelity": {"mean": fid[0], "se": fid[1], "metric": "agreement", "held_out_states": 80},
            "reward_units": "standard env return"}


QUALITY = {"schema": "ppa-quality", "schema_version": 2, "env_id": "Synthetic-v0",
           "held_out_states": 80, "sources": {
               "ppa": {"agreement": 0.8205714, "coverage": {"mean": 0.8113, "per_class": [0.9, 0.7, 0.83]},
                       "stability": {"overlap": 0.4, "z_distance": 0.0937, "pairs": 6, "seeds": 3},
                       "random_percentile": {"agreement": 0.93, "coverage": 0.9}},
               "kmeans": {"agreement": 0.93943, "coverage": {"mean": 0.9394, "per_class": [1, 1, 0.8]},
                          "stability": {"overlap": 1.0, "z_distance": 0.0, "pairs": 6, "seeds": 3},
                          "random_percentile": {"agreement": 1.0}}}}


def compare_run(syn_run: Path, dest: Path, heuristic_twin: bool = True) -> Path:
    """The synthetic run with stored numbers for ppa and kmeans (none for heuristic), and a
    heuristic set that grounds the very states k-means does."""
    run = shutil.copytree(syn_run, dest, ignore=shutil.ignore_patterns("cache"))
    (run / "eval").mkdir()
    (run / "eval" / "ppa.json").write_text(json.dumps(_eval("ppa", (212.3456, 3.21), (0.9734, 0.0042))))
    (run / "eval" / "kmeans.json").write_text(json.dumps(_eval("kmeans", (180.0, 0.0), (0.9, 0.011))))
    (run / "eval" / "quality.json").write_text(json.dumps(QUALITY))
    if heuristic_twin:
        (run / "pwnet" / "heuristic").mkdir()
        shutil.copy(run / "pwnet" / "kmeans" / "prototypes.json", run / "pwnet" / "heuristic")
    return run


def test_numbers_are_the_stored_ones(syn_run, tmp_path) -> None:
    run = compare_run(syn_run, tmp_path / "run")
    data = load_run(run)
    rows, notes = compare_numbers(data)
    by = {n.source: n for n in rows}
    assert list(by) == ["ppa", "heuristic", "kmeans"]  # the dropdown's order, merged set expanded
    for src in ("ppa", "kmeans"):
        ev = json.loads((run / "eval" / f"{src}.json").read_text())
        q = QUALITY["sources"][src]
        n = by[src]
        assert n.reward == (ev["reward"]["mean"], ev["reward"]["se"])
        assert n.fidelity == (ev["fidelity"]["mean"], ev["fidelity"]["se"])
        assert n.agreement == q["agreement"] and n.coverage == q["coverage"]["mean"]
        assert n.agreement_pct == q["random_percentile"]["agreement"]
        assert n.coverage_pct == q["random_percentile"].get("coverage")
        assert n.stability == (q["stability"]["overlap"], q["stability"]["z_distance"])
        assert n.missing == []
    h = by["heuristic"]
    assert h.reward is None and h.agreement is None
    assert h.missing == [f"reward and fidelity of heuristic: `ppa evaluate {run} --method heuristic`",
                         f"quality of heuristic: `ppa quality {run} --sources heuristic`"]
    assert notes == []
    # the cells, formatted from the stored values
    assert cell(by["ppa"], "reward") == "212.35 ± 3.21"
    assert cell(by["ppa"], "fidelity") == "97.3 ± 0.4 %"
    assert cell(by["ppa"], "agreement") == "0.821 (0.93)"
    assert cell(by["kmeans"], "stability") == "1.00 / 0.000"
    assert cell(by["ppa"], "coverage") == "0.811 (0.90)" and cell(by["kmeans"], "coverage") == "0.939"
    assert cell(h, "coverage") == "not stored"
    with pytest.raises(KeyError, match="unknown measure 'speed'; expected one of reward"):
        cell(h, "speed")


def test_the_compare_tab_shows_sets_side_by_side(syn_run, tmp_path) -> None:
    run = compare_run(syn_run, tmp_path / "run")
    with serving(run) as (_, ws, s):
        md = s.compare.gui_table.content
        lines = md.splitlines()
        assert lines[0] == "| | **ppa** | **heuristic** | **kmeans** |"
        rows = {ln.split(" | ")[0].strip("| "): ln for ln in lines[2:2 + len(MEASURES)]}
        assert rows["reward ± SE"] == "| reward ± SE | 212.35 ± 3.21 | not stored | 180.00 ± 0.00 |"
        assert rows["fidelity ± SE"] == "| fidelity ± SE | 97.3 ± 0.4 % | not stored | 90.0 ± 1.1 % |"
        assert rows["agreement (random pct)"] == ("| agreement (random pct) | 0.821 (0.93) | not stored | "
                                                  "0.939 (1.00) |")
        assert "**heuristic and kmeans are the very same states**: on discrete actions with one " \
               "prototype per class both take the class mean of z" in md
        ppa, km = s.st.data.prototype_sets["ppa"], s.st.data.prototype_sets["heuristic = kmeans"]
        both = sorted(set(ppa.index.tolist()) & set(km.index.tolist()))
        assert (f"- ppa and heuristic = kmeans share {len(both)} of 3 states" in md if both
                else "- ppa and heuristic = kmeans share no state." in md)
        assert f"- reward and fidelity of heuristic: `ppa evaluate {run} --method heuristic`" in md
        # heuristic evaluated while the viewer runs: the button reads the files again
        (run / "eval" / "heuristic.json").write_text(json.dumps(_eval("heuristic", (150.5, 2.0), (0.8, 0.01))))
        ws.set(s.compare.gui_reload, True)
        wait_for(lambda: "| reward ± SE | 212.35 ± 3.21 | 150.50 ± 2.00 | 180.00 ± 0.00 |"
                 in s.compare.gui_table.content, what="the reread numbers")
        assert "reward and fidelity of heuristic" not in s.compare.gui_table.content


def test_a_run_without_numbers_names_the_commands(syn_run, tmp_path) -> None:
    run = shutil.copytree(syn_run, tmp_path / "run", ignore=shutil.ignore_patterns("cache"))
    md = compare_markdown(load_run(run))
    assert f"- agreement, coverage and stability: `ppa quality {run}`" in md
    assert f"- reward and fidelity of ppa: `ppa evaluate {run} --method ppa`" in md
    assert "| reward ± SE | not stored | not stored |" in md
    (run / "eval").mkdir()
    (run / "eval" / "quality.json").write_text("{not json")
    md = compare_markdown(load_run(run))
    assert f"- {run / 'eval' / 'quality.json'} is unreadable (" in md
