"""Issue #20 joined: a small real study answered through the session API (no browser),
exported by ``ppa study export``'s code, analysed by ``ppa study analyze``.

Fourteen scripted participants, seven per group. The prototype group: four finish, one stops
after two situations, one is withdrawn by the organiser after three, one stops after the
practice page. The black-box group: five finish, one consents and answers nothing (only the
participants file knows them), one finishes but fails the attention check. Every page kind is answered (instructions, practice, situations, attention check,
PPA-vs-heuristic comparison, optional questions). The ratings are planted: the black-box group
rates OOD situations lower than ID ones (obstacles by 2, odd roads by 1 or 2), the prototype
group hardly; PPA's prototype is rated above the heuristic one by a known amount per class;
practice pages are rated 1, so that any practice (or attention) row in a comparison would
move the estimates off their planted values.
"""

from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np
import pytest

from core.study.analysis import analyze
from core.study.answers import load_answers
from core.study.assignment import block_group
from core.study.export import COLUMNS, export
from core.study.quality import QualitySpec
from core.study.session import Study, StudyService
from core.study.storage import Storage
from ppa_viewer.cli import main
from tests.study.study_helpers import make_synthetic_study

NO_FLAGS = QualitySpec(speeder_fraction=0, straight_line_share=0)
"""The #28 quality flags off (see test_ppa_study_analyze_reads_the_real_export)."""

ROLES = {"prototype": ["done", "done", "done", "done", "stops", "withdrawn", "practice_only"],
         "blackbox": ["done", "done", "done", "done", "nothing", "inattentive", "done"]}
CLASS_DELTA = {"left": 2, "right": 1, "gas": 1, "brake": 0}  # planted PPA - heuristic
OLD_COLUMNS = COLUMNS[:COLUMNS.index("attention_passed") + 1]  # the export before the analysis'


def id_rating(j: int) -> int:
    return 3 + j % 3


def ood_rating(j: int, group: str, condition: str) -> int:
    if group == "blackbox":  # planted: the black-box group rates OOD lower
        return id_rating(j) - (2 if condition == "obstacles" else 1 + j % 2)
    return id_rating(j) - (j % 2 if condition == "obstacles" else 0)


def heuristic_rating(j: int) -> int:
    return 1 + j % 2


def ppa_rating(j: int, cls: str) -> int:
    return heuristic_rating(j) + CLASS_DELTA[cls] + (j % 3 == 0)


def answer(item, q: str, j: int, group: str, role: str) -> int:
    if item.kind == "practice":
        return 1
    if item.kind == "attention":
        return 5 if role == "inattentive" else item.data["value"]
    if item.kind == "compare":
        pic = item.data["pictures"][0 if q == "rep_a" else 1]
        return ppa_rating(j, item.data["class_name"]) if pic["source"] == "ppa" \
            else heuristic_rating(j)
    if q == "confidence":
        return 3 + j % 2
    cond = item.data["condition"]
    return id_rating(j) if cond == "id" else ood_rating(j, group, cond)


def take_part(svc: StudyService, pid: str, seen: dict[str, int]) -> tuple[str, int, str]:
    """One scripted participant; returns (group, index within the group, role)."""
    s, _ = svc.connect(link_pid=pid)
    view = s.consent()
    group = s.group
    j = seen[group] = seen.get(group, -1) + 1
    role = ROLES[group][j]
    situations = 0
    while view.phase == "item" and role != "nothing":
        item = view.item
        if item.kind == "scenario":
            if (role == "practice_only" or (role == "stops" and situations == 2)
                    or (role == "withdrawn" and situations == 3)):
                break
            situations += 1
        for q in item.questions:
            view = s.choose(item.id, q, answer(item, q, j, group, role))
        view = s.next(item.id, {} if item.kind == "questions" else None)
    if role == "withdrawn":
        svc.withdraw(pid)
    assert (view.phase == "done") == (role in ("done", "inattentive"))
    return group, j, role


QUALITY_OFF = "[quality]\nspeeder_fraction = 0\nstraight_line_share = 0\n"


