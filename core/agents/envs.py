"""Building environments with the wrappers a policy was trained with."""

from __future__ import annotations

import dataclasses
import difflib
import functools
import os
import re
import warnings
from collections.abc import Callable

import cv2
import gymnasium as gym
import numpy as np

from core.errors import EnvError
from core.types import WrapperSpec

os.environ.setdefault("SDL_VIDEODRIVER", "dummy")
os.environ.setdefault("SDL_AUDIODRIVER", "dummy")

_EXTRA_NAMESPACES_LOADED = False
NO_WRAPPERS = WrapperSpec()


def _load_namespaces() -> None:
    """Register optional env families (Atari) if their packages are installed."""
    global _EXTRA_NAMESPACES_LOADED
    if _EXTRA_NAMESPACES_LOADED:
        return
    _EXTRA_NAMESPACES_LOADED = True
    try:  # pragma: no cover - depends on ale-py being installed
        import ale_py

        gym.register_envs(ale_py)
    except ImportError:
        pass


def _versions(env_id: str) -> list[str]:
    """The registered versions of ``env_id``'s env (``Hopper-v3`` -> ``Hopper-v2`` .. ``-v5``),
    oldest first; empty for an id without a ``-vN`` suffix."""
    m = re.fullmatch(r"(.+)-v(\d+)", env_id)
    if not m:
        return []
    base = re.escape(m.group(1))
    return [k for _, k in sorted((int(k.rsplit("-v", 1)[1]), k) for k in gym.envs.registry
                                 if re.fullmatch(base + r"-v\d+", k))]


@functools.cache
def missing_package(env_id: str) -> str | None:
    """Why the registered ``env_id`` cannot be built here (an optional package it needs, as
    gymnasium words it: ``Hopper-v3`` needs mujoco-py), or ``None`` when it builds.

    The env is built once per process to find out (and closed); any other failure is left
    to :func:`make_env` to report.
    """
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            gym.make(env_id, disable_env_checker=True).close()
    except (ImportError, gym.error.DependencyNotInstalled) as e:
        text = str(e).strip()
        return text.splitlines()[0] if text else type(e).__name__
    except Exception:  # noqa: BLE001 - not a missing package: make_env says what it is
        return None
    return None


def resolve_env_id(env_id: str) -> str:
    """Return a registered env id for ``env_id`` that can be built here.

    An id whose version is not registered but another version of the same env is (say
    ``LunarLander-v2`` where gymnasium ships ``LunarLander-v3``) resolves to the newest
    registered version, with a warning. So does a registered version that needs an optional
    package this install lacks (``Hopper-v3`` needs mujoco-py): it resolves to the newest
    version that builds (``Hopper-v5``). Anything else unknown is an :class:`EnvError`, as is
    an env of which no version builds.
    """
    _load_namespaces()
    registry = gym.envs.registry
    versions = _versions(env_id)
    if env_id in registry:
        why = missing_package(env_id)
        if why is None:
            return env_id
        built = [v for v in reversed(versions) if v != env_id and missing_package(v) is None]
        if not built:
            raise EnvError(f"env {env_id!r} cannot be built here: {why}")
        warnings.warn(
            f"env {env_id!r} cannot be built here ({why}); playing it on {built[0]!r} instead "
            f"(dynamics may differ slightly; --env {built[0]} says so and silences this)",
            UserWarning,
            stacklevel=2,
        )
        return built[0]
    if versions:
        newest = resolve_env_id(versions[-1])
        warnings.warn(
            f"env {env_id!r} is not registered in this gymnasium; playing it on {newest!r} "
            "instead (dynamics may differ slightly)",
            UserWarning,
            stacklevel=2,
        )
        return newest
    close = difflib.get_close_matches(env_id, list(registry), n=3)
    hint = f"; did you mean {', '.join(close)}?" if close else ""
    raise EnvError(f"unknown env id {env_id!r}{hint}")


class ActionRepeat(gym.Wrapper):
    """Repeat each action ``k`` times, summing rewards; stops early at episode end."""

    def __init__(self, env: gym.Env, k: int):
        super().__init__(env)
        self.k = k

    def step(self, action):
        total = 0.0
        for _ in range(self.k):
            obs, reward, terminated, truncated, info = self.env.step(action)
            total += float(reward)
            if terminated or truncated:
                break
        return obs, total, terminated, truncated, info


