"""What the trust issue's tables have, and what they still need (``docs/backlog.sh``'s work).

::

    python -m core.bench.backlog [--docs docs] [--runs runs/tables] [--json]
    python -m core.bench.backlog --finished RUN METHOD TRAININGS EPISODES
    python -m core.bench.backlog --harvest   # copy finished cells into docs/runs, regenerate
    python -m core.bench.backlog --fit-seeds RUN 15   # cache RUN's discovery seeds 14 .. 1

For every env of ``docs/runs`` and every method the tables hold at the full protocol (5
trainings x 30 episodes), one line: the committed cell's protocol (``docs/runs/<slug>/eval``),
and what the env's run (``RUNS/<slug>``) has finished towards 5 x 30 (stored trainings in
``RUN/eval/<method>.parts/`` at 30 episodes, and discovery seeds in ``RUN/discovery_seeds/``:
PPA needs seeds 0..4, ppa-stable 0..14). Then, per env, whether ``docs/quality/<slug>.json``
is the one the issue asks for: the same dataset sha256 as ``eval/ppa.json``, a clean commit,
at least 100 random draws, stability over at least 5 seeds, a ppa-stable source of the
present vote design (:func:`core.pwnet.sources.ppa_stable.design`; a ppa-stable evaluation
of another design is not finished either).

Nothing is run or written; the exit status is 0 when nothing is left, else 1.

``--finished`` answers one question for ``docs/reproduce.sh``: is ``RUN/eval/METHOD.json``
already that evaluation (exit 0) or must it run (exit 1)? ``ppa evaluate`` deletes its stored
trainings once it writes the JSON, so without this a resumed backlog would redo every method it
had finished.

``--harvest`` copies every evaluation the runs finished at 5 x 30 on the tables' dataset
(``RUNS/<slug>/eval/<method>.json``) into ``docs/runs/<slug>/eval/`` (temp file, then rename)
and regenerates ``docs/results.md``, ``docs/results.csv`` and the README's summary: what a
session commits of a backlog still running.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

from core.bench.table import FULL_PROTOCOL

#: Methods every env's table needs; VIPER also on envs whose datasets keep the observations.
METHODS = ("blackbox", "ppa", "ppa-stable", "heuristic", "kmeans", "learned", "random")
PIXEL_ENVS = ("ALE-Pong-v5", "CarRacing-v3")
#: Discovery seeds a method's five trainings use (ppa: seed t; ppa-stable: 3t .. 3t+2).
SEEDS_NEEDED = {"ppa": 5, "ppa-stable": 15}
MIN_DRAWS, MIN_STABILITY_SEEDS = 100, 5


def _read(path: Path) -> dict[str, Any] | None:
    try:
        doc = json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError):
        return None
    return doc if isinstance(doc, dict) else None


def methods_for(slug: str) -> tuple[str, ...]:
    """The methods ``slug``'s table needs (no VIPER on the pixel envs)."""
    return METHODS if slug in PIXEL_ENVS else (*METHODS, "viper")


def committed(docs_env: Path, method: str) -> tuple[int, int] | None:
    """(trainings, episodes per training) of the committed cell, ``None`` when absent."""
    doc = _read(docs_env / "eval" / f"{method}.json")
    if doc is None or not doc.get("trainings"):
        return None
    tr = doc["trainings"]
    return len(tr), min(len(t.get("returns", [])) for t in tr)  # as the tables count it


def stored(run: Path, method: str, episodes: int = FULL_PROTOCOL[1]) -> int:
    """Trainings ``0..4`` of ``method`` finished in ``run`` at ``episodes`` episodes."""
    n = 0
    for t in range(FULL_PROTOCOL[0]):
        doc = _read(run / "eval" / f"{method}.parts" / f"training={t}.json")
        if doc and (doc.get("settings") or {}).get("episodes") == episodes:
            n += 1
    return n


def seeds_cached(run: Path) -> int:
    """Discovery seeds the run has: ``RUN/discovery`` (seed 0) and the cached refits."""
    own = 1 if (run / "discovery" / "prototypes.json").exists() else 0
    return own + len(list((run / "discovery_seeds").glob("seed=*.json")))


def dataset_shas(doc: dict[str, Any] | None) -> set[str]:
    """The dataset sha256s a result's trainings record (``prototype_set.dataset.sha256``)."""
    return {t["prototype_set"]["dataset"]["sha256"] for t in (doc or {}).get("trainings", [])
            if t.get("prototype_set")}


def _present_design(doc: dict[str, Any] | None) -> bool:
    """Every training of a ppa-stable result has the present vote design."""
    from core.pwnet.sources.ppa_stable import design, designs_of

    return designs_of(doc) == {design()}


def run_sha(run: Path) -> str | None:
    """The sha256 of the run's dataset, ``None`` without a readable one."""
    from core.data.dataset import dataset_sha256

    try:
        return dataset_sha256(run / "dataset")
    except (OSError, ValueError):
        return None


