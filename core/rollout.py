"""Seeded evaluation episodes for any policy function."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
from tqdm.auto import tqdm

from .types import EvalStats

PolicyFn = Callable[[np.ndarray], np.ndarray]  # batch of observations [1, ...] -> actions [1, ...]


def evaluate_episodes(
    policy_fn: PolicyFn,
    make_venv: Callable[[], object],
    n_episodes: int = 30,
    seed: int = 0,
    progress: bool = False,
    desc: str = "evaluate",
    max_steps: int | None = None,
) -> EvalStats:
    """Play ``n_episodes`` episodes, episode ``i`` reset with seed ``seed + i``.

    Returns are the standard env return (the ``Monitor`` episode reward, summed over the
    underlying env's steps, whatever the action repeat).
    """
    venv = make_venv()
    returns: list[float] = []
    lengths: list[int] = []
    try:
        for i in tqdm(range(n_episodes), desc=desc, disable=not progress, leave=False):
            venv.seed(seed + i)
            obs = venv.reset()
            total, length = 0.0, 0
            while True:
                action = policy_fn(obs)
                obs, reward, done, infos = venv.step(action)
                total += float(reward[0])
                length += 1
                if done[0] or (max_steps is not None and length >= max_steps):
                    ep = infos[0].get("episode")
                    if ep is not None:
                        total, length = float(ep["r"]), int(ep["l"])
                    break
            returns.append(total)
            lengths.append(length)
    finally:
        venv.close()
    arr = np.asarray(returns, dtype=np.float64)
    return EvalStats(float(arr.mean()), float(arr.std()), n_episodes, returns, lengths, seed)
