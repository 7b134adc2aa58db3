"""docs/results.md and the README's numbers, generated from docs/runs and checked (issue #16)."""

from __future__ import annotations

import json
import math
import re
from pathlib import Path

import pytest

from core.bench.results_doc import (
    README_BEGIN,
    README_END,
    Cell,
    gap,
    main,
    readme_summary,
    render,
    verdict,
    with_readme_summary,
    z,
)
from core.errors import PPAError
from core.pwnet.config import SOURCES

ROOT = Path(__file__).resolve().parents[2]
DOCS = ROOT / "docs"


def _render() -> str:
    return render(DOCS / "runs", DOCS / "results.md.j2", DOCS / "previous", DOCS / "quality")


def test_results_md_regenerates_byte_for_byte():
    assert _render() == (DOCS / "results.md").read_text(), (
        "docs/results.md differs from its template rendering: run python -m core.bench.results_doc")


def test_readme_summary_is_the_generated_one():
    readme = (ROOT / "README.md").read_text()
    assert readme_summary(DOCS / "runs", DOCS / "quality") in readme


def _steps(text: str) -> tuple[float, float]:
    """``"1.2M"`` -> (1.2e6, 0.05e6): the value and half a unit of its last digit."""
    m = re.fullmatch(r"(\d+)(?:\.(\d+))?([kM])", text.strip())
    assert m, f"cannot read steps {text!r}"
    unit = 1e3 if m.group(3) == "k" else 1e6
    decimals = len(m.group(2) or "")
    return float(m.group(1) + "." + (m.group(2) or "0")) * unit, 0.5 * 10 ** -decimals * unit


def test_readme_policy_table_matches_the_model_cards():
    readme = (ROOT / "README.md").read_text()
    rows = re.findall(r"^\| ((?:ALE/)?[A-Za-z]+-v\d) \| [^|]+ \| ([^|]+) \| ([^|]+) \|$", readme, re.M)
    assert len(rows) == 7
    for env_id, steps, ret in rows:
        card = json.loads((ROOT / "assets" / "policies" / env_id.replace("/", "-") /
                           "model_card.json").read_text())
        ev = card["evaluation"]
        assert ret.strip() == f"{ev['mean_return']:,.1f} ± {ev['std_return']:,.1f}", env_id
        assert ev["episodes"] == 30
        shown, tol = _steps(steps)
        assert abs(shown - card["timesteps"]) <= tol, env_id


def _evals():
    return sorted((DOCS / "runs").glob("*/eval/*.json"))


def test_every_committed_eval_has_provenance_and_one_protocol():
    files = _evals()
    assert len(files) >= 7 * 5
    for f in files:
        res = json.loads(f.read_text())
        prov = res["provenance"]
        assert prov["code"]["commit"] and prov["packages"]["torch"] and prov["kernels"]["device"], f
        assert res["config"]["holdout"] == 0.2, f
        if res["method"] not in SOURCES:
            continue
        assert res["config"]["fill_missing"] == "heuristic", f
        for t in res["trainings"]:
            ps = t["prototype_set"]
            assert ps["split"]["holdout"] == 0.2 and ps["source"] == res["method"], f
            held = set(ps["split"]["held_episodes"])
            assert held and not held & {p["episode"] for p in ps["prototypes"]}, f
            assert [p["index"] for p in ps["prototypes"]] == [p["index"] for p in t["prototypes"]]


def test_discovery_of_every_committed_run_fits_on_the_training_split():
    for cfg in sorted((DOCS / "runs").glob("*/discovery/config.json")):
        assert json.loads(cfg.read_text())["holdout"] == 0.2, cfg


def _c(mean, se, returns=(), trainings=5, episodes=30):
    return Cell("m", mean, se, trainings, episodes, returns=list(returns))


@pytest.mark.parametrize("a, b", [((10.0, 1.0), (8.0, 2.0)), ((-5.0, 0.5), (-4.0, 0.0)),
                                  ((3.0, 0.0), (3.0, 0.0)), ((1.0, 0.0), (2.0, 0.0))])
def test_z_and_gap_follow_their_formulas(a, b):
    ca, cb = _c(*a), _c(*b)
    s = math.sqrt(a[1] ** 2 + b[1] ** 2)
    want = (a[0] - b[0]) / s if s else (0.0 if a[0] == b[0] else math.copysign(math.inf, a[0] - b[0]))
    assert z(ca, cb) == pytest.approx(want)
    assert gap(ca, cb) == pytest.approx(100 * (a[0] - b[0]) / abs(b[0]))


def test_verdict_words():
    assert verdict(_c(3, 0), _c(3, 0)) == "equal"
    assert verdict(_c(10, 1), _c(9.5, 1)) == "within one SE"
    assert verdict(_c(10, 0.3), _c(9, 0.4)) == "2.0 SE above"
    assert verdict(_c(1, 0), _c(2, 0)) == "far below"
    assert verdict(None, _c(2, 0)) == "not comparable"
    assert math.isnan(gap(_c(1, 0), None))


