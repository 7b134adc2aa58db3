"""Is a run the one the committed tables were made from? (``docs/reproduce.sh``, ``docs/quality.sh``)

``docs/runs/<slug>/`` keeps what the tables were made from: every evaluation records its
dataset's sha256 (``trainings[*].prototype_set.dataset.sha256``) and ``discovery/`` the
discovery's ``config.json`` and ``prototypes.json``. ::

    python -m core.bench.tables_check RUN TABLES                      # the dataset
    python -m core.bench.tables_check RUN TABLES --discovery          # and the discovery
    python -m core.bench.tables_check RUN TABLES --install-discovery  # copy the tables' discovery in
    python -m core.bench.tables_check RUN TABLES --adopt REFIT        # and a refit's model files

``--install-discovery`` copies only what ``docs/runs/<slug>/discovery`` keeps (config, history,
prototypes); ``--adopt REFIT`` then takes the model files (``h_theta.pt``, ``embedding.npy``,
patches, proxies) from ``REFIT/discovery``, a seed-0 refit on the same dataset, once its
prototypes and config are the tables' (discovery is deterministic: a refit at another thread
count gives the same bytes), so that measures in h_theta (``ppa quality``'s (a'), (d')) can be taken.

Exits 1 with one line when the run is not the tables'.
"""

from __future__ import annotations

import argparse
import filecmp
import json
import shutil
import sys
from pathlib import Path

from core.errors import PPAError

DISCOVERY_FILES = ("config.json", "history.csv", "prototypes.json")
#: What ``ppa discover`` writes beside the summary, taken from a matching refit (``--adopt``).
MODEL_FILES = ("h_theta.pt", "embedding.npy", "patches.npz", "proxies.npz")


def tables_dataset(tables: Path) -> set[str]:
    """The dataset sha256s the tables' evaluations record (one, for a consistent folder)."""
    return {t["prototype_set"]["dataset"]["sha256"] for f in sorted((tables / "eval").glob("*.json"))
            for t in json.loads(f.read_text()).get("trainings", []) if t.get("prototype_set")}


def check_dataset(run: Path, tables: Path) -> str:
    """The run's dataset sha256 when it is the tables' one, else :class:`PPAError`."""
    from core.data.dataset import dataset_sha256

    have = dataset_sha256(run / "dataset")
    want = tables_dataset(tables)
    if want != {have}:
        raise PPAError(f"{run}/dataset has sha256 {have}, the tables' evaluations in {tables}/eval "
                       f"record {sorted(want)}: not the tables' run")
    return have


#: Keys of ``discovery/config.json`` that a refit measures rather than chooses.
MEASURED = ("wall_time_s", "threads")


def _settings(path: Path) -> dict:
    """A discovery ``config.json`` without what the fit measured (:data:`MEASURED`)."""
    try:
        doc = json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as e:
        raise PPAError(f"{path}: not a readable discovery config ({e})") from None
    if not isinstance(doc, dict):
        raise PPAError(f"{path}: expected a JSON object, found {type(doc).__name__}")
    return {k: v for k, v in doc.items() if k not in MEASURED}


def check_discovery(run: Path, tables: Path) -> None:
    """:class:`PPAError` unless the run's discovery is the tables': the same prototypes file and
    the same config but for what the fit measured (its wall time)."""
    name = "config.json"
    if _settings(run / "discovery" / name) != _settings(tables / "discovery" / name):
        raise PPAError(f"{run}/discovery/{name} differs from {tables}/discovery/{name} (beyond "
                       f"{', '.join(MEASURED)}): not the tables' discovery")
    name = "prototypes.json"
    if not filecmp.cmp(run / "discovery" / name, tables / "discovery" / name, shallow=False):
        raise PPAError(f"{run}/discovery/{name} differs from {tables}/discovery/{name}: not the "
                       "tables' discovery")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("run", type=Path)
    ap.add_argument("tables", type=Path, help="docs/runs/<slug>")
    ap.add_argument("--discovery", action="store_true", help="check the discovery too")
    ap.add_argument("--install-discovery", action="store_true",
                    help="copy the tables' discovery summary into the run (dataset checked first)")
    ap.add_argument("--adopt", type=Path, metavar="REFIT",
                    help="copy the model files of REFIT/discovery (a seed-0 refit on the same "
                         "dataset) into the run, once REFIT's discovery is checked to be the tables'")
    args = ap.parse_args(argv)
    try:
        sha = check_dataset(args.run, args.tables)
        if args.adopt is not None:
            check_discovery(args.adopt, args.tables)
            missing = [n for n in MODEL_FILES if not (args.adopt / "discovery" / n).is_file()]
            if missing:
                raise PPAError(f"{args.adopt}/discovery lacks {', '.join(missing)}")
            (args.run / "discovery").mkdir(parents=True, exist_ok=True)
            for name in MODEL_FILES:
                tmp = args.run / "discovery" / f".{name}.tmp"
                shutil.copy(args.adopt / "discovery" / name, tmp)
                tmp.replace(args.run / "discovery" / name)
            print(f"adopted {args.adopt}/discovery's model files (the tables' prototypes, refitted)")
        elif args.install_discovery:
            (args.run / "discovery").mkdir(parents=True, exist_ok=True)
            for name in DISCOVERY_FILES:
                shutil.copy(args.tables / "discovery" / name, args.run / "discovery" / name)
            print(f"reused {args.tables}/discovery (dataset sha256 {sha[:12]} verified)")
        elif args.discovery:
            check_discovery(args.run, args.tables)
            print(f"{args.run}: the tables' dataset (sha256 {sha[:12]}) and discovery")
        else:
            print(f"{args.run}: the tables' dataset (sha256 {sha[:12]})")
    except PPAError as e:
        print(f"tables_check: {e}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
