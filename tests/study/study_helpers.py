"""Shared builders for the study tests: a throwaway CarRacing policy, a run dir, a study."""

from __future__ import annotations

import json
from pathlib import Path

from core.study.config import BuildSpec

WRAPPERS = {"frame_stack": 4, "action_repeat": 4, "grey_resize": 64}
REAL_POLICY = Path(__file__).resolve().parents[2] / "assets" / "policies" / "CarRacing-v3"


def make_policy(out: Path) -> Path:
    """An untrained SB3 PPO CnnPolicy for CarRacing with a model card (or the real one)."""
    if (REAL_POLICY / "model.zip").exists():
        return REAL_POLICY
    import gymnasium as gym
    import numpy as np
    from stable_baselines3 import PPO

    out.mkdir(parents=True, exist_ok=True)
    if (out / "model.zip").exists():
        return out
    obs = gym.spaces.Box(0, 255, (4, 64, 64), np.uint8)
    act = gym.spaces.Box(np.array([-1, 0, 0], np.float32), np.array([1, 1, 1], np.float32))

    class _Spaces(gym.Env):
        observation_space = obs
        action_space = act

        def reset(self, *, seed=None, options=None):
            return obs.sample(), {}

        def step(self, action):
            return obs.sample(), 0.0, True, False, {}

    model = PPO("CnnPolicy", _Spaces(), n_steps=8, batch_size=8, seed=0, device="cpu")
    model.save(out / "model.zip")
    (out / "model_card.json").write_text(json.dumps({"env_id": "CarRacing-v3", "algo": "ppo",
                                                     "wrappers": WRAPPERS}))
    return out


def make_run(out: Path, policy: Path, steps: int = 40) -> Path:
    """A run dir with a tiny dataset (frames) and a hand-written prototypes.json."""
    from core.dataset import CollectConfig, collect_run, load_dataset

    if not (out / "dataset" / "manifest.json").exists():
        collect_run(CollectConfig(policy=policy, out=out, steps=steps, n_envs=1, frames=True,
                                  progress=False))
    ds = load_dataset(out)
    names = ds.class_names
    protos = [{"class": c, "class_name": names[c], "k": 0, "index": (7 * c + 5) % len(ds),
               "episode": 0, "step": (7 * c + 5) % len(ds)} for c in range(min(3, len(names)))]
    (out / "discovery").mkdir(exist_ok=True)
    (out / "discovery" / "prototypes.json").write_text(json.dumps(protos))
    return out


def small_spec(tmp: Path, policy: Path, run: Path, **kw) -> BuildSpec:
    """A fast build: 2 ID + 1 + 1 OOD scenarios from short episodes."""
    args = dict(policy=str(policy), run=str(run), out=str(tmp / "study"), n_id=2, n_obstacles=1,
                n_shapes=1, max_episodes=2, max_steps=45, warmup=5, clip_len=6, horizon=10,
                frame_size=96)
    args.update(kw)
    return BuildSpec(**args)