def test_no_se_verdict_from_cells_short_of_five_by_thirty():
    short = _c(10, 0.3, trainings=2, episodes=10)
    assert verdict(short, _c(9, 0.4)) == "2 trainings: no SE verdict yet"
    assert verdict(_c(9, 0.4), _c(10, 0.3, trainings=5, episodes=10)) == \
        "5 trainings: no SE verdict yet"  # 5 trainings of 10 episodes is not the protocol either


def test_constant_cells_are_no_variation():
    assert _c(500, 0, [500.0] * 30).constant
    assert not _c(499, 0.5, [500.0, 498.0]).constant
    assert not _c(500, 0, [500.0]).constant  # one episode says nothing


def test_a_template_error_names_the_template(tmp_path):
    tpl = tmp_path / "t.md.j2"
    tpl.write_text("{{ no_such_name }}\n")
    with pytest.raises(PPAError, match=r"t\.md\.j2.*UndefinedError"):
        render(DOCS / "runs", tpl)


def test_runs_without_results_are_refused(tmp_path):
    (tmp_path / "empty").mkdir()
    with pytest.raises(PPAError, match="no <env>/eval/\\*.json results"):
        render(tmp_path, DOCS / "results.md.j2")


def test_readme_without_the_block_is_refused():
    with pytest.raises(PPAError, match="no .*results-summary"):
        with_readme_summary("# title\n", "x")
    assert with_readme_summary(f"a\n{README_BEGIN}\nold\n{README_END}\nb", "NEW") == "a\nNEW\nb"


def test_command_writes_every_file(tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(ROOT)  # the CSV names each result file as the documented command does
    readme = tmp_path / "README.md"
    readme.write_text(f"x\n{README_BEGIN}\n{README_END}\n")
    out = tmp_path / "results.md"
    assert main(["--runs", "docs/runs", "--template", "docs/results.md.j2",
                 "--previous", "docs/previous", "--quality", "docs/quality",
                 "--out", str(out), "--readme", str(readme), "--csv", str(tmp_path / "r.csv")]) == 0
    assert out.read_text() == (DOCS / "results.md").read_text()
    assert (tmp_path / "r.csv").read_text() == (DOCS / "results.csv").read_text()
    assert readme_summary(DOCS / "runs", DOCS / "quality") in readme.read_text()
    assert main(["--runs", str(tmp_path), "--out", str(tmp_path / "no.md"), "--readme", "",
                 "--csv", ""]) == 1
    assert "no <env>/eval" in capsys.readouterr().err and not (tmp_path / "no.md").exists()


def test_readme_summary_draws_no_se_verdict_from_short_cells():
    """Issue #25: an env whose PPA or random cell has fewer than 5 x 30 is named 'not yet
    judged', never counted among the envs where random is within or below one SE."""
    from core.bench.results_doc import load_envs

    text = readme_summary(DOCS / "runs")
    envs = load_envs(DOCS / "runs")
    short = [e.name for e in envs if e.m("random") and not (e.m("random").full and e.m("ppa").full)]
    below = re.search(r"more than one SE below it on ([^:]+):", text)
    for name in (below.group(1).split(", ") if below else []):
        assert name not in short, f"{name} is judged from fewer than 5 x 30"
    if short:
        assert "Not yet judged" in text and all(n in text.split("Not yet judged")[1] for n in short)
    n_judged = int(re.search(r"of the (\d+) envs at 5 × 30", text).group(1))
    assert n_judged == len([e for e in envs if e.m("random")]) - len(short)


def test_a_short_cell_is_not_bold_against_full_ones():
    """The column's best is ranked among its 5 x 30 cells; a higher mean over 2 x 10 is not."""
    from core.bench.table import build_tables

    def res(method, mean, trainings, episodes):
        return {"env_id": "CartPole-v1", "method": method, "created_utc": "",
                "reward": {"mean": mean, "se": 1.0},
                "fidelity": {"metric": "agreement", "mean": 1.0, "se": 0.0},
                "trainings": [{"returns": [mean + i] * episodes, "discovery_seed": i}
                              for i in range(trainings)]}

    md, _ = build_tables([res("blackbox", 10.0, 5, 30), res("ppa", 9.0, 5, 30),
                          res("heuristic", 12.0, 2, 10)])
    assert "| Black-Box | **10.00 ± 1.00** |" in md
    assert "| PW-Net | 12.00 ± 1.00 † |" in md
    md, _ = build_tables([res("blackbox", 10.0, 2, 10), res("heuristic", 12.0, 2, 10)])
    assert "| PW-Net | **12.00 ± 1.00 †** |" in md  # no full cell: the best of what there is
