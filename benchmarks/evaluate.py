"""Evaluation episodes one after another beside side by side (JSON on stdout).

    python -m benchmarks.evaluate [--policies assets/policies/CartPole-v1 ...] [--episodes 8]
                                  [--parallel 8] [--max-steps 500]

Plays the same seeded episodes of the shipped black box with ``parallel=1`` (one policy call
per env step) and ``parallel=N`` (one batched call per step for all live episodes), one
thread as ``ppa evaluate`` runs. ``speedup`` is sequential time / side-by-side time;
``same_returns`` says whether the episodes came out identical.
"""

from __future__ import annotations

import argparse
import json
import time

import torch

from core.agents.policy import load_policy
from core.data.rollout import evaluate_episodes


def timed(adapter, episodes: int, parallel: int, max_steps: int):
    t0 = time.perf_counter()
    stats = evaluate_episodes(adapter.act, lambda: adapter.make_vec_env(1), episodes, seed=0,
                              max_steps=max_steps, parallel=parallel)
    return time.perf_counter() - t0, stats


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--policies", nargs="+", default=["assets/policies/CartPole-v1",
                                                      "assets/policies/LunarLander-v3"])
    ap.add_argument("--episodes", type=int, default=8)
    ap.add_argument("--parallel", type=int, default=8)
    ap.add_argument("--max-steps", type=int, default=500, help="cut episodes at this length")
    args = ap.parse_args()
    torch.set_num_threads(1)
    rows = []
    for path in args.policies:
        adapter = load_policy(path)
        timed(adapter, 1, 1, 50)  # warm-up: imports, env registration
        t_seq, seq = timed(adapter, args.episodes, 1, args.max_steps)
        t_par, par = timed(adapter, args.episodes, args.parallel, args.max_steps)
        steps = sum(seq.lengths)
        rows.append({"policy": path, "episodes": args.episodes, "steps": steps,
                     "sequential_steps_per_s": round(steps / t_seq, 1),
                     "side_by_side_steps_per_s": round(sum(par.lengths) / t_par, 1),
                     "speedup": round(t_seq / t_par * steps / max(sum(par.lengths), 1), 3),
                     "same_returns": seq.returns == par.returns})
    print(json.dumps({"parallel": args.parallel, "results": rows}, indent=2))


if __name__ == "__main__":
    main()
