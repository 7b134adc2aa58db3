"""A policy that acts through a PW-Net only: black-box encoder -> PW-Net -> action."""

from __future__ import annotations

import numpy as np

from core.pwnet.model import PWNet


class PWNetPolicy:
    """``obs -> z = f_enc(obs) -> PW-Net -> action``; the black box's head is never used.

    Parameters
    ----------
    adapter : core.agents.policy.PolicyAdapter
        The black box (its encoder and observation preprocessing are used).
    pwnet : PWNet
        A fitted PW-Net on that encoder's latents.
    """

    def __init__(self, adapter, pwnet: PWNet) -> None:
        self.adapter = adapter
        self.pwnet = pwnet

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        """Env actions for a batch of observations (``[B]`` indices or ``[B, A]`` vectors)."""
        z = self.adapter.encode(obs)
        act = self.pwnet.predict(z)
        if self.pwnet.spec_.kind == "discrete":
            return np.asarray(act, dtype=np.int64)
        space = self.adapter.action_space
        return np.clip(act, space.low, space.high).astype(np.float32)
