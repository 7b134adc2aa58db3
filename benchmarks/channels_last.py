"""PPO update speed of a CNN policy, NCHW beside channels-last conv weights (JSON on stdout).

    python -m benchmarks.channels_last [--batch 256] [--repeat 8] [--threads 2]

Times one forward+backward+Adam step of SB3's NatureCNN policy (Pong's registry recipe:
4x84x84 frames, 256-d features, 6 actions) on the same minibatch, first with the default
contiguous layout, then after :func:`core.agents.train.to_channels_last`. ``speedup`` is
contiguous time / channels-last time (best of ``--repeat``).
"""

from __future__ import annotations

import argparse
import json
import time

import gymnasium as gym
import numpy as np
import torch
from stable_baselines3.common.policies import ActorCriticCnnPolicy


class _Holder:
    """The attribute :func:`to_channels_last` reads (``model.policy``)."""

    def __init__(self, policy):
        self.policy = policy


def _policy(seed: int) -> ActorCriticCnnPolicy:
    torch.manual_seed(seed)
    return ActorCriticCnnPolicy(
        gym.spaces.Box(0, 255, (4, 84, 84), np.uint8), gym.spaces.Discrete(6),
        lr_schedule=lambda _: 2.5e-4, features_extractor_kwargs=dict(features_dim=256))


def update_seconds(policy: ActorCriticCnnPolicy, obs: torch.Tensor, actions: torch.Tensor,
                   repeat: int) -> float:
    """Best wall time of one policy-gradient-shaped update (value + log-prob + entropy loss)."""
    best = float("inf")
    for i in range(repeat + 1):
        t0 = time.perf_counter()
        values, log_prob, entropy = policy.evaluate_actions(obs, actions)
        loss = -log_prob.mean() + 0.5 * values.pow(2).mean() - 0.01 * entropy.mean()
        policy.optimizer.zero_grad()
        loss.backward()
        policy.optimizer.step()
        if i > 0:  # the first call warms oneDNN's kernel cache
            best = min(best, time.perf_counter() - t0)
    return best


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--batch", type=int, default=256, help="minibatch size (Pong: 256)")
    ap.add_argument("--repeat", type=int, default=8, help="timed updates per layout")
    ap.add_argument("--threads", type=int, default=2, help="torch CPU threads")
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    from core.agents.train import to_channels_last

    gen = torch.Generator().manual_seed(0)
    obs = torch.randint(0, 256, (args.batch, 4, 84, 84), generator=gen).float()
    actions = torch.randint(0, 6, (args.batch,), generator=gen)
    contiguous = update_seconds(_policy(0), obs, actions, args.repeat)
    nhwc = _policy(0)
    to_channels_last(_Holder(nhwc))
    channels_last = update_seconds(nhwc, obs, actions, args.repeat)
    print(json.dumps({
        "batch": args.batch, "threads": args.threads,
        "contiguous_ms_per_sample": round(1e3 * contiguous / args.batch, 4),
        "channels_last_ms_per_sample": round(1e3 * channels_last / args.batch, 4),
        "speedup": round(contiguous / channels_last, 3),
    }, indent=2))


if __name__ == "__main__":
    main()
