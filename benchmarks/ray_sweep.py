"""Wall time of one ``ppa ablate`` sweep on the local backend beside the Ray backend (JSON).

    python -m benchmarks.ray_sweep [--run RUN] [--steps 4000] [--param m] [--values 2 3 4 5]
                                   [--epochs 5] [--trainings 2] [--episodes 5] [--cpus 2]
                                   [--modes local1 localN ray]

Every mode runs the same sweep (real PPA discovery, PW-Nets, seeded episodes, one thread per
point) into a fresh copy of the run, so nothing is resumed:

* ``local1``: ``--backend local --workers 1``, one point after another in this process;
* ``localN``: ``--backend local --workers CPUS``, spawned processes;
* ``ray``: ``--backend ray`` on a local Ray instance of ``CPUS`` CPUs; ``ray_start_s`` is
  ``ray.init``'s own time, ``ray_s`` the sweep on the started instance, ``ray_cold_s`` both.

``ratio_ray_to_localN`` > 1 means Ray is slower here. ``local1_cpu_s`` is the CPU time of the
``local1`` sweep (user + system), the wall time it would take on a core of its own. ``same_results`` says whether every
mode stored the same numbers. ``loadavg`` (1-min) is read before and after each mode: the
machine is shared. Without ``--run``, a CartPole-v1 dataset of ``--steps`` steps is collected
first (not timed). For the per-point cost of the paper's protocol run one mode with
``--values 5 --epochs 200 --trainings 5 --episodes 30 --modes local1`` (see docs/ray.md).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import resource
import shutil
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _numbers(points: list[dict]) -> list:
    return [(p["settings"]["value"], p["reward"], p["fidelity"],
             [t["returns"] for t in p["trainings"]]) for p in points]


def _point_costs(points: list[dict]) -> list[dict]:
    out = []
    for p in points:
        fits = [t["fit_time_s"] for t in p["trainings"]]
        out.append({"value": p["settings"]["value"], "wall_s": round(p["wall_time_s"], 2),
                    "discovery_s": round(p["discovery_time_s"], 2),
                    "pwnet_fit_s": [round(f, 2) for f in fits],
                    "episodes_s": round(p["wall_time_s"] - p["discovery_time_s"] - sum(fits), 2),
                    "steps_played": sum(sum(t["lengths"]) for t in p["trainings"])})
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--run", type=Path, default=None, help="a run with a dataset (copied)")
    ap.add_argument("--steps", type=int, default=4000)
    ap.add_argument("--param", default="m")
    ap.add_argument("--values", nargs="+", default=["2", "3", "4", "5"])
    ap.add_argument("--epochs", type=int, default=5)
    ap.add_argument("--trainings", type=int, default=2)
    ap.add_argument("--episodes", type=int, default=5)
    ap.add_argument("--cpus", type=int, default=len(os.sched_getaffinity(0)))
    ap.add_argument("--modes", nargs="+", default=["local1", "localN", "ray"],
                    choices=["local1", "localN", "ray"])
    args = ap.parse_args()

    from core.bench.ablate import AblateConfig, ablate
    from core.data.dataset import CollectConfig, collect_run
    from core.threads import set_threads

    set_threads(1)
    tmp = Path(tempfile.mkdtemp(prefix="ray_sweep_"))
    master = tmp / "master"
    if args.run is None:
        collect_run(CollectConfig(policy=ROOT / "assets/policies/CartPole-v1", out=master,
                                  steps=args.steps, n_envs=4, frames=False, progress=False))
    else:
        shutil.copytree(Path(args.run) / "dataset", master / "dataset")
    env_id = json.loads((master / "dataset" / "manifest.json").read_text())["env_id"]

    def sweep(mode: str, **kw) -> tuple[float, list[dict]]:
        run = tmp / mode
        shutil.copytree(master, run)
        cfg = AblateConfig(run=run, param=args.param, values=tuple(args.values),
                           epochs=args.epochs, trainings=args.trainings, episodes=args.episodes,
                           progress=False, **kw)
        t0 = time.perf_counter()
        res = ablate(cfg)
        return time.perf_counter() - t0, res["points"]

    out: dict = {"env_id": env_id, "param": args.param, "values": args.values,
                 "epochs": args.epochs, "trainings": args.trainings, "episodes": args.episodes,
                 "cpus": args.cpus, "threads_per_point": 1, "machine": platform.platform(),
                 "cores": os.cpu_count(), "loadavg": {}, "points": {}}
    results = {}
    for mode in args.modes:
        before = os.getloadavg()[0]
        if mode == "local1":
            ru = resource.getrusage(resource.RUSAGE_SELF)
            wall, pts = sweep(mode, workers=1)
            ru2 = resource.getrusage(resource.RUSAGE_SELF)  # CPU time: what a dedicated core needs
            out["local1_cpu_s"] = round(ru2.ru_utime - ru.ru_utime + ru2.ru_stime - ru.ru_stime, 2)
        elif mode == "localN":
            wall, pts = sweep(mode, workers=args.cpus)
        else:
            import ray

            t0 = time.perf_counter()
            ray.init(address="local", num_cpus=args.cpus, include_dashboard=False, log_to_driver=False,
                     configure_logging=False)
            out["ray_start_s"] = round(time.perf_counter() - t0, 2)
            out["ray_version"] = ray.__version__
            wall, pts = sweep(mode, backend="ray")
            ray.shutdown()
            out["ray_cold_s"] = round(out["ray_start_s"] + wall, 2)
        out[f"{mode}_s"] = round(wall, 2)
        if mode == "local1":  # the points ran in this process: their memory is ours
            out["local1_peak_rss_mb"] = round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024)
        out["loadavg"][mode] = [round(before, 2), round(os.getloadavg()[0], 2)]
        out["points"][mode] = _point_costs(pts)
        results[mode] = _numbers(pts)
    if "ray_s" in out and "localN_s" in out:
        out["ratio_ray_to_localN"] = round(out["ray_s"] / out["localN_s"], 3)
        out["ratio_ray_cold_to_localN"] = round(out["ray_cold_s"] / out["localN_s"], 3)
    if "ray_s" in out and "local1_s" in out:
        out["ratio_ray_to_local1"] = round(out["ray_s"] / out["local1_s"], 3)
    out["same_results"] = len({json.dumps(r) for r in results.values()}) <= 1
    shutil.rmtree(tmp, ignore_errors=True)
    print(json.dumps(out, indent=2))


if __name__ == "__main__":
    main()