def finished(run: Path, method: str, trainings: int, episodes: int,
             result: Path | None = None, sha: str | None = None) -> bool:
    """``RUN/eval/<method>.json`` (or ``result``, e.g. the tables' committed cell) holds
    ``trainings`` x ``episodes`` on the run's present dataset (sha256 ``sha``, hashed here when
    not given; and, for ppa and ppa-stable, its present discovery config): nothing to re-run."""
    doc = _read(result if result is not None else run / "eval" / f"{method}.json")
    if doc is None or doc.get("method") != method or not doc.get("trainings"):
        return False
    tr = doc["trainings"]
    if len(tr) != trainings or any(len(t.get("returns", [])) != episodes for t in tr):
        return False
    sha = sha or run_sha(run)
    if sha is None or not dataset_shas(doc) <= {sha}:
        return False
    if method == "ppa-stable" and not _present_design(doc):
        return False  # another vote design's result: rerun with the present one
    if method in ("ppa", "ppa-stable"):
        disc = _read(run / "discovery" / "config.json") or {}
        return doc.get("discovery") == disc.get("config")
    return True


def harvest(docs: Path, runs: Path) -> list[Path]:
    """Copy each finished 5 x 30 evaluation of ``runs`` whose dataset is the tables' into
    ``docs/runs/<slug>/eval/``; the files written (one that is already there is skipped)."""
    from core.bench.tables_check import tables_dataset
    from core.io import atomic_write_text

    out = []
    for env in sorted(p for p in (docs / "runs").iterdir() if (p / "eval").is_dir()):
        run = runs / env.name
        want, sha = tables_dataset(env), run_sha(run)
        for m in methods_for(env.name):
            src, dst = run / "eval" / f"{m}.json", env / "eval" / f"{m}.json"
            if not finished(run, m, *FULL_PROTOCOL, sha=sha):
                continue
            if want and not dataset_shas(_read(src)) <= want:
                continue  # another dataset than the tables': not theirs to replace
            text = src.read_text()
            if dst.exists() and dst.read_text() == text:
                continue
            atomic_write_text(dst, text)
            out.append(dst)
    return out


def quality_gaps(docs: Path, slug: str) -> list[str]:
    """What ``docs/quality/<slug>.json`` lacks of the issue's "must show" (empty: nothing)."""
    q = _read(docs / "quality" / f"{slug}.json")
    if q is None:
        return ["no quality JSON"]
    gaps = []
    want = dataset_shas(_read(docs / "runs" / slug / "eval" / "ppa.json"))
    have = (q.get("dataset") or {}).get("sha256")
    if not have or {have} != want:
        gaps.append("not the tables' dataset")
    if q.get("clean_tree") is not True:
        gaps.append("not from a clean tree")
    if int((q.get("random_draws") or {}).get("draws", 1)) < MIN_DRAWS:
        gaps.append(f"fewer than {MIN_DRAWS} random draws")
    seeds = ((q.get("sources") or {}).get("ppa") or {}).get("stability", {}).get("seeds", 0)
    if int(seeds) < MIN_STABILITY_SEEDS:
        gaps.append(f"ppa stability over {seeds} seeds (< {MIN_STABILITY_SEEDS})")
    from core.pwnet.sources.ppa_stable import design, quality_design

    if "ppa-stable" not in (q.get("sources") or {}):
        gaps.append("no ppa-stable source")
    elif quality_design(q) != design():
        gaps.append(f"ppa-stable of design {quality_design(q) or 'unrecorded'} (now {design()})")
    return gaps


def report(docs: Path, runs: Path) -> dict[str, Any]:
    """Per env: each method's committed protocol and stored trainings, seeds, quality gaps."""
    out: dict[str, Any] = {}
    for env in sorted(p for p in (docs / "runs").iterdir() if (p / "eval").is_dir()):
        slug, run = env.name, runs / env.name
        sha = run_sha(run)  # hashed once per env, not per method
        cells = {}
        for m in methods_for(slug):
            c = committed(env, m)
            cells[m] = {"committed": None if c is None else f"{c[0]} × {c[1]}",
                        "full": c == FULL_PROTOCOL, "stored": stored(run, m),
                        "finished_in_run": sha is not None and finished(run, m, *FULL_PROTOCOL,
                                                                        sha=sha)}
        out[slug] = {"run": str(run), "run_exists": run.is_dir(), "cells": cells,
                     "discovery_seeds": seeds_cached(run) if run.is_dir() else 0,
                     "quality_gaps": quality_gaps(docs, slug)}
    return out