@pytest.fixture(scope="module")
def exported(tmp_path_factory) -> dict:
    root = tmp_path_factory.mktemp("e2e")
    # (prototype participants with j even rate ID and OOD alike: one value on every page,
    # straight-liners by the #28 flags; their times are the machine's noise: these tests are
    # about the planted estimates, so the study's [quality] turns the flags off)
    study_dir = make_synthetic_study(root / "study", n_id=4, n_ood=4, compare=True,
                                     practice=True, config=QUALITY_OFF)
    store = Storage(study_dir / "responses.sqlite")
    groups = ("prototype", "blackbox")  # a schedule that puts 7 of the 14 in each group
    store.seed_assignment(next(s for s in range(100) if {block_group(12, groups, s),
                                                         block_group(13, groups, s)} == set(groups)))
    svc = StudyService(Study(study_dir), store)
    seen: dict[str, int] = {}
    who = {f"q{i:02d}": take_part(svc, f"q{i:02d}", seen) for i in range(14)}
    assert seen == {"prototype": 6, "blackbox": 6}  # seven each
    csv_path, json_path, _ = export(svc.study, svc.storage, root / "export" / "responses",
                                    include_withdrawn=True)  # the analysis leaves them out
    svc.storage.close()
    return {"study": study_dir, "csv": csv_path, "json": json_path, "who": who,
            "classes": sorted(CLASS_DELTA), "scenarios": svc.study.scenarios}


def rows_of(path: Path) -> list[dict[str, str]]:
    with path.open(newline="") as f:
        return list(csv.DictReader(f))


def expected(who: dict) -> dict:
    """The planted estimates over the participants who should be analysed."""
    kept = {p: (g, j) for p, (g, j, role) in who.items() if role == "done"}

    def d(g: str, j: int, cond: str | None) -> float:
        conds = ("obstacles", "shapes") if cond is None else (cond,)
        return float(np.mean([ood_rating(j, g, c) for c in conds])) - id_rating(j)

    out = {}
    for key, cond in (("ood", None), ("obstacle", "obstacles"), ("odd_road", "shapes")):
        means = {g: np.mean([d(gg, j, cond) for gg, j in kept.values() if gg == g])
                 for g in ROLES}
        out[key] = float(means["prototype"] - means["blackbox"])
    diffs = {c: [ppa_rating(j, c) - heuristic_rating(j) for _, j in kept.values()]
             for c in CLASS_DELTA}
    out["classes"] = {c: float(np.mean(v)) for c, v in diffs.items()}
    out["overall"] = float(np.mean([np.mean([ppa_rating(j, c) - heuristic_rating(j)
                                             for c in CLASS_DELTA]) for _, j in kept.values()]))
    return out


def test_the_export_holds_every_page_kind_and_a_participants_file(exported):
    rows = rows_of(exported["csv"])
    assert {r["page_kind"] for r in rows} == {"safety", "prototype_compare", "attention",
                                             "practice"}
    assert {r["ood_kind"] for r in rows if r["page_kind"] == "safety"} == {"none", "obstacle",
                                                                           "odd_road"}
    compare = [r for r in rows if r["page_kind"] == "prototype_compare"]
    by_page: dict[tuple[str, str], list[str]] = {}
    for r in compare:
        by_page.setdefault((r["participant"], r["action_class"]), []).append(r["source"])
        assert r["scenario"][0] == {"ppa": "p", "heuristic": "h"}[r["source"]]
    assert all(sorted(v) == ["heuristic", "ppa"] for v in by_page.values())
    parts = {r["pid"]: r for r in rows_of(exported["csv"].with_name(
        "responses_participants.csv"))}
    assert len(parts) == 14  # also the one who answered nothing
    assert len({r["participant"] for r in rows}) == 13
    who = exported["who"]
    for pid, (_, _, role) in who.items():
        assert parts[pid]["withdrawn"] == str(role == "withdrawn")
        assert parts[pid]["completed"] == str(role in ("done", "inattentive"))


