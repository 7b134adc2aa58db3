"""The names an env gives its actions, so classes read "main engine", not "action 2".

Discrete actions: ALE's own ``get_action_meanings()`` for Atari games, and the meanings
gymnasium documents for its classic-control and Box2D envs. Continuous controls: MuJoCo's
actuator names (read from the model), the documented joints of BipedalWalker and the engines
of LunarLanderContinuous. Anything else falls back to ``action i`` / ``a{k}``.
"""

from __future__ import annotations

import warnings

#: Documented meanings of discrete actions (gymnasium's env docs), by env name (no version).
DISCRETE = {
    "CartPole": ("push left", "push right"),
    "Acrobot": ("torque -1", "torque 0", "torque +1"),
    "MountainCar": ("accelerate left", "no acceleration", "accelerate right"),
    "LunarLander": ("noop", "left engine", "main engine", "right engine"),
}

#: Documented names of continuous controls, by env name (no version).
CONTROLS = {
    "CarRacing": ("steer", "gas", "brake"),
    "BipedalWalker": ("hip1", "knee1", "hip2", "knee2"),
    "BipedalWalkerHardcore": ("hip1", "knee1", "hip2", "knee2"),
    "LunarLanderContinuous": ("main engine", "lateral engine"),
    "MountainCarContinuous": ("force",),
    "Pendulum": ("torque",),
}


def _base(env_id: str) -> str:
    name = env_id.split("/")[-1]
    return name.rsplit("-v", 1)[0]


def _ale_meanings(env_id: str, n: int) -> tuple[str, ...] | None:
    try:
        import gymnasium as gym

        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            import ale_py

            gym.register_envs(ale_py)
            env = gym.make(env_id)
        try:
            meanings = env.unwrapped.get_action_meanings()
        finally:
            env.close()
    except Exception:  # noqa: BLE001 - names are a nicety; never block a run on them
        return None
    if len(meanings) != n:
        return None
    return tuple(m.lower().replace("fire", " fire").replace("  ", " ").strip() for m in meanings)


def _mujoco_actuators(env_id: str, n: int) -> tuple[str, ...] | None:
    try:
        import gymnasium as gym
        import mujoco

        env = gym.make(env_id)
        try:
            model = env.unwrapped.model
            names = [mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_ACTUATOR, i)
                     for i in range(model.nu)]
        finally:
            env.close()
    except Exception:  # noqa: BLE001
        return None
    if len(names) != n or any(not nm for nm in names):
        return None
    return tuple(names)


def discrete_names(env_id: str, n: int) -> tuple[str, ...]:
    """Names of the ``n`` discrete actions of ``env_id`` (``action i`` where unknown)."""
    known = DISCRETE.get(_base(env_id))
    if known is not None and len(known) == n:
        return known
    if env_id.startswith("ALE/") or "NoFrameskip" in env_id:
        names = _ale_meanings(env_id, n)
        if names is not None:
            return names
    return tuple(f"action {i}" for i in range(n))


def control_names(env_id: str, n: int) -> tuple[str, ...]:
    """Names of the ``n`` continuous controls of ``env_id`` (``a{k}`` where unknown)."""
    known = CONTROLS.get(_base(env_id))
    if known is not None and len(known) == n:
        return known
    if env_id:
        names = _mujoco_actuators(env_id, n) if _is_mujoco(env_id) else None
        if names is not None:
            return names
    return tuple(f"a{k}" for k in range(n))


def _is_mujoco(env_id: str) -> bool:
    try:
        import gymnasium as gym

        entry = str(gym.spec(env_id).entry_point)
    except Exception:  # noqa: BLE001
        return False
    return "mujoco" in entry