def render(rep: dict[str, Any]) -> str:
    """The report as text: a line per env and method, then what is left in all."""
    lines, left = [], 0
    for slug, e in rep.items():
        where = e["run"] if e["run_exists"] else f"{e['run']} (not made yet)"
        lines.append(f"{slug}  run {where}, discovery seeds cached {e['discovery_seeds']}")
        for m, c in e["cells"].items():
            need = SEEDS_NEEDED.get(m)
            seeds = f", needs seeds 0..{need - 1}" if need and not c["full"] else ""
            state = ("done" if c["full"] else
                     "finished in the run: --harvest copies it" if c.get("finished_in_run") else
                     f"{c['stored']}/5 trainings stored at 30 episodes{seeds}")
            left += not c["full"]
            lines.append(f"  {m:<11} committed {c['committed'] or '-':<7} {state}")
        gaps = e["quality_gaps"]
        left += bool(gaps)
        lines.append(f"  quality     {'done' if not gaps else '; '.join(gaps)}")
    lines.append(f"{left} item(s) left" if left else "nothing left")
    return "\n".join(lines)


def fit_seeds(run: Path, n: int) -> list[int]:
    """Fit and cache discovery seeds ``n-1 .. 1`` of ``run`` (:func:`core.pwnet.sources.ppa.
    for_seed`, the very cache ``ppa evaluate`` and ``ppa quality`` read), highest first, so a
    ``ppa evaluate`` working upwards on the same run meets this in the middle; the seeds fitted
    here (those already cached are skipped)."""
    import time

    from core.pwnet.sources.ppa import for_seed
    from core.pwnet.task import load_task

    task = load_task(run)
    fitted = []
    for s in range(n - 1, 0, -1):
        t0 = time.perf_counter()
        _, where = for_seed(task, s)
        if where["discovery_from"] == "fitted":
            fitted.append(s)
            print(f"{run}: discovery seed {s} fitted in {time.perf_counter() - t0:.0f} s", flush=True)
    return fitted


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m core.bench.backlog", description=__doc__.splitlines()[0])
    ap.add_argument("--docs", type=Path, default=Path("docs"), help="holds runs/ and quality/")
    ap.add_argument("--runs", type=Path, default=Path("runs/tables"),
                    help="where docs/backlog.sh keeps each env's run")
    ap.add_argument("--json", action="store_true", help="print the report as JSON")
    ap.add_argument("--finished", nargs=4, metavar=("RUN", "METHOD", "TRAININGS", "EPISODES"),
                    help="exit 0 when RUN/eval/METHOD.json is already that evaluation, else 1")
    ap.add_argument("--or-tables", type=Path, metavar="TABLES",
                    help="with --finished: also exit 0 when TABLES/eval/METHOD.json (docs/runs/"
                         "<slug>) is that evaluation on the run's dataset")
    ap.add_argument("--harvest", action="store_true",
                    help="copy the runs' finished 5 x 30 evaluations into DOCS/runs and "
                         "regenerate docs/results.md, docs/results.csv and the README summary")
    ap.add_argument("--fit-seeds", nargs=2, metavar=("RUN", "N"),
                    help="fit and cache discovery seeds N-1 .. 1 of RUN (the cache ppa evaluate "
                         "and ppa quality read), highest first: another lane's head start")
    args = ap.parse_args(argv)
    if args.fit_seeds:
        run, n = Path(args.fit_seeds[0]), args.fit_seeds[1]
        if not n.isdigit() or int(n) < 1 or not (run / "discovery" / "config.json").exists():
            print(f"error: --fit-seeds needs a run with a discovery ({run}/discovery/config.json)"
                  f" and a positive seed count N, got {run} {n!r}", file=sys.stderr)
            return 2
        fit_seeds(run, int(n))
        return 0
    if args.finished:
        run, method, t, e = args.finished
        try:
            t_n, e_n = int(t), int(e)
        except ValueError:
            print(f"error: --finished TRAININGS and EPISODES must be integers, got {t!r} {e!r}",
                  file=sys.stderr)
            return 2
        sha = run_sha(Path(run))  # once, for both places a finished result may be
        done = sha is not None and (finished(Path(run), method, t_n, e_n, sha=sha) or (
            args.or_tables is not None and finished(Path(run), method, t_n, e_n,
                                                    args.or_tables / "eval" / f"{method}.json",
                                                    sha=sha)))
        return 0 if done else 1
    if not (args.docs / "runs").is_dir():
        print(f"error: {args.docs}/runs is not a folder (expected the tables' stored results)",
              file=sys.stderr)
        return 2
    if args.harvest:
        from core.bench import results_doc

        for path in harvest(args.docs, args.runs):
            print(f"harvested {path}")
        return results_doc.main([])
    rep = report(args.docs, args.runs)
    print(json.dumps(rep, indent=2) if args.json else render(rep))
    done = all(c["full"] for e in rep.values() for c in e["cells"].values()) and not any(
        e["quality_gaps"] for e in rep.values())
    return 0 if done else 1


if __name__ == "__main__":
    sys.exit(main())