def test_ppa_study_analyze_reads_the_real_export(exported, tmp_path, capsys):
    out = tmp_path / "analysis"
    # the export's [quality] thresholds are read from it (the flags are off: see `exported`)
    assert main(["study", "analyze", str(exported["csv"]), "--out", str(out)]) == 0
    stdout = capsys.readouterr().out
    res = json.loads((out / "analysis.json").read_text())
    who, want = exported["who"], expected(exported["who"])
    role = {r: p for p, (_, _, r) in who.items() if r not in ("done",)}
    # the right participants are left out, each with its reason; n counts participants
    ex = res["exclusion"]
    assert ex["reasons"] == {role["withdrawn"]: ["withdrawn"], role["stops"]: ["incomplete"],
                             role["practice_only"]: ["incomplete"],
                             role["nothing"]: ["incomplete"],
                             role["inattentive"]: ["failed_attention"]}
    assert (ex["participants_in_export"], ex["excluded"], ex["analysed"]) == (14, 5, 9)
    assert "excluded 5 of 14 participants: 1 withdrawn, 3 incomplete, 1 failed" in stdout
    assert res["input"]["format"] == "export"
    assert res["n"]["participants"] == {"prototype": 4, "blackbox": 5}
    n_scen = len(exported["scenarios"])
    assert res["n"]["ratings"] == {"safety": 9 * n_scen, "prototype_compare": 9 * 2 * 4}
    # attention and practice pages: counted, in no comparison
    rows = rows_of(exported["csv"])
    pages = {k: len({(r["participant"], r["scenario"]) for r in rows if r["page_kind"] == k})
             for k in ("attention", "practice")}
    assert res["input"]["pages_in_no_comparison"] == pages and pages["practice"] == 13
    # (A): the planted direction, exactly the planted size, n = participants
    a = res["comparison_a"]
    for level in ("ood", "obstacle", "odd_road"):
        t = a["interaction"][level]
        assert t["estimate"] == pytest.approx(want[level]), level
        assert (t["n_prototype"], t["n_blackbox"]) == (4, 5)
    assert want["ood"] > 0 and a["interaction"]["ood"]["p"] < 0.05
    assert a["group_difference"]["ood"]["estimate"] > 0  # black box rates OOD lower
    assert a["groups"]["blackbox"]["ood_minus_id"]["mean"] < 0
    # (B): PPA and heuristic paired within participant and class
    cal = res["calibration"]  # the export's ground_truth, scored per participant
    assert cal["available"] and cal["brier"]["group_difference"]["all"]["unit"] == "participants"
    assert sum(cal["ground_truth_counts"].values()) == res["n"]["ratings"]["safety"]
    b = res["comparison_b"]
    assert b["available"] and b["pairs"] == 9 * 4 and b["unpaired_ratings"] == 0
    assert b["overall"]["estimate"] == pytest.approx(want["overall"]) and b["overall"]["n"] == 9
    assert b["participants_by_group"] == {"prototype": 4, "blackbox": 5}
    for c, est in want["classes"].items():
        assert b["classes"][c]["estimate"] == pytest.approx(est), c
        assert b["classes"][c]["n"] == 9
    assert len(rows_of(out / "participants.csv")) == 9
    summary = {r["contrast"]: r for r in rows_of(out / "analysis.csv")
               if r["method"].startswith(("Welch", "paired")) and r["comparison"] != "calibration"}
    assert float(summary["(prototype - blackbox) x (ood - id)"]["estimate"]) == \
        pytest.approx(want["ood"], abs=1e-5)
    assert float(summary["ppa - heuristic, class left"]["estimate"]) == \
        pytest.approx(want["classes"]["left"], abs=1e-5)
    print(f"\nE2E n={res['n']['participants']} excluded={ex['reasons']} "
          f"A(ood)={a['interaction']['ood']['estimate']:+.3f} "
          f"[{a['interaction']['ood']['ci'][0]:+.3f}, {a['interaction']['ood']['ci'][1]:+.3f}] "
          f"p={a['interaction']['ood']['p']:.3g} "
          f"mixed={a.get('interaction_mixed', {}).get('ood', {}).get('estimate')} "
          f"B={b['overall']['estimate']:+.3f} "
          f"classes={ {c: round(b['classes'][c]['estimate'], 3) for c in b['classes']} }")


def test_the_json_and_the_study_directory_give_the_same_answers(exported):
    csv_a = analyze(load_answers(exported["csv"]), mixed=False)
    for path, fmt in ((exported["json"], "export-json"), (exported["study"], "study")):
        res = analyze(load_answers(path), mixed=False)
        assert res["input"]["format"] == fmt
        for key in ("exclusion", "n"):
            assert res[key] == csv_a[key], (path, key)
        assert res["comparison_a"]["interaction"] == csv_a["comparison_a"]["interaction"]
        assert res["comparison_b"]["classes"] == csv_a["comparison_b"]["classes"]


