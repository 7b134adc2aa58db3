"""Collection speed beside the raw env step rate (JSON on stdout).

    python -m benchmarks.collect [--steps 20000] [--envs CartPole-v1 LunarLander-v3]

Raw rate: one gymnasium env stepped with random actions, no policy, no rendering (resets
included). ``collect`` rates run the shipped policy through ``core.data.dataset.collect`` with and
without JPEG frames; ``ratio_no_frames`` is the goal metric (>= 0.8).
"""

from __future__ import annotations

import argparse
import json
import time

import gymnasium as gym
import torch

from core.agents.policy import load_policy
from core.data.dataset import collect


def raw_rate(env_id: str, steps: int, seed: int = 0) -> float:
    env = gym.make(env_id)
    env.reset(seed=seed)
    env.action_space.seed(seed)
    t0 = time.perf_counter()
    for _ in range(steps):
        _, _, term, trunc, _ = env.step(env.action_space.sample())
        if term or trunc:
            env.reset()
    return steps / (time.perf_counter() - t0)


def collect_rate(adapter, steps: int, frames: bool, n_envs: int) -> float:
    t0 = time.perf_counter()
    collect(adapter, steps, seed=0, n_envs=n_envs, frames=frames, progress=False)
    return steps / (time.perf_counter() - t0)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--steps", type=int, default=20000)
    ap.add_argument("--frame-steps", type=int, default=2000, help="steps for the with-frames run")
    ap.add_argument("--n-envs", type=int, default=16)
    ap.add_argument("--envs", nargs="+", default=["CartPole-v1", "LunarLander-v3"])
    ap.add_argument("--repeat", type=int, default=3, help="best of N runs per measurement (noise)")
    args = ap.parse_args()
    torch.set_num_threads(1)
    results = []
    for env_id in args.envs:
        adapter = load_policy(f"assets/policies/{env_id}")
        raw = max(raw_rate(env_id, args.steps) for _ in range(args.repeat))
        no_frames = max(collect_rate(adapter, args.steps, False, args.n_envs) for _ in range(args.repeat))
        with_frames = collect_rate(adapter, args.frame_steps, True, args.n_envs)
        results.append({"env": env_id, "raw_steps_per_s": round(raw), "collect_no_frames_steps_per_s":
                        round(no_frames), "collect_frames_steps_per_s": round(with_frames),
                        "ratio_no_frames": round(no_frames / raw, 3),
                        "ratio_frames": round(with_frames / raw, 3), "n_envs": args.n_envs,
                        "best_of": args.repeat})
    print(json.dumps({"benchmark": "collect", "torch_threads": 1, "results": results}, indent=2))


if __name__ == "__main__":
    main()