class GreyResize(gym.ObservationWrapper):
    """RGB ``(H, W, 3)`` uint8 → grey ``(size, size, 1)`` uint8 (INTER_AREA)."""

    def __init__(self, env: gym.Env, size: int):
        super().__init__(env)
        self.size = size
        self.observation_space = gym.spaces.Box(0, 255, (size, size, 1), np.uint8)

    def observation(self, obs: np.ndarray) -> np.ndarray:
        grey = cv2.cvtColor(obs, cv2.COLOR_RGB2GRAY)
        return cv2.resize(grey, (self.size, self.size), interpolation=cv2.INTER_AREA)[..., None]


def make_env(
    env_id: str,
    wrappers: WrapperSpec = NO_WRAPPERS,
    render_mode: str | None = None,
    fast_render: bool = False,
    **make_kwargs,
) -> gym.Env:
    """One env with the policy's wrappers (frame stacking is done on the VecEnv).

    ``fast_render`` swaps CarRacing's observation renderer for
    :class:`core.agents.carracing_fast.FastCarRacingPixels` (training only).
    """
    env_id = resolve_env_id(env_id)
    target: str | gym.envs.registration.EnvSpec = env_id
    if make_kwargs.pop("order_enforce", True) is False:
        target = dataclasses.replace(gym.spec(env_id), order_enforce=False)
    if wrappers.atari:
        # ALE v5 skips 4 frames itself; AtariWrapper's MaxAndSkip does the skipping (and the
        # max over the last two frames), so the emulator must step one frame at a time.
        make_kwargs.setdefault("frameskip", 1)
    try:
        env = gym.make(target, render_mode=render_mode, **make_kwargs)
    except gym.error.Error as e:  # pragma: no cover - depends on optional packages
        raise EnvError(f"cannot build env {env_id!r}: {e}") from e
    except ImportError as e:  # pragma: no cover
        raise EnvError(f"env {env_id!r} needs an optional package: {e}") from e
    if fast_render:
        from core.agents.carracing_fast import FastCarRacingPixels

        env = FastCarRacingPixels(env)
    if wrappers.atari:
        from stable_baselines3.common.atari_wrappers import AtariWrapper

        env = AtariWrapper(env, terminal_on_life_loss=False)
    if wrappers.action_repeat > 1:
        env = ActionRepeat(env, wrappers.action_repeat)
    if wrappers.grey_resize > 0:
        env = GreyResize(env, wrappers.grey_resize)
    return env


def env_fns(
    env_id: str, n_envs: int, wrappers: WrapperSpec, render_mode: str | None = None,
    fast_render: bool = False,
) -> list[Callable[[], gym.Env]]:
    """Factories for ``n_envs`` copies of the env, each wrapped in SB3's ``Monitor``."""
    from stable_baselines3.common.monitor import Monitor

    def factory() -> gym.Env:
        return Monitor(make_env(env_id, wrappers, render_mode=render_mode, fast_render=fast_render))

    return [factory for _ in range(n_envs)]


def make_vec_env(
    env_id: str,
    n_envs: int = 1,
    wrappers: WrapperSpec = NO_WRAPPERS,
    seed: int | None = None,
    render_mode: str | None = None,
):
    """A ``DummyVecEnv`` (plus ``VecFrameStack``) as the policy saw it in training.

    Observation normalisation (VecNormalize) is *not* applied here: the policy adapter owns
    it, so that datasets record what the encoder really received.
    """
    from stable_baselines3.common.vec_env import DummyVecEnv, VecFrameStack

    venv = DummyVecEnv(env_fns(env_id, n_envs, wrappers, render_mode))
    if seed is not None:
        venv.seed(seed)
    if wrappers.frame_stack > 1:
        venv = VecFrameStack(venv, wrappers.frame_stack)
    return venv


def env_slug(env_id: str) -> str:
    """A file-system friendly name: ``ALE/Pong-v5`` → ``ALE-Pong-v5``."""
    return env_id.replace("/", "-")


