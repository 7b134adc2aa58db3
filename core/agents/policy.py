"""Policy adapters: split any supported black box into ``pi(s) = W f_enc(s) + b``.

The adapter owns observation preprocessing (VecNormalize statistics, image transposition and
the env wrappers the policy was trained with), so a caller hands it the observations of the
env that :meth:`PolicyAdapter.make_vec_env` builds and gets latents, head outputs and actions.

Supported black boxes (see :func:`load_policy`):

=========================  ========================================  ==============================
SB3 / sb3-contrib class    encoder ``f_enc(s)``                      head ``(W, b)``
=========================  ========================================  ==============================
PPO / A2C / TRPO           features, ``mlp_extractor.forward_actor``  ``action_net``
MaskablePPO                as PPO (no action mask: ``predict``'s)     ``action_net``
DQN                        ``q_net`` features, all but last Linear    last Linear of q_net
QR-DQN                     ``quantile_net``, all but last Linear      its last Linear ``[Q * A]``
SAC / TQC / CrossQ         features, ``actor.latent_pi``              ``actor.mu`` (gSDE: its Linear)
TD3                        features, ``actor.mu`` but last Linear     last Linear (then tanh)
ARS                        features, ``action_net`` but last Linear   its last Linear
torch ``nn.Module``        what the head receives (a forward hook)     ``--head`` or last Linear
=========================  ========================================  ==============================

What follows the head is each policy's post-head transform (:mod:`core.agents.transforms`):
``log_softmax`` for the actor-critics' discrete actions (action ``argmax``), ``identity`` for
DQN, ARS without squashing and the actor-critics' Box (action ``clip(pi, low, high)``, as SB3's
``predict``), ``sb3_squash`` for SAC/TQC/CrossQ/TD3 (and squashing ARS), ``sb3_clip_squash``
for their gSDE actors (``clip_mean``), ``quantile_mean`` for QR-DQN (action ``argmax`` of the
mean over quantiles); a plain module's is found by probing
(:mod:`core.agents.torch_module`). RecurrentPPO is refused (:data:`RECURRENT`). The action ppa
plays and records is the policy's own: ``output_to_action(pi(s))``, and for plain modules the
module's output itself.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from pathlib import Path

import gymnasium as gym
import numpy as np
import torch
from torch import nn

from core.agents.envs import make_lean_vec_env, make_vec_env, resolve_env_id
from core.agents.gym_compat import load_pickle
from core.agents.numpy_mlp import NumpyMLP, compile_mlp
from core.agents.sb3_files import (  # noqa: F401 - ALGOS .. sb3_files re-exported
    ALGOS,
    CONTRIB,
    RECURRENT,
    SUPPORTED,
    find_files,
    load_sb3,
    sb3_algo_of_zip,
    sb3_files,
    wrappers_from_zoo,
)
from core.agents.transforms import BOUNDED, PostHead
from core.errors import PolicyError
from core.types import WrapperSpec


@dataclasses.dataclass(frozen=True)
class ObsNormalizer:
    """VecNormalize's observation transform: ``clip((x - mean) / sqrt(var + eps), -c, c)``."""

    mean: np.ndarray
    var: np.ndarray
    clip_obs: float
    epsilon: float

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        out = np.clip((obs - self.mean) / np.sqrt(self.var + self.epsilon), -self.clip_obs, self.clip_obs)
        return out.astype(np.float32)

    @classmethod
    def from_vecnormalize(cls, vn) -> ObsNormalizer | None:
        if not getattr(vn, "norm_obs", True):
            return None
        rms = vn.obs_rms
        return cls(np.asarray(rms.mean, np.float64), np.asarray(rms.var, np.float64),
                   float(vn.clip_obs), float(vn.epsilon))

    @classmethod
    def load(cls, path: str | Path) -> ObsNormalizer | None:
        path = Path(path)
        try:
            vn = load_pickle(path)  # zoo statistics pickled with the old gym package too
        except Exception as e:
            raise PolicyError(f"cannot read VecNormalize statistics {path}: {e}") from e
        if not hasattr(vn, "obs_rms"):
            raise PolicyError(f"{path} is not a VecNormalize statistics file (no obs_rms)")
        return cls.from_vecnormalize(vn)


