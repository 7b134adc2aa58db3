"""Seeded evaluation episodes for any policy function."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
from tqdm.auto import tqdm

from core.types import EvalStats

PolicyFn = Callable[[np.ndarray], np.ndarray]  # observations [n, ...] -> actions [n, ...]


def evaluate_episodes(
    policy_fn: PolicyFn,
    make_venv: Callable[[], object],
    n_episodes: int = 30,
    seed: int = 0,
    progress: bool = False,
    desc: str = "evaluate",
    max_steps: int | None = None,
    parallel: int = 1,
) -> EvalStats:
    """Play ``n_episodes`` episodes, episode ``i`` reset with seed ``seed + i``.

    Returns are the standard env return (the ``Monitor`` episode reward, summed over the
    underlying env's steps, whatever the action repeat).

    Every episode gets a fresh one-env VecEnv from ``make_venv``, so its result does not
    depend on the episodes played before it (a reused Box2D env, BipedalWalker's, does not
    replay a seed bit for bit). ``parallel > 1`` plays that many episodes side by side and
    asks ``policy_fn`` for all their actions in one batch per step; with a batch-invariant
    policy the returns equal the sequential ones. Returns and lengths are in episode order.
    """
    if n_episodes < 1 or parallel < 1:
        raise ValueError(f"n_episodes and parallel must be >= 1, got {n_episodes} and {parallel}")
    returns, lengths = _play(policy_fn, make_venv, n_episodes, seed, progress, desc, max_steps,
                             min(parallel, n_episodes))
    arr = np.asarray(returns, dtype=np.float64)
    return EvalStats(float(arr.mean()), float(arr.std()), n_episodes, returns, lengths, seed)


def _finished(reward: float, done: bool, info: dict, total: float, length: int,
              max_steps: int | None) -> tuple[bool, float, int]:
    """One step's bookkeeping: whether the episode ended, and its running return and length."""
    total, length = total + reward, length + 1
    if done or (max_steps is not None and length >= max_steps):
        ep = info.get("episode")
        if ep is not None:
            total, length = float(ep["r"]), int(ep["l"])
        return True, total, length
    return False, total, length


def _play(policy_fn, make_venv, n_episodes, seed, progress, desc, max_steps, slots):
    returns: list[float] = [0.0] * n_episodes
    lengths: list[int] = [0] * n_episodes
    # slot k plays episode[k] in venvs[k]; obs[k] is its observation batch [1, ...]
    venvs: list = [None] * slots
    episode, obs = [0] * slots, [None] * slots
    total, length = [0.0] * slots, [0] * slots
    next_episode = 0

    def start(k: int) -> None:
        nonlocal next_episode
        if venvs[k] is not None:
            venvs[k].close()
        venvs[k] = make_venv()
        venvs[k].seed(seed + next_episode)
        episode[k], obs[k], total[k], length[k] = next_episode, venvs[k].reset(), 0.0, 0
        next_episode += 1

    try:
        for k in range(slots):
            start(k)
        active = list(range(slots))
        with tqdm(total=n_episodes, desc=desc, disable=not progress, leave=False) as bar:
            while active:
                batch = obs[active[0]] if len(active) == 1 else np.concatenate(
                    [obs[k] for k in active])
                actions = policy_fn(batch)  # [n_active, ...]
                still = []
                for j, k in enumerate(active):
                    obs[k], reward, done, infos = venvs[k].step(actions[j:j + 1])
                    ended, total[k], length[k] = _finished(float(reward[0]), bool(done[0]),
                                                           infos[0], total[k], length[k], max_steps)
                    if not ended:
                        still.append(k)
                        continue
                    returns[episode[k]], lengths[episode[k]] = total[k], length[k]
                    bar.update()
                    if next_episode < n_episodes:
                        start(k)
                        still.append(k)
                active = still
    finally:
        for v in venvs:
            if v is not None:
                v.close()
    return returns, lengths
