"""Named record types shared across the engine (one place, as SB3's ``type_aliases``)."""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from typing import Any


@dataclass(frozen=True)
class WrapperSpec:
    """How raw gymnasium observations are turned into what the policy was trained on."""

    atari: bool = False
    """Apply SB3's ``AtariWrapper`` (noop reset, frame skip 4, 84x84 grey, episodic life off)."""
    frame_stack: int = 1
    """Stack this many consecutive observations (``VecFrameStack``, channels last)."""
    action_repeat: int = 1
    """Repeat every action this many env steps, summing the rewards."""
    grey_resize: int = 0
    """If > 0, turn RGB pixel observations to grey and resize them to this square size."""

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict[str, Any] | None) -> WrapperSpec:
        d = dict(d or {})
        known = {k: d[k] for k in ("atari", "frame_stack", "action_repeat", "grey_resize") if k in d}
        return cls(**known)


@dataclass(frozen=True)
class AlgoSpec:
    """One row of the training registry: the algorithm and hyper-parameters for an env."""

    algo: str
    """SB3 algorithm name: ppo, a2c, dqn, sac or td3."""
    policy: str
    """SB3 policy class name: MlpPolicy or CnnPolicy."""
    timesteps: int
    """Default total training steps."""
    n_envs: int = 1
    """Parallel envs (in one process, DummyVecEnv)."""
    normalize: bool = False
    """Wrap the training env in VecNormalize (observations and rewards)."""
    wrappers: WrapperSpec = field(default_factory=WrapperSpec)
    """Observation preprocessing the policy is trained with."""
    hyperparams: dict[str, Any] = field(default_factory=dict)
    """Keyword arguments of the SB3 algorithm; ``lin_<x>`` values become linear schedules."""
    fast_render: bool = False
    """Train on CarRacing's cached-track renderer (core/carracing_fast.py); evaluate on stock."""


@dataclass
class EvalStats:
    """Returns of a batch of seeded evaluation episodes."""

    mean: float
    std: float
    n_episodes: int
    returns: list[float]
    lengths: list[int]
    seed: int

    @property
    def se(self) -> float:
        return self.std / max(1, self.n_episodes) ** 0.5
