"""Is the stable PPA (``ppa-stable``) more stable than the paper's PPA? Prints JSON.

On a run with a discovery (``RUN/discovery``), fits discovery seeds ``0 .. G*S-1`` (cached in
``RUN/discovery_seeds/``, shared with ``ppa evaluate`` and ``ppa trust``) and compares, with
:func:`core.bench.quality.stability` (overlap of rows, z-distance in units of the cloud's RMS
radius) and raw-z prototype-only agreement on the held-out states:

* ``ppa``: the G*S single seeds, every pair;
* ``ppa-stable``: the G consensus sets of seed groups ``g*S .. g*S+S-1``, every pair;
* ``heuristic``: deterministic (stability 1 by construction), for its agreement.

    python -m benchmarks.stable_ppa RUN --groups 3
    python -m benchmarks.stable_ppa RUN --groups 3 --design 3x3 5x3 3x2 3x1   # S x candidates

``--design`` also measures other vote designs on the same cached seeds (``SxC``: groups of S
seeds, C candidates per prototype), under ``"designs"``; the shipped one is
``ppa_stable.GROUP x ppa_stable.CANDIDATES``. A design needs ``groups * S`` seeds.
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np


def first_per_class(protos) -> dict[int, int]:
    out: dict[int, int] = {}
    for i, c in zip(protos.indices, protos.labels, strict=True):
        out.setdefault(int(c), int(i))
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("run")
    ap.add_argument("--groups", type=int, default=3, help="consensus sets G to compare")
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--design", nargs="*", default=[], metavar="SxC",
                    help="other vote designs to measure: S seeds per group x C candidates")
    args = ap.parse_args()
    designs = []
    for d in args.design:
        try:
            s_, c_ = (int(x) for x in d.lower().split("x"))
        except ValueError:
            ap.error(f"--design {d!r}: expected SxC, e.g. 3x2")
        if s_ < 1 or c_ < 1:
            ap.error(f"--design {d!r}: S and C must be >= 1")
        designs.append((s_, c_))

    from core.bench.quality import prototype_agreement, stability
    from core.pwnet.prototypes import select_prototypes
    from core.pwnet.sources import ppa_stable
    from core.pwnet.sources.ppa import for_seed
    from core.pwnet.task import load_task
    from core.threads import set_threads

    set_threads(args.threads)
    task = load_task(args.run)
    ds = task.ds
    S = ppa_stable.GROUP
    t0 = time.time()
    singles = [for_seed(task, s)[0] for s in range(args.groups * S)]
    t_fit = time.time() - t0
    stables = [ppa_stable.consensus(task, range(g * S, (g + 1) * S)) for g in range(args.groups)]
    heur = select_prototypes("heuristic", task, None, 0, fill="none")
    Zh, yh = ds.latents[task.held_rows], ds.labels[task.held_rows]

    def agreement(p) -> float:
        return prototype_agreement(Zh, yh, ds.latents[p.indices], p.labels)

    out = {"run": args.run, "env_id": ds.env_id, "states": len(ds), "seeds": args.groups * S,
           "group": S, "discovery_fit_s": round(t_fit, 1),
           "ppa": {**stability([first_per_class(p) for p in singles], ds.latents),
                   "agreement_z": float(np.mean([agreement(p) for p in singles]))},
           "ppa-stable": {**stability([first_per_class(p) for p in stables], ds.latents),
                          "agreement_z": float(np.mean([agreement(p) for p in stables]))},
           "heuristic": {"agreement_z": agreement(heur)}}
    out["designs"] = {}
    for s_, c_ in designs:
        sets = [ppa_stable.consensus(task, range(g * s_, (g + 1) * s_), c_)
                for g in range(args.groups)]
        out["designs"][f"{s_}x{c_}"] = {
            "seeds_per_group": s_, "candidates_per_prototype": c_,
            **stability([first_per_class(p) for p in sets], ds.latents),
            "agreement_z": float(np.mean([agreement(p) for p in sets]))}
    print(json.dumps(out, indent=2))


if __name__ == "__main__":
    main()
