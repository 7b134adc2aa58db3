"""The one split of a run: which episodes train, which are held out.

Every stage that learns from a run (discovery, every PW-Net prototype source, PW-Net training,
explanation quality) fits on the training rows only, and every measure on held-out states
(fidelity, quality) reads the held-out rows: all with this function, at the same ``holdout``.
"""

from __future__ import annotations

import numpy as np

from core.errors import PPAError


def duplicated_held_out(latents: np.ndarray, train: np.ndarray, held: np.ndarray) -> int:
    """How many held-out rows have a latent byte-for-byte equal to some training row's.

    A deterministic env replays the same episode from every seeded start: its "held-out"
    states are then copies of training states, and fidelity on them is not held-out fidelity.
    """
    Z = np.ascontiguousarray(latents)
    seen = {Z[i].tobytes() for i in train}
    return int(sum(Z[i].tobytes() in seen for i in held))


def repeated_episodes(latents: np.ndarray, episode: np.ndarray) -> int:
    """How many complete episodes are byte-for-byte copies of an earlier one (same latents)."""
    Z = np.ascontiguousarray(latents)
    seen: set[bytes] = set()
    copies = 0
    for e in np.unique(episode):
        key = Z[episode == e].tobytes()
        copies += key in seen
        seen.add(key)
    return copies


def split_rows(ds, holdout: float) -> tuple[np.ndarray, np.ndarray]:
    """Hold out whole episodes: every ``round(1/holdout)``-th episode (at least one, if two exist).

    With a single episode the last ``holdout`` fraction of its steps is held out instead.
    """
    if not 0 <= holdout < 1:
        raise PPAError(f"--holdout must lie in [0, 1), got {holdout}")
    n = len(ds)
    rows = np.arange(n, dtype=np.int64)
    if holdout == 0:
        return rows, rows[:0]
    episodes = np.unique(ds.episode)
    if len(episodes) >= 2:
        every = max(2, round(1 / holdout))
        held_eps = episodes[every - 1::every]
        if len(held_eps) == 0:
            held_eps = episodes[-1:]
        held = np.isin(ds.episode, held_eps)
    else:
        held = rows >= int(round(n * (1 - holdout)))
    return rows[~held], rows[held]