class LeanVecEnv:
    """``n`` envs stepped in a loop with auto-reset: the subset of SB3's ``VecEnv`` that
    rollouts need, without Monitor bookkeeping or per-step deep copies of ``infos``.

    Semantics match ``DummyVecEnv`` (+ ``VecFrameStack`` when ``frame_stack > 1``, channels
    last): env ``i`` is reset with seed ``seed + i`` after :meth:`seed`, a finished episode
    is reset at once and its last observation stored in ``info["terminal_observation"]``.
    """

    def __init__(self, fns: list[Callable[[], gym.Env]], frame_stack: int = 1):
        self.envs = [f() for f in fns]
        self.num_envs = len(self.envs)
        self.frame_stack = frame_stack
        space = self.envs[0].observation_space
        self.action_space = self.envs[0].action_space
        if frame_stack > 1:
            low = np.repeat(space.low, frame_stack, axis=-1)
            high = np.repeat(space.high, frame_stack, axis=-1)
            space = gym.spaces.Box(low, high, dtype=space.dtype)
        self.observation_space = space
        self._single_shape = self.envs[0].observation_space.shape
        self._seeds: list[int | None] = [None] * self.num_envs
        self._stack = np.zeros((self.num_envs, *space.shape), dtype=space.dtype)

    def seed(self, seed: int | None = None) -> None:
        self._seeds = [None if seed is None else seed + i for i in range(self.num_envs)]

    def _put(self, i: int, obs: np.ndarray, reset: bool) -> None:
        if self.frame_stack == 1:
            self._stack[i] = obs
            return
        c = self._single_shape[-1]
        if reset:
            self._stack[i] = 0
        else:
            self._stack[i] = np.roll(self._stack[i], -c, axis=-1)
        self._stack[i, ..., -c:] = obs

    def reset(self) -> np.ndarray:
        for i, env in enumerate(self.envs):
            obs, _ = env.reset(seed=self._seeds[i])
            self._put(i, obs, reset=True)
        self._seeds = [None] * self.num_envs
        return self._stack.copy()

    def step(self, actions: np.ndarray):
        rewards = np.zeros(self.num_envs, dtype=np.float32)
        dones = np.zeros(self.num_envs, dtype=bool)
        infos: list[dict] = []
        if isinstance(self.action_space, gym.spaces.Discrete):
                # numpy int64 scalars: Discrete.contains (asserted in every step) takes the fast path
            actions = list(np.asarray(actions, dtype=np.int64).reshape(-1))
        stack, single = self._stack, self.frame_stack == 1
        for i, env in enumerate(self.envs):
            obs, r, term, trunc, info = env.step(actions[i])
            rewards[i] = r
            if single and not (term or trunc):  # the common case, inlined
                stack[i] = obs
                infos.append(info)
                continue
            if term or trunc:
                dones[i] = True
                if self.frame_stack > 1:  # as VecFrameStack: the stacked last observation
                    self._put(i, obs, reset=False)
                    obs = self._stack[i].copy()
                info = dict(info, terminal_observation=obs, TimeLimit_truncated=trunc and not term)
                obs, _ = env.reset()
                self._put(i, obs, reset=True)
            else:
                self._put(i, obs, reset=False)
            infos.append(info)
        return self._stack.copy(), rewards, dones, infos

    def get_images(self) -> list[np.ndarray]:
        return [env.render() for env in self.envs]

    def close(self) -> None:
        for env in self.envs:
            env.close()


def make_lean_vec_env(env_id: str, n_envs: int = 1, wrappers: WrapperSpec = NO_WRAPPERS,
                      seed: int | None = None, render_mode: str | None = None) -> LeanVecEnv:
    """A :class:`LeanVecEnv` with the policy's wrappers (for fast rollouts)."""
    # the passive env checker only inspects the first step, and LeanVecEnv always resets before
    # stepping (what OrderEnforcing checks): skipping both saves two wrapper calls per step
    fns = [lambda: make_env(env_id, wrappers, render_mode=render_mode, disable_env_checker=True,
                            order_enforce=False) for _ in range(n_envs)]
    venv = LeanVecEnv(fns, wrappers.frame_stack)
    venv.seed(seed)
    return venv
