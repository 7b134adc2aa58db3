"""VIPER (Bastani et al. 2018): a decision-tree policy distilled from the black box by DAgger.

Iteration 0's data is the run's dataset (the black box's own rollouts, with their symbolic
observations). Every iteration then

1. resamples the aggregated states with probability proportional to the teacher's
   criticality (discrete actions) or uniformly (continuous actions) and fits a
   scikit-learn tree on the teacher's actions there (``DecisionTreeClassifier``, or a
   multi-output ``DecisionTreeRegressor`` for continuous actions);
2. scores the tree on fresh validation episodes (the same validation seeds every iteration,
   none of them used for training or for the final evaluation);
3. rolls the tree out, labels the states it visits with the teacher's action and adds them.

The tree of the best-scoring iteration is kept.

Criticality is ``max_a out(s) - min_a out(s)`` of the black box's head output: for DQN the
head outputs Q values, so this is ``max Q - min Q`` (QR-DQN: of its quantile means); for PPO / A2C the head outputs logits,
and because log-softmax shifts all logits equally it is exactly the gap in action
log-probabilities ``max log pi - min log pi``.

Pixel envs have no symbolic state: VIPER is "N/A" there (a :class:`PPAError` says so).
"""

from __future__ import annotations

import time
from dataclasses import asdict, dataclass
from typing import Any

import gymnasium as gym
import numpy as np
from sklearn.tree import DecisionTreeClassifier, DecisionTreeRegressor

from core.data.rollout import evaluate_episodes
from core.errors import PPAError

VALIDATION_SEED = 700_000
DAGGER_SEED = 800_000


@dataclass
class VIPERConfig:
    """Knobs of VIPER's DAgger loop and of its tree."""

    max_depth: int = 12
    """Maximum depth of the decision tree."""
    iterations: int = 8
    """DAgger iterations (trees fitted)."""
    episodes_per_iteration: int = 5
    """Episodes the current tree plays per iteration; their states are labelled by the teacher."""
    validation_episodes: int = 5
    """Fresh episodes every tree is scored on (the best-scoring tree is kept)."""
    max_samples: int = 30_000
    """States resampled (with replacement, by criticality) for every fit."""
    max_steps: int | None = None
    """Cap on the length of every rollout (None: the env's own limit)."""
    seed: int = 0
    """Seed of resampling, tree fitting and rollout episode seeds."""

    def to_dict(self) -> dict[str, Any]:
        """The config as a JSON-able dict."""
        return asdict(self)


def criticality(outputs: np.ndarray) -> np.ndarray:
    """``max_a out - min_a out`` per row of head outputs ``[n, a]`` (see the module docstring)."""
    out = np.asarray(outputs, np.float64)
    return out.max(axis=1) - out.min(axis=1)


