"""Per-environment training recipes, in one table (as rl-baselines3-zoo's ``hyperparams/``).

Values are SB3 keyword arguments. A string ``"lin_<x>"`` is a learning-rate or clip-range
schedule decaying linearly from ``x`` to 0. Recipes for the cheap envs follow the zoo's
tuned settings; the pixel envs use action repeat to make the most of ~60 render steps/s.
"""

from __future__ import annotations

from core.errors import EnvError
from core.types import AlgoSpec, DaggerSettings, WrapperSpec

REGISTRY: dict[str, AlgoSpec] = {
    "CartPole-v1": AlgoSpec(
        algo="ppo", policy="MlpPolicy", timesteps=100_000, n_envs=8,
        hyperparams=dict(n_steps=32, batch_size=256, gae_lambda=0.8, gamma=0.98, n_epochs=20,
                         ent_coef=0.0, learning_rate="lin_0.001", clip_range="lin_0.2"),
    ),
    "Acrobot-v1": AlgoSpec(
        algo="ppo", policy="MlpPolicy", timesteps=500_000, n_envs=16, normalize=True,
        hyperparams=dict(n_steps=256, gae_lambda=0.94, gamma=0.99, n_epochs=4, ent_coef=0.0),
    ),
    "LunarLander-v3": AlgoSpec(
        algo="ppo", policy="MlpPolicy", timesteps=1_200_000, n_envs=16,
        hyperparams=dict(n_steps=1024, batch_size=64, gae_lambda=0.98, gamma=0.999, n_epochs=4,
                         ent_coef=0.01),
    ),
    "BipedalWalker-v3": AlgoSpec(
        algo="ppo", policy="MlpPolicy", timesteps=5_000_000, n_envs=32, normalize=True,
        hyperparams=dict(n_steps=2048, batch_size=64, gae_lambda=0.95, gamma=0.999, n_epochs=10,
                         ent_coef=0.0, learning_rate=3e-4, clip_range=0.18),
    ),
    "HumanoidStandup-v5": AlgoSpec(
        algo="ppo", policy="MlpPolicy", timesteps=600_000, n_envs=4, normalize=True,
        hyperparams=dict(n_steps=512, batch_size=256, n_epochs=5, gamma=0.99, gae_lambda=0.95,
                         learning_rate=3e-4, policy_kwargs=dict(net_arch=[256, 256])),
    ),
    # PPO from pixels reached a return of ~0 after 147k agent steps (1.7 h) here; the pixel
    # CNN is instead trained by DAgger from a privileged pure-pursuit teacher (core/agents/dagger.py).
    # The PPO object only carries the CnnPolicy; ``timesteps`` is unused (rounds count).
    "CarRacing-v3": AlgoSpec(
        algo="ppo", policy="CnnPolicy", timesteps=0, n_envs=8, fast_render=True,
        wrappers=WrapperSpec(frame_stack=4, action_repeat=4, grey_resize=64),
        hyperparams=dict(policy_kwargs=dict(net_arch=dict(pi=[256], vf=[256]))),
        dagger=DaggerSettings(teacher="carracing_pursuit", rounds=12, episodes_per_round=16,
                              beta=0.5, steer_noise=0.1, epochs=4, batch_size=128,
                              learning_rate=3e-4),
    ),
    "ALE/Pong-v5": AlgoSpec(
        algo="ppo", policy="CnnPolicy", timesteps=10_000_000, n_envs=8,
        wrappers=WrapperSpec(atari=True, frame_stack=4),
        # NatureCNN with a 256-d (not 512-d) feature layer: the resumable checkpoint (weights +
        # Adam state) stays under the 20 MB a committed file may have (512-d: 20.7 MB)
        hyperparams=dict(n_steps=128, n_epochs=4, batch_size=256, learning_rate="lin_2.5e-4",
                         clip_range="lin_0.1", vf_coef=0.5, ent_coef=0.01,
                         policy_kwargs=dict(features_extractor_kwargs=dict(features_dim=256))),
    ),
}


def get_spec(env_id: str) -> AlgoSpec:
    """The registry recipe for ``env_id``, or a :class:`EnvError` listing the known ids."""
    try:
        return REGISTRY[env_id]
    except KeyError:
        known = ", ".join(sorted(REGISTRY))
        raise EnvError(
            f"no training recipe for env {env_id!r}; known envs: {known}"
        ) from None
