"""benchmarks/check.py: reads accepted.json, compares fake results the right way round."""

from __future__ import annotations

import json
import re
from pathlib import Path

from benchmarks.check import ACCEPTED, compare, failed, figure, last_json, main

SPEC = {"figures": {"first_frame_s": {"value": 4.0, "better": "lower", "tolerance": 0.25},
                    "click_ms_ws.median": {"value": 10.0, "better": "lower"},
                    "results.1.speedup": {"value": 2.0, "better": "higher", "tolerance": 0.1}}}


def verdicts(result: dict) -> dict[str, str]:
    return {r["figure"]: r["verdict"] for r in compare(SPEC, result, default_tol=0.5)}


def fake(first: float, click: float, speedup: float) -> dict:
    return {"first_frame_s": first, "click_ms_ws": {"median": click},
            "results": [{"speedup": 9.0}, {"speedup": speedup}]}


def test_the_accepted_file_lists_every_benchmark() -> None:
    doc = json.loads(ACCEPTED.read_text())
    scripts = {p.stem for p in ACCEPTED.parent.glob("*.py")} - {"__init__", "check"}
    assert set(doc["benchmarks"]) == scripts
    viewer = doc["benchmarks"]["viewer"]["figures"]
    assert {"first_frame_s", "server_rss_mb", "click_ms_ws.median"} <= set(viewer)
    for name, b in doc["benchmarks"].items():
        assert b["args"] is not None or b.get("note"), f"{name}: not run and no note why"


def test_figures_are_compared_the_right_way_round() -> None:
    assert figure(fake(1, 2, 3), "results.1.speedup") == 3 and figure({}, "a.b") is None
    assert set(verdicts(fake(4.9, 14.9, 1.85)).values()) == {"ok"}  # inside every tolerance
    v = verdicts(fake(5.1, 15.1, 1.79))  # just outside each, the wrong way
    assert v == {"first_frame_s": "WORSE", "click_ms_ws.median": "WORSE", "results.1.speedup": "WORSE"}
    v = verdicts(fake(2.0, 4.0, 2.5))  # far better: never a failure, worth accepting
    assert set(v.values()) == {"better"} and not failed(compare(SPEC, fake(2.0, 4.0, 2.5), 0.5))
    rows = compare(SPEC, {"first_frame_s": 4.0}, 0.5)  # a figure the run did not give fails
    assert failed(rows) and {r["verdict"] for r in rows} == {"ok", "missing"}
    assert [r["ratio"] for r in compare(SPEC, fake(6.0, 10.0, 1.0), 0.5)] == [1.5, 1.0, 0.5]


def test_the_command_compares_a_saved_result_and_sets_the_exit_code(tmp_path: Path, capsys) -> None:
    acc = tmp_path / "accepted.json"
    acc.write_text(json.dumps({"tolerance": 0.2, "benchmarks": {"viewer": {"args": ["--n", "1"], **SPEC}}}))
    good, bad = tmp_path / "good.json", tmp_path / "bad.json"
    good.write_text(json.dumps(fake(4.1, 10.0, 2.0)))
    bad.write_text(json.dumps(fake(8.0, 10.0, 2.0)))
    assert main(["--accepted", str(acc), "--result", f"viewer={good}"]) == 0
    assert main(["--accepted", str(acc), "--result", f"viewer={bad}"]) == 1
    out = capsys.readouterr().out
    assert re.search(r"first_frame_s +8 +accepted +4 +ratio +2 .*WORSE", out)
    assert main(["--accepted", str(acc), "--only", "nope"]) == 2
    assert main(["--accepted", str(acc), "--result", f"viewer={bad}", "--accept"]) == 0
    assert json.loads(acc.read_text())["benchmarks"]["viewer"]["figures"]["first_frame_s"]["value"] == 8.0


def test_the_last_json_object_is_read_after_progress_lines() -> None:
    assert last_json('epoch 1\n{"a": 1}\nmore\n{\n  "b": {"c": 2}\n}\n') == {"b": {"c": 2}}
