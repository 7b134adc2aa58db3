"""Re-run the benchmarks and compare each headline figure with its accepted value.

``benchmarks/accepted.json`` keeps, per benchmark of ``benchmarks/``, the command-line
arguments it is run with, and per figure (a dotted path into its JSON: ``click_ms_ws.median``,
``results.0.speedup``) the last accepted value, which way is better, and the tolerance: a
figure is *worse* when it is off its accepted value, the wrong way, by more than that share
(``lower`` is better: measured > accepted * (1 + tol); ``higher``: measured < accepted * (1 - tol)).
A benchmark whose ``args`` is ``null`` is listed but not run (too long for this check; its note
says why). Prints one line per figure (measured, accepted, ratio, verdict) and the load
average around each run (the machine may be shared: timings are only comparable on the same
load; memory figures are not load-dependent). Exit code 1 when any figure is worse.

Usage::

    python -m benchmarks.check                      # every benchmark with args
    python -m benchmarks.check --only viewer        # one of them
    python -m benchmarks.check --only viewer --result viewer=/tmp/viewer.json   # compare a saved result
    python -m benchmarks.check --only viewer --accept   # run, then record the figures as accepted
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
ACCEPTED = ROOT / "benchmarks" / "accepted.json"


def figure(result: dict, path: str) -> Any:
    """The value at dotted ``path`` in ``result`` (integers index lists); ``None`` if absent."""
    cur: Any = result
    for part in path.split("."):
        if isinstance(cur, list) and part.isdigit() and int(part) < len(cur):
            cur = cur[int(part)]
        elif isinstance(cur, dict) and part in cur:
            cur = cur[part]
        else:
            return None
    return cur


def compare(spec: dict, result: dict, default_tol: float) -> list[dict]:
    """One row per figure of a benchmark's ``spec``: measured, accepted, ratio, verdict.

    Verdicts: ``ok``, ``better`` (by more than the tolerance: worth accepting), ``WORSE``,
    ``missing`` (the result has no such figure: counts as worse), ``new`` (no accepted value).
    """
    rows = []
    for path, f in spec["figures"].items():
        tol = float(f.get("tolerance", default_tol))
        acc, got = f.get("value"), figure(result, path)
        row = {"figure": path, "measured": got, "accepted": acc, "tolerance": tol,
               "better": f.get("better", "lower"), "ratio": None}
        if not isinstance(got, int | float) or isinstance(got, bool):
            row["verdict"] = "missing"
        elif acc is None:
            row["verdict"] = "new"
        else:
            ratio = got / acc if acc else float("inf") if got else 1.0
            row["ratio"] = round(ratio, 3)
            lower = row["better"] == "lower"
            if (ratio > 1 + tol) if lower else (ratio < 1 - tol):
                row["verdict"] = "WORSE"
            elif (ratio < 1 - tol) if lower else (ratio > 1 + tol):
                row["verdict"] = "better"
            else:
                row["verdict"] = "ok"
        rows.append(row)
    return rows


def failed(rows: list[dict]) -> bool:
    return any(r["verdict"] in ("WORSE", "missing") for r in rows)


def last_json(text: str) -> dict:
    """The last JSON object a benchmark printed (some print progress lines first)."""
    lines = text.splitlines()
    for i in range(len(lines) - 1, -1, -1):
        if lines[i].startswith("{"):
            try:
                return json.loads("\n".join(lines[i:]))
            except json.JSONDecodeError:
                continue
    raise ValueError("no JSON object in the benchmark's output")


def run(name: str, args: list[str], timeout: float) -> dict:
    out = subprocess.run([sys.executable, "-m", f"benchmarks.{name}", *args], cwd=ROOT,
                         capture_output=True, text=True, timeout=timeout)
    if out.returncode != 0:
        raise RuntimeError(f"benchmarks.{name} exited {out.returncode}:\n{out.stderr[-2000:]}")
    return last_json(out.stdout)


def fmt(v: Any) -> str:
    return "—" if v is None else f"{v:g}" if isinstance(v, int | float) else str(v)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--only", nargs="+", default=None, help="benchmark names (default: all runnable)")
    ap.add_argument("--result", nargs="+", default=[], metavar="NAME=JSON",
                    help="compare a saved result instead of running that benchmark")
    ap.add_argument("--accepted", type=Path, default=ACCEPTED)
    ap.add_argument("--accept", action="store_true", help="write the measured figures as accepted")
    ap.add_argument("--timeout", type=float, default=1800.0, help="seconds per benchmark")
    a = ap.parse_args(argv)
    doc = json.loads(a.accepted.read_text())
    default_tol = float(doc.get("tolerance", 0.2))
    saved = dict(r.split("=", 1) for r in a.result)
    names = a.only or list(doc["benchmarks"])
    unknown = [n for n in names if n not in doc["benchmarks"]]
    if unknown:
        print(f"unknown benchmark(s) {unknown}; {a.accepted} has {sorted(doc['benchmarks'])}")
        return 2
    bad = False
    for name in names:
        spec = doc["benchmarks"][name]
        if name not in saved and spec.get("args") is None:
            print(f"{name}: not run here ({spec.get('note', 'no args')})")
            continue
        load0 = os.getloadavg()[0]
        if name in saved:
            result = json.loads(Path(saved[name]).read_text())
        else:
            try:
                result = run(name, spec["args"], a.timeout)
            except (RuntimeError, ValueError, subprocess.TimeoutExpired) as e:
                print(f"{name}: FAILED to run: {e}")
                bad = True
                continue
        load1 = os.getloadavg()[0]
        rows = compare(spec, result, default_tol)
        how = f"saved result {saved[name]}" if name in saved else " ".join(spec["args"])
        print(f"{name} ({how}; load average "
              f"{load0:.1f} -> {load1:.1f} on {os.cpu_count()} CPUs)")
        for r in rows:
            print(f"  {r['figure']:28s} {fmt(r['measured']):>10s}  accepted {fmt(r['accepted']):>10s}"
                  f"  ratio {fmt(r['ratio']):>6s}  ({r['better']} is better, tolerance "
                  f"{r['tolerance']:.0%})  {r['verdict']}")
        bad |= failed(rows)
        if a.accept:
            for r in rows:
                if isinstance(r["measured"], int | float):
                    spec["figures"][r["figure"]]["value"] = r["measured"]
            a.accepted.write_text(json.dumps(doc, indent=2, ensure_ascii=False) + "\n")
    return 1 if bad and not a.accept else 0


if __name__ == "__main__":
    sys.exit(main())
