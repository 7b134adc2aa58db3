"""Reading agents pickled with the old ``gym`` package (rl-baselines3-zoo releases before 2.0).

Old SB3 zips, ``vecnormalize.pkl`` files and torch pickles name their spaces ``gym.spaces.Box``
and so on. :class:`GymAlias` lets ``import gym`` resolve to gymnasium while such a file is
read (only if ``gym`` is not installed), and :func:`load_pickle` reads a pickle under it.
"""

from __future__ import annotations

import pickle
import sys
from pathlib import Path
from typing import Any

import gymnasium as gym

SPACE_MODULES = ("box", "discrete", "multi_discrete", "multi_binary", "dict", "tuple")


class GymAlias:
    """Context manager: ``gym`` and ``gym.spaces[.box ...]`` are gymnasium's while it is open.

    An installed ``gym`` is left alone; the aliases are removed on exit.
    """

    def __enter__(self) -> GymAlias:
        self._had = {k: sys.modules[k] for k in list(sys.modules) if k == "gym" or k.startswith("gym.")}
        if "gym" not in sys.modules:
            try:
                import gym as _  # noqa: F401  (a real gym is used as it is)

                return self
            except ImportError:
                pass
            import gymnasium.spaces

            sys.modules["gym"] = gym
            sys.modules["gym.spaces"] = gymnasium.spaces
            for name in SPACE_MODULES:
                mod = getattr(gymnasium.spaces, name, None)
                if mod is not None:
                    sys.modules[f"gym.spaces.{name}"] = mod
        return self

    def __exit__(self, *exc) -> bool:
        for k in [k for k in sys.modules if k == "gym" or k.startswith("gym.")]:
            if k not in self._had and sys.modules[k].__name__.startswith("gymnasium"):
                del sys.modules[k]
        return False


def load_pickle(path: str | Path) -> Any:
    """``pickle.load`` of ``path`` with the old-gym alias in place."""
    with GymAlias(), open(path, "rb") as f:
        return pickle.load(f)
