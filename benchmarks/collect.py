"""Collection speed beside the raw env step rate, and beside the torch-forward twin (JSON).

    python -m benchmarks.collect [--steps 20000] [--envs CartPole-v1 LunarLander-v3] [--n-envs 8]

Raw rate: one gymnasium env (``gym.make``) stepped with random actions, no policy, no
rendering (resets included). ``collect`` rates run the shipped policy through
``core.data.dataset.collect`` at ``ppa collect``'s default ``--n-envs`` without frames, once
with the policy's numpy forward (what ``collect`` uses for MLP policies) and once forced
through torch (the reference path); and once with JPEG frames. Raw and collect runs are
interleaved and the best of ``--repeat`` is kept for each, so a load that comes and goes on a
shared machine hits both alike. ``ratio_no_frames`` is the goal metric (>= 0.8).
"""

from __future__ import annotations

import argparse
import json
import time

import gymnasium as gym

from core.agents.policy import load_policy
from core.data.config import CollectConfig
from core.data.dataset import collect
from core.threads import set_threads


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
    ap.add_argument("--n-envs", type=int, default=CollectConfig.n_envs,
                    help="env copies (default: ppa collect's)")
    ap.add_argument("--envs", nargs="+", default=["CartPole-v1", "LunarLander-v3"])
    ap.add_argument("--repeat", type=int, default=3, help="best of N interleaved runs (noise)")
    args = ap.parse_args()
    threads = set_threads(1)
    results = []
    for env_id in args.envs:
        adapter = load_policy(f"assets/policies/{env_id}")
        raw, fast, slow = [], [], []
        for _ in range(args.repeat):
            raw.append(raw_rate(env_id, args.steps))
            adapter.use_numpy = True
            fast.append(collect_rate(adapter, args.steps, False, args.n_envs))
            adapter.use_numpy = False
            slow.append(collect_rate(adapter, args.steps, False, args.n_envs))
        adapter.use_numpy = True
        with_frames = collect_rate(adapter, args.frame_steps, True, args.n_envs)
        r, f, s = max(raw), max(fast), max(slow)
        results.append({"env": env_id, "n_envs": args.n_envs, "best_of": args.repeat,
                        "numpy_forward": adapter.numpy_mlp() is not None,
                        "raw_steps_per_s": round(r), "collect_no_frames_steps_per_s": round(f),
                        "collect_no_frames_torch_forward_steps_per_s": round(s),
                        "collect_frames_steps_per_s": round(with_frames),
                        "ratio_no_frames": round(f / r, 3), "ratio_no_frames_torch": round(s / r, 3),
                        "speedup_numpy_vs_torch": round(f / s, 3),
                        "ratio_frames": round(with_frames / r, 3)})
    print(json.dumps({"benchmark": "collect", "threads": threads, "results": results}, indent=2))


if __name__ == "__main__":
    main()
