"""Action discretisation (paper §"Action Discretization", with our sign split; see
docs/method.md, "Action discretisation").

Discrete actions are their own class. For a continuous action vector ``a`` (in the env's
units), every control whose range is signed (``low < 0 < high``) is split into its two
one-sided parts ``max(0, -a_k)`` ("negative") and ``max(0, a_k)`` ("positive"); unsigned
controls are kept as they are. The restructured vector ``u`` is ordered: unsigned controls in
their original order, then each signed control's (negative, positive) pair. The class is

    c = argmax_j sigmoid(|u_j|)

so CarRacing (steer, gas, brake) gives ``[gas, brake, left, right]`` (4 classes),
BipedalWalker 8 and HumanoidStandup 34. Each class has a canonical action: one control at
+1 or -1 (the sign of its one-sided part), the rest 0 — the row of PW-Net's fixed ``W'``.
"""

from __future__ import annotations

from dataclasses import dataclass

import gymnasium as gym
import numpy as np

from core.data.action_names import control_names, discrete_names


@dataclass(frozen=True)
class Discretizer:
    """Maps actions to class labels; one per action space."""

    kind: str
    """``discrete`` or ``box``."""
    n_classes: int
    class_names: tuple[str, ...]
    control: tuple[int, ...] = ()
    """For box spaces: which action component each class reads."""
    sign: tuple[int, ...] = ()
    """For box spaces: +1 (positive part or unsigned control) or -1 (negative part)."""

    @classmethod
    def for_space(cls, space: gym.Space, env_id: str = "") -> Discretizer:
        """The discretiser of ``space``, with the names ``env_id`` gives its actions."""
        if isinstance(space, gym.spaces.Discrete):
            n = int(space.n)
            return cls("discrete", n, discrete_names(env_id, n))
        if isinstance(space, gym.spaces.Box) and len(space.shape) == 1:
            low, high = space.low, space.high
            signed = [bool(lo < 0 < hi) for lo, hi in zip(low, high, strict=True)]
            control: list[int] = []
            sign: list[int] = []
            names: list[str] = []
            car = env_id.startswith("CarRacing")
            ctrl_names = (("steer", "gas", "brake") if car and len(signed) == 3
                          else control_names(env_id, len(signed)))
            for k, s in enumerate(signed):
                if not s:
                    control.append(k)
                    sign.append(1)
                    names.append(ctrl_names[k])
            for k, s in enumerate(signed):
                if s:
                    control += [k, k]
                    sign += [-1, 1]
                    if car and k == 0:
                        names += ["left", "right"]
                    else:
                        names += [f"{ctrl_names[k]}-", f"{ctrl_names[k]}+"]
            return cls("box", len(names), tuple(names), tuple(control), tuple(sign))
        raise ValueError(f"cannot discretise action space {space}")

    def restructure(self, actions: np.ndarray) -> np.ndarray:
        """Continuous actions ``[n, A]`` → one-sided parts ``u`` ``[n, n_classes]``."""
        a = np.asarray(actions, dtype=np.float64)
        ctrl = np.asarray(self.control)
        sgn = np.asarray(self.sign, dtype=np.float64)
        return np.maximum(0.0, a[:, ctrl] * sgn)

    def labels(self, actions: np.ndarray) -> np.ndarray:
        """Class label per action, int64 ``[n]``."""
        if self.kind == "discrete":
            return np.asarray(actions, dtype=np.int64).reshape(-1)
        u = self.restructure(actions)
        return (1.0 / (1.0 + np.exp(-np.abs(u)))).argmax(axis=1).astype(np.int64)

    def canonical_actions(self, action_dim: int) -> np.ndarray:
        """``W'`` rows: class ``c`` → one control at ``sign_c``, float32 ``[n_classes, A]``."""
        W = np.zeros((self.n_classes, action_dim), dtype=np.float32)
        for c, (k, s) in enumerate(zip(self.control, self.sign, strict=True)):
            W[c, k] = s
        return W