@dataclasses.dataclass
class Split:
    """The encoder and linear head of a black box, plus how its output becomes an action."""

    encoder: Callable[[torch.Tensor], torch.Tensor]  # obs tensor [B, ...] -> z [B, d]
    head: nn.Linear  # z [B, d] -> pi(s) [B, a]
    transform: PostHead  # pi(s) -> the policy's own output y (core.agents.transforms)
    mlp: nn.Module | None = None  # the encoder as a plain MLP on flattened obs, if it is one
    # plain modules: obs tensor -> (z, pi(s), y) in one forward (core.agents.torch_module)
    full: Callable[[torch.Tensor], tuple[torch.Tensor, torch.Tensor, torch.Tensor]] | None = None

    @property
    def squash(self) -> bool:
        """Whether the head output is tanh-squashed onto the action bounds (SAC/TD3, gSDE's
        after its clip)."""
        return self.transform.kind in BOUNDED


def _last_linear_index(seq: nn.Sequential) -> int:
    idx = [i for i, m in enumerate(seq) if isinstance(m, nn.Linear)]
    if not idx:
        raise PolicyError("policy network has no nn.Linear layer to use as its head")
    return idx[-1]


def _bounds(space: gym.Space) -> dict[str, tuple[float, ...]]:
    return {"low": tuple(map(float, np.ravel(space.low))),
            "high": tuple(map(float, np.ravel(space.high)))}


def _algo_names(model) -> set[str]:
    """The class names of ``model`` and its bases (sb3-contrib is matched by name: no import)."""
    return {c.__name__ for c in type(model).__mro__}


def split_sb3(model) -> Split:
    """Split an SB3 (or sb3-contrib) model into encoder and head (see the module docstring)."""
    from stable_baselines3.common.policies import BaseModel

    policy = model.policy
    space = model.action_space
    box = isinstance(space, gym.spaces.Box)
    squash = PostHead("sb3_squash", **_bounds(space)) if box else PostHead("identity")
    names = _algo_names(model)

    def flat(extractor) -> bool:  # features = flatten(obs): the encoder is its MLP alone
        return type(extractor).__name__ == "FlattenExtractor"

    def features(net, obs: torch.Tensor, extractor) -> torch.Tensor:
        return BaseModel.extract_features(net, obs, extractor)

    if "RecurrentPPO" in names:
        raise PolicyError(RECURRENT)
    if names & {"PPO", "A2C", "TRPO", "MaskablePPO"}:
        extractor = policy.pi_features_extractor

        def encoder(obs: torch.Tensor) -> torch.Tensor:
            return policy.mlp_extractor.forward_actor(features(policy, obs, extractor))

        mlp = policy.mlp_extractor.policy_net if flat(extractor) else None
        if not box:
            transform = PostHead("log_softmax")
        else:  # gSDE with squash_output=True squashes the mean; else predict clips it
            transform = squash if policy.squash_output else PostHead("identity")
        return Split(encoder, policy.action_net, transform, mlp)
    if names & {"DQN", "QRDQN"}:
        qrdqn = "QRDQN" in names
        net = policy.quantile_net if qrdqn else policy.q_net
        seq = net.quantile_net if qrdqn else net.q_net
        last = _last_linear_index(seq)
        body = seq[:last]

        def encoder(obs: torch.Tensor) -> torch.Tensor:
            return body(net.extract_features(obs, net.features_extractor))

        # QR-DQN's action: argmax over actions of the mean over its quantiles
        transform = (PostHead("quantile_mean", quantiles=int(net.n_quantiles)) if qrdqn
                     else PostHead("identity"))
        return Split(encoder, seq[last], transform, body if flat(net.features_extractor) else None)
    if names & {"SAC", "TQC", "CrossQ"}:
        actor = policy.actor
        mu = actor.mu
        if isinstance(mu, nn.Linear):
            transform = squash
        elif (isinstance(mu, nn.Sequential) and len(mu) == 2 and isinstance(mu[0], nn.Linear)
              and isinstance(mu[1], nn.Hardtanh) and -mu[1].min_val == mu[1].max_val):
            # gSDE's clip_mean: mu = Hardtanh(-c, c)(Linear(latent)), then the tanh squash
            transform = PostHead("sb3_clip_squash", clip=float(mu[1].max_val), **_bounds(space))
            mu = mu[0]
        else:
            raise PolicyError(f"{type(model).__name__} actor mean {type(mu).__name__} is neither "
                              "a Linear nor gSDE's Sequential(Linear, Hardtanh(-c, c))")

        def encoder(obs: torch.Tensor) -> torch.Tensor:
            return actor.latent_pi(actor.extract_features(obs, actor.features_extractor))

        return Split(encoder, mu, transform,
                     actor.latent_pi if flat(actor.features_extractor) else None)
    if names & {"TD3", "ARS"}:
        ars = "ARS" in names
        net = policy if ars else policy.actor
        seq = net.action_net if ars else net.mu
        last = _last_linear_index(seq)
        body = seq[:last]

        def encoder(obs: torch.Tensor) -> torch.Tensor:
            return body(features(net, obs, net.features_extractor))

        # ARS: tanh only with squash_output (then unscaled as SAC's), else clipped; argmax
        transform = squash if not ars or policy.squash_output else PostHead("identity")
        return Split(encoder, seq[last], transform,
                     body if flat(net.features_extractor) else None)
    raise PolicyError(f"unsupported SB3 algorithm {type(model).__name__}; supported: {SUPPORTED}")


