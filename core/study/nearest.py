"""Which prototype a scenario's decision rests on: the most similar one, per scenario.

The prototype group's page shows every prototype and marks the one the agent's decision at the
clip's last frame rests on most (issue #28, one manipulation): the highest similarity

    sim_j(z) = log((||h(z) - h(z_j)||^2 + 1) / (||h(z) - h(z_j)||^2 + 1e-5))

of the decision's latent ``z = f_enc(s_d)`` to prototype ``j``, where ``h`` is the run's
PW-Net trained on the PPA prototypes (``RUN/pwnet/ppa``) when there is one, and the identity
(the latent itself, PW-Net's similarity of raw latents) when there is none; the study records
which (:attr:`PrototypeSimilarity.source`).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import cv2
import numpy as np

from core.pwnet.scoring import gather, latent_similarities, row_map, saved_rows
from core.types import WrapperSpec


def policy_view(rgb: np.ndarray, w: WrapperSpec) -> np.ndarray:
    """One frame as the policy sees it before stacking: grey and resized when its wrappers say
    so (``H x W x 1``), else the frame itself."""
    if w.grey_resize > 0:
        g = cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY)
        return cv2.resize(g, (w.grey_resize, w.grey_resize), interpolation=cv2.INTER_AREA)[..., None]
    return rgb


def stack(frames: list[np.ndarray], k: int) -> np.ndarray:
    """Channel-last stack of the last ``k`` observations, zero-padded as ``LeanVecEnv``."""
    c = frames[-1].shape[-1]
    out = np.zeros(frames[-1].shape[:-1] + (c * k,), dtype=frames[-1].dtype)
    recent = frames[-k:]
    for j, f in enumerate(recent):
        slot = k - len(recent) + j
        out[..., slot * c:(slot + 1) * c] = f
    return out


def decision_latent(adapter: Any, frames: list[np.ndarray], d: int) -> np.ndarray:
    """The policy's latent ``f_enc(s_d)`` at step ``d`` of an episode's ``frames`` (the
    observation it acted on there): ``[latent_dim]`` float32."""
    w: WrapperSpec = adapter.wrappers
    k = max(1, w.frame_stack)
    views = [policy_view(f, w) for f in frames[max(0, d - k + 1):d + 1]]
    return np.asarray(adapter.encode(stack(views, k)[None]), np.float32)[0]


class PrototypeSimilarity:
    """``sim_j(z)`` of a latent to the study's prototypes (module docstring).

    ``rows``: the dataset rows of the study's prototypes, in the study's order.
    """

    def __init__(self, run: Path, rows: list[int]) -> None:
        from core.data.dataset import load_dataset

        self.rows = [int(r) for r in rows]
        net_dir = Path(run) / "pwnet" / "ppa"
        self.net = None
        if (net_dir / "pwnet.json").is_file():
            from core.pwnet.model import PWNet

            net = PWNet.load(net_dir)
            net_rows = saved_rows(net, net_dir)
            if net_rows is not None:
                self.map = row_map(net_rows, np.asarray(self.rows))  # [P]
                if (self.map >= 0).any():
                    self.net = net
        if self.net is None:
            self.zp = load_dataset(run).latents[self.rows].astype(np.float32)  # [P, d]
        self.source = ("the run's PW-Net trained on the PPA prototypes (RUN/pwnet/ppa)"
                       if self.net is not None else
                       "latent similarity (the run has no PW-Net on the PPA prototypes)")

    def __call__(self, z: np.ndarray) -> np.ndarray:
        """``[P]`` similarities (``nan`` for a prototype the PW-Net lacks)."""
        if self.net is None:
            return latent_similarities(z, self.zp)
        s = np.asarray(self.net.similarities(np.asarray(z, np.float32)[None]), np.float64)[0]
        return gather(s, self.map)


def nearest_record(sims: np.ndarray, ids: list[str]) -> dict[str, Any]:
    """What a scenario records: the most similar prototype's id and every similarity (4
    decimals: the same bytes from a rebuild on this machine)."""
    best = int(np.nanargmax(sims))
    return {"nearest_prototype": ids[best],
            "similarities": {i: (None if not np.isfinite(s) else round(float(s), 4))
                             for i, s in zip(ids, sims)}}
