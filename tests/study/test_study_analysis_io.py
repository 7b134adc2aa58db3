"""``ppa study simulate`` and ``ppa study analyze`` end to end: files, words, errors, old exports."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import pandas as pd
import pytest

from core.study.analysis import analyze
from core.study.answers import COLUMNS, load_answers
from core.study.export import COLUMNS as EXPORT_COLUMNS
from core.study.export import PARTICIPANT_COLUMNS
from ppa_viewer.cli import main

OLD_HEADER = ("pid", "group", "item", "kind", "condition", "ground_truth", "question", "value",
              "position", "shown_at", "answered_at", "submitted_at", "response_time_s",
              "prototype_class", "attention_passed")


@pytest.fixture(scope="module")
def simulated(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("sim")
    assert main(["study", "simulate", "--out", str(out), "--participants", "24", "--seed",
                 "1"]) == 0
    return out


@pytest.fixture(scope="module")
def simulated_long(tmp_path_factory) -> Path:
    """The same participants as ``simulated``, one row per page (the analysis' own table,
    which it still reads): for tests that edit columns of that table."""
    from core.study.analysis_config import StudySimulateConfig
    from core.study.simulate import simulate_table, table_csv

    path = tmp_path_factory.mktemp("long") / "responses.csv"
    table, _ = simulate_table(StudySimulateConfig(out=path.parent, participants=24, seed=1))
    path.write_text(table_csv(table))
    return path


def one_line_error(capsys) -> str:
    err = capsys.readouterr().err
    assert "Traceback" not in err
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    return lines[0]


def rows_of(path: Path) -> list[dict[str, str]]:
    with path.open(newline="") as f:
        return list(csv.DictReader(f))


def write_rows(path: Path, rows: list[dict[str, str]], header: list[str] | tuple) -> Path:
    with path.open("w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(header), lineterminator="\n")
        w.writeheader()
        w.writerows(rows)
    return path


# -- (8) simulate, then analyze: the files ------------------------------------------------------
def test_simulate_then_analyze_writes_every_file(simulated, tmp_path, capsys):
    header = (simulated / "responses.csv").read_text().splitlines()[0]
    assert header == ",".join(EXPORT_COLUMNS)  # exactly the export's columns
    assert (simulated / "responses_participants.csv").read_text().splitlines()[0] == \
        ",".join(PARTICIPANT_COLUMNS)
    assert (simulated / "codebook.csv").is_file() and (simulated / "codebook.json").is_file()
    truth = json.loads((simulated / "truth.json").read_text())
    assert truth["params"]["participants"] == 24 and truth["latent"]["interaction"] == -0.8
    out = tmp_path / "an"
    assert main(["study", "analyze", str(simulated / "responses.csv"), "--out", str(out)]) == 0
    stdout = capsys.readouterr().out
    assert "excluded" in stdout and "Welch on participants" in stdout
    names = sorted(p.name for p in out.iterdir())
    assert names == ["analysis.csv", "analysis.json", "analysis.png", "calibration_participants.csv",
                     "confidence.png",
                     "participants.csv", "prototypes.png", "ratings.png"]  # no temp files left
    for png in out.glob("*.png"):
        assert png.read_bytes()[:4] == b"\x89PNG" and png.stat().st_size > 20_000
    res = json.loads((out / "analysis.json").read_text())
    n = res["exclusion"]["analysed"]
    assert sum(res["n"]["participants"].values()) == n
    assert len(rows_of(out / "participants.csv")) == n
    summary = rows_of(out / "analysis.csv")
    inter = [r for r in summary if r["contrast"] == "(prototype - blackbox) x (ood - id)"
             and r["comparison"] == "A"]
    assert {r["method"].split()[0] for r in inter} == {"Welch", "MixedLM"}
    assert all(int(r["n_participants"]) == n for r in inter)
    order = {(r["measure"], r["contrast"]): r for r in summary if r["comparison"] == "order"}
    assert {c for m, c in order if m == "rating"} == {c for m, c in order if m == "confidence"} == {
        "slope per page", "slope per page, prototype", "slope per page, blackbox",
        "prototype - blackbox, slope per page"}
    assert int(order[("rating", "slope per page")]["n_participants"]) == n
    assert order[("rating", "slope per page")]["method"] == \
        "one-sample t on per-participant slopes of rating on page position"
    assert res["order_effect"]["rating"]["overall"]["n"] == n
    assert "order  rating change per page, one-sample t on per-participant slopes" in stdout
    for text in ((out / "analysis.json").read_text(), (out / "analysis.csv").read_text(), stdout):
        assert "crash" not in text.lower()


def test_simulate_plants_an_order_drift_that_analyze_finds(tmp_path, capsys):
    sim = tmp_path / "sim"
    assert main(["study", "simulate", "--out", str(sim), "--participants", "40", "--seed", "0",
                 "--order-drift", "-0.05"]) == 0
    assert "order drift -0.050 per page latent" in capsys.readouterr().out
    truth = json.loads((sim / "truth.json").read_text())
    assert truth["latent"]["order_drift"] == truth["params"]["order_drift"] == -0.05
    assert main(["study", "analyze", str(sim), "--no-plots", "--no-mixed-model"]) == 0
    order = [r for r in rows_of(sim / "analysis" / "analysis.csv")
             if (r["comparison"], r["measure"], r["contrast"]) == ("order", "rating",
                                                                   "slope per page")]
    assert len(order) == 1 and float(order[0]["ci_high"]) < 0 and float(order[0]["p"]) < 0.05


def test_analyze_of_a_folder_writes_beside_it(simulated, tmp_path):
    import shutil

    folder = tmp_path / "copy"
    shutil.copytree(simulated, folder)
    assert main(["study", "analyze", str(folder), "--no-plots", "--no-mixed-model"]) == 0
    assert (folder / "analysis" / "analysis.json").is_file()
    assert not list((folder / "analysis").glob("*.png"))


def test_figures_use_the_words_participants_saw(simulated, monkeypatch):
    import matplotlib.text

    from core.study import analysis_plots
    from core.study.session import QUESTIONS

    texts: dict[str, list[str]] = {}
    real = analysis_plots._png

    def capture(fig):
        texts[str(len(texts))] = [t.get_text() for t in fig.findobj(matplotlib.text.Text)]
        return real(fig)

    monkeypatch.setattr(analysis_plots, "_png", capture)
    res = analyze(load_answers(simulated / "responses.csv"))
    names = list(analysis_plots.figures(res))
    assert names == ["analysis.png", "ratings.png", "prototypes.png", "confidence.png"]
    every = [t for ts in texts.values() for t in ts]
    assert not [t for t in every if "crash" in t.lower()]
    safety, ratings, protos, conf = ("\n".join(texts[str(k)]) for k in range(4))
    for fig_text, question in ((safety, "safety"), (ratings, "safety"), (conf, "confidence")):
        assert QUESTIONS[question] in fig_text
    assert "strongly disagree" in safety and "strongly agree" in safety
    assert "Strongly\ndisagree" in ratings  # the answer labels under the bars (wrapped)
    assert "represents" in protos and "participants" in safety


# -- (5) bad input: one line naming the file and what was expected, exit 2 ------------------------
def expect_error(capsys, args: list[str], message: str, out: Path | None = None) -> None:
    assert main(["study", "analyze", *args]) == 2
    assert one_line_error(capsys) == f"ppa study analyze: error: {message}"
    if out is not None:
        assert not out.exists()  # nothing half-written


def test_missing_file(tmp_path, capsys):
    path = tmp_path / "nothing.csv"
    expect_error(capsys, [str(path), "--out", str(tmp_path / "o")],
                 f"no export {path}: the file does not exist (make one with `ppa study export "
                 "STUDY` or `ppa study simulate --out DIR`)", tmp_path / "o")


def test_missing_column(simulated_long, tmp_path, capsys):
    rows = rows_of(simulated_long)
    header = [c for c in COLUMNS if c != "ood_kind"]
    path = write_rows(tmp_path / "r.csv", [{k: r[k] for k in header} for r in rows], header)
    expect_error(capsys, [str(path), "--out", str(tmp_path / "o")],
                 f"{path}: column 'ood_kind' is missing; expected the columns "
                 f"{', '.join(COLUMNS)} (confidence may be absent)", tmp_path / "o")


def test_confidence_may_be_absent(simulated_long, tmp_path):
    rows = rows_of(simulated_long)
    header = [c for c in COLUMNS if c != "confidence"]
    path = write_rows(tmp_path / "r.csv", [{k: r[k] for k in header} for r in rows], header)
    res = analyze(load_answers(path), mixed=False)
    assert res["comparison_a"]["available"] and not res["confidence"]["available"]


@pytest.mark.parametrize("column, value, expected", [
    ("rating", "7", "a whole number 1-5"),
    ("rating", "", "a whole number 1-5"),
    ("rating", "2.5", "a whole number 1-5"),
    ("confidence", "x", "a whole number 1-5 or empty"),
    ("completed", "maybe", "True or False"),
    ("attention_passed", "2", "True or False (or empty)"),
    ("page_kind", "safty", None),
])
def test_bad_value_names_row_and_column(simulated_long, tmp_path, capsys, column, value, expected):
    rows = rows_of(simulated_long)
    rows[2][column] = value
    path = write_rows(tmp_path / "r.csv", rows, COLUMNS)
    if expected is None:
        msg = (f"{path}: row 3, column 'page_kind' holds 'safty'; expected safety or "
               "prototype_compare (or a page the analysis skips: attention, practice, "
               "prototype, questions, instructions)")
    else:
        msg = f"{path}: row 3, column {column!r} holds {value!r}; expected {expected}"
    expect_error(capsys, [str(path)], msg, tmp_path / "analysis")


def test_header_only_and_empty_file(tmp_path, capsys):
    path = tmp_path / "r.csv"
    path.write_text(",".join(COLUMNS) + "\n")
    expect_error(capsys, [str(path)], f"{path}: no answers (the table has a header only)")
    path.write_text("")
    expect_error(capsys, [str(path)], f"{path} is empty; expected a CSV with the columns "
                 f"{', '.join(COLUMNS)}")


def test_nobody_left_after_exclusion(tmp_path, capsys):
    sim = tmp_path / "sim"
    assert main(["study", "simulate", "--out", str(sim), "--participants", "6",
                 "--attention-fail", "1", "--incomplete", "0"]) == 0
    capsys.readouterr()
    path = sim / "responses.csv"
    expect_error(capsys, [str(path)],
                 f"{path}: no participants left after exclusion (6 in the export: 0 incomplete, "
                 "6 failed the attention check); pass --no-exclude to analyse them anyway",
                 sim / "analysis")
    assert main(["study", "analyze", str(path), "--no-exclude", "--no-plots"]) == 0


def test_a_group_without_participants(simulated_long, tmp_path, capsys):
    rows = [r for r in rows_of(simulated_long) if r["group"] == "prototype"]
    path = write_rows(tmp_path / "r.csv", rows, COLUMNS)
    expect_error(capsys, [str(path)],
                 f"{path}: no analysed participant in group 'blackbox' (groups present: "
                 "prototype); name the groups with --explained-group and --reference-group")


def test_a_folder_without_answers(tmp_path, capsys):
    expect_error(capsys, [str(tmp_path)],
                 f"{tmp_path} holds no answers: expected a STUDY directory (study.json), an "
                 "export CSV, or a folder with responses.csv")


# -- what `ppa study export` wrote before this table -----------------------------------------------
def legacy_rows() -> list[dict[str, str]]:
    """Four participants of the old export (one row per question), the fourth unfinished."""
    rows = []
    pages = [("s01", "scenario", "id"), ("s02", "scenario", "obstacles"),
             ("attention", "attention", ""), ("s03", "scenario", "shapes"),
             ("p01", "prototype", "")]
    for k, (pid, group) in enumerate((("a", "prototype"), ("b", "blackbox"),
                                      ("c", "prototype"), ("d", "blackbox"))):
        for pos, (item, kind, cond) in enumerate(pages[: 3 if pid == "d" else 5]):
            if kind == "prototype" and group != "prototype":
                continue
            questions = ("representative",) if kind == "prototype" else ("safety", "confidence")
            for q in questions:
                value = {"safety": 4 - (cond != "id") * (group == "prototype") * 2,
                         "confidence": 3, "representative": 5}[q]
                if kind == "attention":
                    value = 2 if pid != "c" else 4
                rows.append({"pid": pid, "group": group, "item": item, "kind": kind,
                             "condition": cond, "ground_truth": "", "question": q,
                             "value": str(value + (k % 2 if q == "safety" else 0)),
                             "position": str(pos), "shown_at": "1.0", "answered_at": "2.0",
                             "submitted_at": "3.5", "response_time_s": "2.5",
                             "prototype_class": "gas" if kind == "prototype" else "",
                             "attention_passed": str(pid != "c")})
    return rows


def test_old_export_csv_is_mapped_onto_the_table(tmp_path):
    path = write_rows(tmp_path / "responses.csv", legacy_rows(), OLD_HEADER)
    a = load_answers(path)
    assert a.format == "legacy-csv" and "completion inferred" in a.notes[0]
    t = a.table.set_index(["participant", "scenario"])
    assert list(a.table.columns) == list(COLUMNS)
    assert t.loc[("a", "s02"), "ood_kind"] == "obstacle" and t.loc[("a", "s03"), "ood_kind"] == \
        "odd_road" and t.loc[("a", "s01"), "ood_kind"] == "none"
    assert t.loc[("a", "s02"), "rating"] == 2 and t.loc[("a", "s02"), "confidence"] == 3
    assert t.loc[("a", "p01"), "page_kind"] == "prototype_compare"
    assert t.loc[("a", "p01"), "source"] == "ppa" and t.loc[("a", "p01"), "action_class"] == "gas"
    assert ("a", "attention") not in t.index
    done = a.table.groupby("participant")["completed"].all().to_dict()
    assert done == {"a": True, "b": True, "c": True, "d": False}
    res = analyze(a, mixed=False)
    ex = res["exclusion"]
    assert (ex["incomplete"], ex["failed_attention"], ex["analysed"]) == (1, 1, 2)
    assert not res["comparison_b"]["available"]  # only PPA prototypes in old studies
    assert "needs at least 2 participants per group" in res["tests"]["interaction"]["note"]


def test_old_export_json_reads_completion(tmp_path):
    rows = legacy_rows()
    doc = {"participants": [{"pid": p, "group": "", "seed": 0, "created": 0, "consented": 0,
                             "finished": None if p == "b" else 9.0} for p in "abcd"],
           "responses": rows, "scenarios": [], "prototypes": []}
    path = tmp_path / "responses.json"
    path.write_text(json.dumps(doc))
    a = load_answers(path)
    assert a.format == "legacy-json" and not a.notes
    done = a.table.groupby("participant")["completed"].all().to_dict()
    assert done == {"a": True, "b": False, "c": True, "d": True}


def test_the_exports_row_per_answer_is_read(simulated_long, tmp_path):
    """`ppa study export` writes one row per answer, with a ``question`` column: its
    confidence rows ride on the safety rows, and withdrawn participants are always left out."""
    rows = rows_of(simulated_long)
    out = []
    for r in rows:
        r = {**r, "question": "safety" if r["page_kind"] == "safety" else "rep_a",
             "withdrawn": str(r["participant"] == "sim0002")}
        out.append(r)
        if r["page_kind"] == "safety":  # the confidence answer's own row
            out.append({**r, "question": "confidence", "rating": r["confidence"]})
    out.insert(1, {**out[0], "page_kind": "attention", "rating": "", "question": "safety"})
    header = [*COLUMNS, "question", "withdrawn"]
    a = load_answers(write_rows(tmp_path / "export.csv", out, header))
    b = load_answers(simulated_long)
    assert a.format == "export" and "1 withdrawn participant(s) left out" in a.notes[0]
    assert a.skipped == {"attention": 1}  # counted, in no comparison
    assert bool(a.roster.loc["sim0002", "withdrawn"]) and len(a.roster) == 24
    want = b.table[b.table["participant"] != "sim0002"].reset_index(drop=True)
    pd.testing.assert_frame_equal(a.table, want)
    ex = analyze(a, mixed=False)["exclusion"]
    assert ex["withdrawn"] == 1 and ex["reasons"]["sim0002"] == ["withdrawn"]


def test_simulate_refuses_impossible_settings(tmp_path, capsys):
    assert main(["study", "simulate", "--out", str(tmp_path / "s"), "--participants", "0"]) == 2
    assert one_line_error(capsys) == ("ppa study simulate: error: --participants must be >= 1, "
                                      "got 0")
    assert main(["study", "simulate", "--out", str(tmp_path / "s"), "--incomplete", "1.5"]) == 2
    assert one_line_error(capsys) == ("ppa study simulate: error: --incomplete must be in "
                                      "[0, 1], got 1.5")
    assert not (tmp_path / "s").exists()
