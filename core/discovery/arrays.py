"""Discovery's artifacts on disk as numpy arrays: ``proxies.npz`` and ``patches.npz``.

No torch here: the viewer reads a run's discovery through these without importing torch
(about 180 MB and seconds of start-up). :mod:`.proxies` and :mod:`.patches` re-export them and
build their torch types on top (:func:`core.discovery.patches.load_patches`).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np


@dataclass(frozen=True)
class ProxyArrays:
    """Trained proxies as arrays, as ``RUN/discovery/proxies.npz`` holds them."""

    theta_q: np.ndarray  # [P, D] float32, as trained (not normalised)
    theta_m: np.ndarray  # [P, D] float32, the momentum copy (what grounding reads)
    labels: np.ndarray  # [P] int64, class of each proxy

    def save(self, path: str | Path) -> None:
        """Write ``proxies.npz`` (keys ``theta_q``, ``theta_m``, ``proxy_labels``)."""
        np.savez(path, theta_q=self.theta_q, theta_m=self.theta_m, proxy_labels=self.labels)

    @classmethod
    def load(cls, path: str | Path) -> ProxyArrays:
        """Read ``proxies.npz``; raises ValueError when the shapes do not agree."""
        with np.load(path, allow_pickle=False) as f:
            q, m = f["theta_q"].astype(np.float32), f["theta_m"].astype(np.float32)
            labels = f["proxy_labels"].astype(np.int64)
        if q.ndim != 2 or q.shape != m.shape or labels.shape != (len(q),):
            raise ValueError(f"{path}: theta_q {q.shape}, theta_m {m.shape} and proxy_labels "
                             f"{labels.shape} do not agree (expected [P, D], [P, D], [P])")
        return cls(q, m, labels)


@dataclass(frozen=True)
class PatchArrays:
    """The viewer's patches as ``RUN/discovery/patches.npz`` holds them (CPU arrays).

    ``anchors`` [A] and ``members`` [A, L] (-1 padded, anchor first) are dataset rows;
    ``centers`` [A, D] and ``bases`` [A, D, m] float64.
    """

    anchors: np.ndarray
    members: np.ndarray
    centers: np.ndarray
    bases: np.ndarray

    @property
    def counts(self) -> np.ndarray:
        """Number of members per patch, [A] int64."""
        return (self.members >= 0).sum(1)

    def __len__(self) -> int:
        return len(self.anchors)

    @classmethod
    def load(cls, path: str | Path) -> PatchArrays:
        """Read ``patches.npz`` (:func:`save_patches`).

        Raises
        ------
        ValueError
            A key is missing or the shapes do not agree.
        """
        with np.load(path, allow_pickle=False) as f:
            anchors, members = f["anchor_idx"].astype(np.int64), f["members"].astype(np.int64)
            centers, bases = f["centers"].astype(np.float64), f["bases"].astype(np.float64)
        A = len(anchors)
        if members.shape[0] != A or centers.shape[0] != A or bases.ndim != 3 or bases.shape[:2] != (
                A, centers.shape[1]):
            raise ValueError(f"{path}: inconsistent shapes anchor_idx {anchors.shape}, members "
                             f"{members.shape}, centers {centers.shape}, bases {bases.shape} "
                             f"(expected [A], [A, L], [A, D], [A, D, m])")
        return cls(anchors, members, centers, bases)


def save_patches(path: str | Path, patches: dict[str, np.ndarray]) -> None:
    """Write :meth:`core.discovery.PPA.patch_summary`'s patches to ``patches.npz``.

    Keys: ``anchor_idx`` [A] int64 (dataset rows), ``members`` [A, L] int64 (-1 padded),
    ``centers`` [A, D] float32, ``bases`` [A, D, m] float32.
    """
    np.savez(path, **{k: patches[k] for k in ("anchor_idx", "members", "centers", "bases")})