class VIPER:
    """A VIPER decision-tree policy, scikit-learn style: ``VIPER(config).fit(adapter, obs)``.

    Parameters
    ----------
    config : VIPERConfig, optional

    Attributes
    ----------
    tree_ : DecisionTreeClassifier or DecisionTreeRegressor
        The kept tree.
    best_iteration_ : int
        Which DAgger iteration produced it.
    history_ : list of dict
        Per iteration: samples aggregated, validation mean return, tree depth and leaves.
    discrete_ : bool
        Whether the action space is discrete.
    fit_time_s_ : float
    """

    def __init__(self, config: VIPERConfig | None = None) -> None:
        self.config = config

    def fit(self, adapter, obs: np.ndarray | None, progress: bool = False) -> VIPER:
        """Distil ``adapter`` (a :class:`core.agents.policy.PolicyAdapter`) into a tree.

        Parameters
        ----------
        adapter : PolicyAdapter
            The teacher; its env is used for the rollouts.
        obs : ndarray [n, ...] or None
            The dataset's observations (``Dataset.obs``; ``None`` for pixel envs).
        progress : bool
            Show progress bars.

        Returns
        -------
        VIPER
            ``self``.
        """
        cfg = self.config or VIPERConfig()
        if obs is None:
            raise PPAError(f"VIPER is N/A on {adapter.env_id}: it needs symbolic observations, and "
                           f"this dataset stores none (pixel observations are not kept)")
        if cfg.max_depth < 1 or cfg.iterations < 1 or cfg.max_samples < 1:
            raise PPAError(f"VIPER needs max_depth, iterations and max_samples >= 1; got {cfg}")
        space = adapter.action_space
        if not isinstance(space, gym.spaces.Discrete | gym.spaces.Box):
            raise PPAError(f"VIPER supports Discrete and Box actions, not {space}")
        self.discrete_ = isinstance(space, gym.spaces.Discrete)
        self._space = space
        t0 = time.time()
        rng = np.random.default_rng(cfg.seed)
        X = np.asarray(obs, np.float32).reshape(len(obs), -1)
        Y, W = self._label(adapter, X)
        best = (-np.inf, None, -1)
        self.history_ = []
        for it in range(cfg.iterations):
            tree = self._fit_tree(X, Y, W, rng)
            act = self._acting(tree)
            val = evaluate_episodes(act, lambda: adapter.make_vec_env(1), cfg.validation_episodes,
                                    VALIDATION_SEED + 1000 * cfg.seed, progress, "viper validate",
                                    cfg.max_steps)
            self.history_.append({"iteration": it, "samples": int(len(X)), "validation_return": val.mean,
                                  "depth": int(tree.get_depth()), "leaves": int(tree.get_n_leaves())})
            if val.mean > best[0]:
                best = (val.mean, tree, it)
            if it == cfg.iterations - 1:
                break
            seen: list[np.ndarray] = []

            def record(o, _act=act, _seen=seen):
                _seen.append(np.asarray(o, np.float32).reshape(len(o), -1))
                return _act(o)

            evaluate_episodes(record, lambda: adapter.make_vec_env(1), cfg.episodes_per_iteration,
                              DAGGER_SEED + 1000 * cfg.seed + it * cfg.episodes_per_iteration,
                              progress, "viper dagger", cfg.max_steps)
            new = np.concatenate(seen)
            y_new, w_new = self._label(adapter, new)
            X = np.concatenate([X, new])
            Y = np.concatenate([Y, y_new])
            W = np.concatenate([W, w_new])
        self.tree_, self.best_iteration_ = best[1], best[2]
        self.fit_time_s_ = time.time() - t0
        return self

    def _label(self, adapter, X: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        outs = []
        for s in range(0, len(X), 4096):
            chunk = X[s:s + 4096].reshape((-1, *adapter.observation_space.shape)) \
                if adapter.observation_space.shape else X[s:s + 4096]
            outs.append(adapter.forward(chunk)[1])
        out = np.concatenate(outs)
        act = adapter.output_to_action(out)
        if self.discrete_:
            return np.asarray(act, np.int64), criticality(adapter.split.transform.per_action(out))
        return np.asarray(act, np.float32).reshape(len(X), -1), np.ones(len(X))

    def _fit_tree(self, X: np.ndarray, Y: np.ndarray, W: np.ndarray, rng: np.random.Generator):
        cfg = self.config or VIPERConfig()
        p = W / W.sum() if W.sum() > 0 else None
        pick = rng.choice(len(X), size=cfg.max_samples, replace=True, p=p)
        seed = int(rng.integers(2**31 - 1))
        cls = DecisionTreeClassifier if self.discrete_ else DecisionTreeRegressor
        return cls(max_depth=cfg.max_depth, random_state=seed).fit(X[pick], Y[pick])

    def _acting(self, tree):
        def act(obs: np.ndarray) -> np.ndarray:
            a = tree.predict(np.asarray(obs, np.float32).reshape(len(obs), -1))
            if self.discrete_:
                return a.astype(np.int64)
            return np.clip(a.reshape(len(obs), -1), self._space.low, self._space.high).astype(np.float32)

        return act

    def predict(self, obs: np.ndarray) -> np.ndarray:
        """Env actions for a batch of raw env observations."""
        if not hasattr(self, "tree_"):
            raise PPAError("this VIPER is not fitted yet; call fit()")
        return self._acting(self.tree_)(obs)

    __call__ = predict