def test_without_the_participants_file_the_answers_columns_say_who_is_who(exported, tmp_path):
    path = tmp_path / "responses.csv"
    path.write_bytes(exported["csv"].read_bytes())  # no responses_participants.csv beside it
    a = load_answers(path)
    assert any("no participants file" in n for n in a.notes)
    ex = analyze(a, mixed=False, quality=NO_FLAGS)["exclusion"]
    assert ex["participants_in_export"] == 13 and ex["analysed"] == 9  # who answered nothing
    assert sorted(ex["reasons"].values()) == [["failed_attention"], ["incomplete"],  # is missed
                                              ["incomplete"], ["withdrawn"]]


def test_a_participants_file_of_another_export_is_refused(exported, tmp_path, capsys):
    path = tmp_path / "responses.csv"
    path.write_bytes(exported["csv"].read_bytes())
    parts = rows_of(exported["csv"].with_name("responses_participants.csv"))
    side = tmp_path / "responses_participants.csv"
    with side.open("w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(parts[0]), lineterminator="\n")
        w.writeheader()
        w.writerows(parts[1:])
    assert main(["study", "analyze", str(path), "--no-plots"]) == 2
    err = capsys.readouterr().err.strip()
    assert err == (f"ppa study analyze: error: {path}: participant {parts[0]['pid']!r} is not "
                   f"in {side} (column 'pid'); expected the participants file of the same "
                   "export")


def test_an_export_without_the_new_columns_is_read_as_the_old_one(exported, tmp_path):
    """Legacy fallback: practice and comparison rows (whose sources the old columns do not
    say) never become prototype ratings; the situations' ratings are the same."""
    rows = rows_of(exported["csv"])
    path = tmp_path / "old.csv"
    with path.open("w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(OLD_COLUMNS), lineterminator="\n",
                           extrasaction="ignore")
        w.writeheader()
        w.writerows(rows)
    old, new = load_answers(path), load_answers(exported["csv"])
    assert old.format == "legacy-csv"
    assert set(old.table["page_kind"]) == {"safety"}
    assert any(n.startswith("pages in no comparison left out: ") and "13 practice" in n
               for n in old.notes)
    key = ["participant", "scenario"]
    got = old.table.sort_values(key)[[*key, "rating", "ood_kind"]].reset_index(drop=True)
    want = new.table[new.table["page_kind"] == "safety"].sort_values(key)
    withdrawn = [p for p, (_, _, r) in exported["who"].items() if r == "withdrawn"]
    got = got[~got["participant"].isin(withdrawn)].reset_index(drop=True)
    assert got.equals(want[[*key, "rating", "ood_kind"]].reset_index(drop=True))


def test_analyze_reads_the_exports_quality_thresholds_and_refuses_others(exported, tmp_path):
    from core.errors import PPAError
    from core.study.quality import recorded, resolve

    csv_path, json_path = exported["csv"], exported["json"]
    off = {"speeder_fraction": 0.0, "straight_line_share": 0.0}
    for src in (csv_path, json_path, exported["study"]):  # the codebook's meta, the JSON's, the config
        rec = recorded(src)
        assert rec is not None and {k: rec[0][k] for k in off} == off, src
        assert resolve(src, {"speeder_fraction": None}).straight_line_share == 0.0
        assert resolve(src, {"speeder_fraction": 0.0}).speeder_fraction == 0.0  # agrees: fine
    with pytest.raises(PPAError, match=r"--speeder-fraction 0.5 disagrees with the 0.0 the export "
                                       r"was flagged with \(.*codebook.json, from the study "
                                       r"config's \[quality\]\)"):
        resolve(csv_path, {"speeder_fraction": 0.5})
    assert main(["study", "analyze", str(csv_path), "--out", str(tmp_path / "a"),
                 "--straight-line-share", "0.9"]) == 2
    # an export that records none (written by hand, or before #28): the flags or the defaults
    bare = tmp_path / "bare.csv"
    bare.write_bytes(csv_path.read_bytes())
    assert recorded(bare) is None
    assert resolve(bare, {"speeder_fraction": 0.3}).speeder_fraction == 0.3
    assert resolve(bare, {}).straight_line_share == 1.0
