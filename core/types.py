"""Named record types shared across the engine (one place, as SB3's ``type_aliases``)."""

from __future__ import annotations

from collections.abc import Callable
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
class DaggerSettings:
    """How the DAgger student is trained (one registry row's ``dagger`` block)."""

    teacher: str
    """Key into :data:`core.agents.teachers.TEACHERS`."""
    rounds: int = 8
    """Data-collection rounds (round 0 is driven by the teacher)."""
    episodes_per_round: int = 8
    """Episodes collected per round, over the training envs."""
    beta: float = 0.5
    """Round r executes the teacher's action with probability beta**r."""
    steer_noise: float = 0.3
    """Std of Gaussian noise added to the executed steering in round 0 (state coverage)."""
    epochs: int = 4
    """Passes over the aggregated data after each round."""
    batch_size: int = 128
    """Minibatch size of the regression."""
    learning_rate: float = 3e-4
    """Adam learning rate."""
    max_samples: int = 200_000
    """The aggregate keeps at most this many (newest) samples."""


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
    """Train on CarRacing's cached-track renderer (core/agents/carracing_fast.py); evaluate on stock."""
    dagger: DaggerSettings | None = None
    """Train by DAgger imitation of a privileged teacher (core/agents/dagger.py) instead of RL."""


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


@dataclass
class AgentSpec:
    """What a policy factory (``ppa collect --policy file.py:make``) returns: an agent as is.

    ``make()`` is called with no arguments and must return one of these; ppa re-runs it
    whenever the run reloads its policy (``ppa pwnet``, ``ppa evaluate``, ``ppa info``).
    """

    module: Any
    """The network, a ``torch.nn.Module`` (eager or TorchScript) mapping the preprocessed
    observation batch to its output (Q-values, logits or actions)."""
    env_id: str
    """The gymnasium env id it plays."""
    preprocess: Callable[[Any], Any] | None = None
    """Env observation batch ``[B, ...]`` (numpy, after ``wrappers``) to the module's input
    (a float tensor, or an array turned into one); ``None``: ``float32(obs)``."""
    head: str | None = None
    """Name of the head ``nn.Linear`` in ``module.named_modules()`` (the layer PPA explains),
    or several comma-separated (``"alpha,beta"``: a Beta policy's two heads, explained as one);
    ``None``: the last Linear in registration order."""
    transform: Any = None
    """The post-head transform: a kind (``"tanh"``), a record as the manifest writes it
    (``{"kind": "tanh", "scale": [2.0], "offset": [0.0]}``) or a numpy function of the head
    output; ``None``: found by probing (:func:`core.agents.transforms.identify`)."""
    wrappers: WrapperSpec | dict[str, Any] | None = None
    """Env wrappers the module was trained with (:class:`WrapperSpec` or its dict)."""
    batchnorm_train: bool = False
    """Run BatchNorm layers in train mode (batch statistics), each state a batch of its own."""
    output_index: int | None = None
    """Of a forward that returns a tuple, the element that is the module's output (logits,
    Q-values or the action); ``None``: the first."""


@dataclass(frozen=True)
class RunSettings:
    """The settings one stage decides for a whole run and every later stage reads
    (:class:`core.rundir.RunDir`)."""

    holdout: float
    """Fraction of episodes held out of every learning stage (every round(1/holdout)-th)."""
    prototypes_per_class: int
    """K: prototypes per action class, for discovery and every PW-Net prototype source."""
    held_out_episodes: tuple[int, ...] | None = None
    """The episodes the split held out when it was recorded (``None``: not recorded)."""
    recorded_by: dict[str, str] = field(default_factory=dict)
    """Setting name -> the stage that decided it (``{"holdout": "ppa discover"}``)."""
    source: Any = None
    """The file the settings were read from (``None``: decided now, not yet recorded)."""
    fill_missing: str | None = None
    """The missing-class rule (``none`` or ``heuristic``, :mod:`core.pwnet.prototypes`) every
    prototype stage applies (``None``: no stage has recorded one yet)."""

    @classmethod
    def from_dict(cls, doc: dict[str, Any], source: Any = None) -> RunSettings:
        """Read a ``ppa-run-settings`` document (raises KeyError/TypeError/ValueError if malformed)."""
        if not isinstance(doc, dict) or doc.get("schema") != "ppa-run-settings":
            raise ValueError("not a ppa-run-settings document")
        split = doc["split"]
        eps = split.get("held_out_episodes")
        fill = doc.get("fill_missing")  # absent: written before the rule was a run setting
        return cls(float(split["holdout"]), int(doc["prototypes_per_class"]),
                   None if eps is None else tuple(int(e) for e in eps),
                   {str(k): str(v) for k, v in (doc.get("recorded_by") or {}).items()}, source,
                   None if fill is None else str(fill))