class PolicyAdapter:
    """A black-box policy seen as ``pi(s) = W f_enc(s) + b`` on its own environment.

    Parameters
    ----------
    split:
        Encoder and head (from :func:`split_sb3`, or built by :mod:`core.agents.torch_module`).
    env_id, wrappers:
        The environment the policy acts in and the wrappers it was trained with.
    observation_space, action_space:
        The spaces the policy network expects (image spaces channel-first for SB3 CNNs).
    normalizer:
        VecNormalize observation statistics, or ``None``.
    algo:
        ``ppo``, ``a2c``, ``dqn``, ``sac``, ``td3`` or ``torch``.
    """

    def __init__(
        self,
        split: Split,
        env_id: str,
        wrappers: WrapperSpec,
        observation_space: gym.Space,
        action_space: gym.Space,
        normalizer: ObsNormalizer | None = None,
        algo: str = "torch",
        source: str = "",
        preprocess: Callable[[np.ndarray], torch.Tensor] | None = None,
    ):
        self.split = split
        self.env_id = env_id
        self.wrappers = wrappers
        self.observation_space = observation_space
        self.action_space = action_space
        self.normalizer = normalizer
        self.algo = algo
        self.source = source
        self._preprocess = preprocess
        self.transpose_images = False
        self._numpy: NumpyMLP | None = None
        self.use_numpy = True  # False: always torch (benchmarks, agreement tests)
        self.head_name: str | None = None  # plain modules: the head Linear's name
        self.batchnorm_train = False  # plain modules: BatchNorm run on batch statistics
        self.output_index: int | None = None  # plain modules: the element of a tuple output
        W, _ = self.head()
        self.n_outputs, self.latent_dim = W.shape

    # -- the split --------------------------------------------------------------------------
    def head(self) -> tuple[np.ndarray, np.ndarray]:
        """``(W [a, d], b [a])`` of the final linear layer, as float32 arrays."""
        lin = self.split.head
        W = lin.weight.detach().cpu().numpy().astype(np.float32)
        b = (lin.bias.detach().cpu().numpy() if lin.bias is not None else np.zeros(W.shape[0]))
        return W, b.astype(np.float32)

    def obs_tensor(self, obs: np.ndarray) -> torch.Tensor:
        """Batch of env observations ``[B, ...]`` → the tensor the network takes."""
        obs = np.asarray(obs)
        if self.transpose_images and self._preprocess is None:  # SB3 transposes by itself
            obs = np.moveaxis(obs, -1, 1)
        if self.normalizer is not None:
            obs = self.normalizer(obs)
        if self._preprocess is not None:
            return self._preprocess(obs)
        return torch.as_tensor(obs, dtype=torch.float32)

    def numpy_mlp(self) -> NumpyMLP | None:
        """The numpy twin of the encoder and head, for vector observations and plain MLPs."""
        if not self.use_numpy:
            return None
        fast = self._numpy
        if fast is None or fast.stale():
            space = self.observation_space
            if (self.split.mlp is None or not isinstance(space, gym.spaces.Box)
                    or len(space.shape or ()) != 1):
                return None
            fast = self._numpy = compile_mlp(self.split.mlp, self.split.head)
        return fast

    def forward(self, obs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``(z [B, d], pi(s) [B, a])`` for a batch of env observations.

        Plain MLP policies on vector observations run through their numpy twin
        (:mod:`core.agents.numpy_mlp`, float32, equal to torch to rounding); everything else
        through torch (:meth:`forward_torch`).
        """
        fast = self.numpy_mlp()
        if fast is None:
            return self.forward_torch(obs)
        obs = np.asarray(obs)
        if self.normalizer is not None:
            obs = self.normalizer(obs)
        return fast(obs)

    @torch.inference_mode()
    def forward_torch(self, obs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """:meth:`forward` through the torch modules (the reference path)."""
        x = self.obs_tensor(obs)
        if self.split.full is not None:
            z, out, _ = self.split.full(x)
        else:
            z = self.split.encoder(x)
            out = self.split.head(z)
        return z.float().numpy(), out.float().numpy()

    def forward_act(self, obs: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(z, pi(s), action)`` for a batch of env observations, in one forward pass.

        The action is the policy's own: for SB3 ``output_to_action(pi(s))``, for a plain
        module its output ``y`` itself (``argmax y``, or ``clip(y, low, high)``), which equals
        ``output_to_action(pi(s))`` to ``1e-6`` (checked when the module was loaded).
        """
        if self.split.full is None:
            z, out = self.forward(obs)
            return z, out, self.output_to_action(out)
        with torch.inference_mode():
            z, out, y = (t.float().numpy() for t in self.split.full(self.obs_tensor(obs)))
        return z, out, self.module_action(y)

    def module_action(self, y: np.ndarray) -> np.ndarray:
        """Env actions from the policy's own outputs ``y [B, a]``: argmax, or clipped to the
        bounds (:meth:`core.agents.transforms.PostHead.act_on`)."""
        return self.split.transform.act_on(y, self.action_space)

    def encode(self, obs: np.ndarray) -> np.ndarray:
        """Latents ``z = f_enc(s)``, shape ``[B, d]``."""
        return self.forward(obs)[0]

    # -- acting -----------------------------------------------------------------------------
    def output_to_action(self, out: np.ndarray) -> np.ndarray:
        """Head outputs ``[B, a]`` → env actions (deterministic), through the post-head transform.

        Discrete: ``argmax pi``; Box: ``clip(g(pi), low, high)`` (``g`` of SAC/TD3 already
        lies within the bounds), see :meth:`core.agents.transforms.PostHead.action`.
        """
        return self.split.transform.action(out, self.action_space)

    def act(self, obs: np.ndarray) -> np.ndarray:
        """Deterministic env actions for a batch of observations (the policy's own)."""
        return self.forward_act(obs)[2]

    def make_vec_env(self, n_envs: int = 1, seed: int | None = None, render_mode: str | None = None,
                     lean: bool = False):
        """The env this policy acts in, with its training wrappers; checks the spaces fit.

        ``lean=True`` gives a :class:`core.agents.envs.LeanVecEnv` (no Monitor, faster rollouts).
        """
        make = make_lean_vec_env if lean else make_vec_env
        venv = make(self.env_id, n_envs, self.wrappers, seed=seed, render_mode=render_mode)
        self.check_spaces(venv.observation_space, venv.action_space)
        return venv

    def check_spaces(self, obs_space: gym.Space, act_space: gym.Space) -> None:
        """Raise :class:`PolicyError` unless the env's spaces are the policy's."""
        want = self.observation_space.shape
        got = obs_space.shape
        if want != got:
            if len(got) == 3 and want == (got[2], got[0], got[1]):
                self.transpose_images = True
            else:
                raise PolicyError(
                    f"policy {self.source or ''} expects observations of shape {want} but env "
                    f"{self.env_id!r} gives {got}"
                )
        if type(act_space) is not type(self.action_space) or getattr(act_space, "shape", None) != getattr(
            self.action_space, "shape", None
        ) or getattr(act_space, "n", None) != getattr(self.action_space, "n", None):
            raise PolicyError(
                f"policy {self.source or ''} acts in {self.action_space} but env {self.env_id!r} "
                f"expects {act_space}"
            )

    def describe(self) -> dict:
        """A JSON-friendly summary for ``ppa info``."""
        return {
            "source": self.source,
            "algo": self.algo,
            "env_id": self.env_id,
            "wrappers": self.wrappers.to_dict(),
            "normalized_obs": self.normalizer is not None,
            "observation_shape": list(self.observation_space.shape or ()),
            "action_space": str(self.action_space),
            "latent_dim": int(self.latent_dim),
            "head_outputs": int(self.n_outputs),
            "head": self.head_name,
            "transform": self.split.transform.to_dict(),
            "batchnorm_train": bool(self.batchnorm_train),
            "output_index": self.output_index,
        }


# -- loading ---------------------------------------------------------------------------------

def load_policy(path: str | Path, env_id: str | None = None, head: str | None = None,
                batchnorm_train: bool | None = None, fallback_env: str | None = None,
                output_index: int | None = None) -> PolicyAdapter:
    """Load a black box as a :class:`PolicyAdapter`.

    ``path`` may be: a directory with ``model.zip`` (and ``model_card.json``,
    ``vecnormalize.pkl``) as ``ppa train`` writes it; an SB3 ``.zip``; an rl-baselines3-zoo
    agent (``<algo>/<Env>_1/<Env>.zip`` or its folder, with ``<Env>/vecnormalize.pkl`` and
    ``config.yml``); a ``.pt``/``.pth`` file holding a pickled ``torch.nn.Module``, a dict
    ``{"module", "env_id", "wrappers", ...}`` or a TorchScript module; or a factory spec
    ``file.py:make`` / ``pkg.module:make`` (:mod:`core.agents.factory`). ``env_id`` overrides
    the env the policy was trained on (a plain module needs one). ``head`` names the head
    Linear of a plain module, ``batchnorm_train`` runs its BatchNorm layers on batch
    statistics (``False``: on their running ones, whatever the agent says; ``None``: as the
    agent says), ``output_index`` picks the element of a tuple output
    (:func:`core.agents.torch_module.adapter_from_agent`). ``fallback_env`` is
    played only by a plain module that names no env of its own (a run's manifest env).
    """
    from core.agents.factory import is_factory_spec, load_factory

    if is_factory_spec(path):
        from core.agents.torch_module import adapter_from_agent

        return adapter_from_agent(load_factory(path), str(path), env_id or None, head,
                                  batchnorm_train, fallback_env, output_index)
    path = Path(path)
    if not path.exists():
        raise PolicyError(f"policy file {path} does not exist")
    if path.suffix in (".pt", ".pth", ".ts", ".jit"):
        return _load_torch(path, env_id, head, batchnorm_train, fallback_env, output_index)
    if head is not None or batchnorm_train or output_index is not None:
        raise PolicyError(f"--head, --batchnorm-train and --output-index apply to plain torch "
                          f"modules and factories; {path} is a Stable-Baselines3 agent")
    zpath, vn_path, card, cfg = find_files(path)
    if not zpath.exists():
        raise PolicyError(f"policy file {zpath} does not exist")
    algo, model = load_sb3(zpath)
    trained_env = card.get("env_id") or cfg.get("env") or zpath.stem
    target = env_id or trained_env
    try:
        resolved = resolve_env_id(target)
    except Exception as e:
        raise PolicyError(f"{zpath}: {e}") from e
    if "wrappers" in card:
        wrappers = WrapperSpec.from_dict(card["wrappers"])
    else:
        wrappers = wrappers_from_zoo(cfg, trained_env)
    normalizer = ObsNormalizer.load(vn_path) if vn_path is not None else None
    split = split_sb3(model)
    policy = model.policy
    policy.set_training_mode(False)

    space = model.observation_space
    if isinstance(space, gym.spaces.Box) and len(space.shape) == 1:
        # a flat Box: SB3's obs_to_tensor (copy, shape checks) comes to this, and costs
        # ~40 us per batch, a tenth of a CartPole collect batch
        def preprocess(obs: np.ndarray) -> torch.Tensor:
            return torch.as_tensor(np.asarray(obs, dtype=np.float32).reshape(-1, *space.shape))
    else:
        def preprocess(obs: np.ndarray) -> torch.Tensor:
            return policy.obs_to_tensor(obs)[0]

    adapter = PolicyAdapter(split, resolved, wrappers, model.observation_space, model.action_space,
                            normalizer, algo, str(zpath), preprocess)
    adapter.model = model
    adapter.card = card
    return adapter


def _load_torch(path: Path, env_id: str | None, head: str | None = None,
                batchnorm_train: bool | None = None, fallback_env: str | None = None,
                output_index: int | None = None) -> PolicyAdapter:
    from core.agents.torch_module import adapter_from_agent, load_torch_file
    from core.types import AgentSpec

    module, meta = load_torch_file(path)
    known = {k: meta[k] for k in ("preprocess", "head", "transform", "wrappers", "batchnorm_train",
                                  "output_index") if k in meta}
    agent = AgentSpec(module, str(meta.get("env_id") or ""), **known)
    return adapter_from_agent(agent, str(path), env_id, head, batchnorm_train, fallback_env,
                              output_index)


def adapter_from_model(model, env_id: str, wrappers: WrapperSpec, normalizer: ObsNormalizer | None,
                       algo: str, source: str = "") -> PolicyAdapter:
    """Wrap an in-memory SB3 model (used during training and in tests)."""
    policy = model.policy
    policy.set_training_mode(False)
    adapter = PolicyAdapter(split_sb3(model), env_id, wrappers, model.observation_space,
                            model.action_space, normalizer, algo, source,
                            lambda obs: policy.obs_to_tensor(obs)[0])
    adapter.model = model
    adapter.card = {}
    return adapter
