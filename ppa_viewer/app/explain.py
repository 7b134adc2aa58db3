"""Per-state explanations: PW-Net action, similarity to every prototype, contributions.

With a trained PW-Net for the selected prototype set (``RUN/pwnet/<source>/``, loaded
through ``core.pwnet`` when that package is installed), similarities and the action come
from it. Without one, :class:`LatentScorer` stands in and says so in the panel: the
k-means baseline's rule (METHOD.md), i.e. ``d_j = ||z - z_j||^2`` in raw latent space,
``sim_j = log((d_j + 1) / (d_j + 1e-5))`` and PW-Net's fixed ``W'`` (identity rows for
discrete actions, each class's canonical action for continuous ones).
"""

from __future__ import annotations

import importlib
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol

import numpy as np

from core.dataset import Dataset

from .data import PrototypeSet


@dataclass
class Explanation:
    sims: np.ndarray  # [P] similarity to each prototype (nan for missing prototypes)
    contributions: np.ndarray  # [P, O] prototype j's share of the output (W'_j * sim_j)
    output: np.ndarray  # [O] PW-Net output (before squashing)
    action_class: int  # discretised PW-Net action
    nearest: int  # prototype with the largest similarity
    source: str  # "PW-Net (<set>)" or a description of the stand-in


class Scorer(Protocol):
    def explain(self, z: np.ndarray) -> Explanation: ...


def fixed_weights(ds: Dataset, labels: np.ndarray) -> np.ndarray:
    """PW-Net's fixed ``W'`` as rows per prototype: [P, O]."""
    disc = ds.discretizer
    if disc.kind != "box":
        W = np.zeros((len(labels), ds.n_classes), np.float32)
        W[np.arange(len(labels)), np.clip(labels, 0, ds.n_classes - 1)] = 1.0
        return W
    rows = disc.canonical_actions(ds.actions.shape[1])
    return rows[np.clip(labels, 0, len(rows) - 1)].astype(np.float32)


def output_class(ds: Dataset, output: np.ndarray) -> int:
    disc = ds.discretizer
    if disc.kind != "box":
        return int(np.argmax(output))
    return int(disc.labels(np.asarray(output, np.float32)[None])[0])


class LatentScorer:
    """Stand-in for PW-Net: similarity in raw latent space with the fixed ``W'``."""

    def __init__(self, ds: Dataset, protos: PrototypeSet) -> None:
        self.ds = ds
        self.protos = protos
        self.valid = protos.valid
        self.zp = ds.latents[np.where(self.valid, protos.index, 0)].astype(np.float64)
        self.W = fixed_weights(ds, protos.label)
        self.source = f"stand-in: latent similarity, fixed W' ({protos.source} set; no PW-Net yet)"

    def explain(self, z: np.ndarray) -> Explanation:
        d = ((self.zp - np.asarray(z, np.float64)[None]) ** 2).sum(1)
        sims = np.log((d + 1.0) / (d + 1e-5))
        sims = np.where(self.valid, sims, np.nan)
        contrib = np.nan_to_num(sims)[:, None] * self.W
        out = contrib.sum(0)
        nearest = int(np.nanargmax(sims)) if np.isfinite(sims).any() else -1
        return Explanation(sims, contrib, out, output_class(self.ds, out), nearest, self.source)


class PWNetScorer:
    """Adapter over a trained PW-Net from ``core.pwnet`` (duck-typed: see :func:`load_scorer`)."""

    def __init__(self, ds: Dataset, protos: PrototypeSet, model: Any, name: str) -> None:
        self.ds, self.protos, self.model = ds, protos, model
        self.W = fixed_weights(ds, protos.label)
        self.source = f"PW-Net ({name})"

    def explain(self, z: np.ndarray) -> Explanation:
        z2 = np.asarray(z, np.float32)[None]
        sims = np.asarray(self.model.similarities(z2), np.float64).reshape(-1)
        W = np.asarray(getattr(self.model, "weights", self.W), np.float64)
        contrib = sims[:, None] * W
        out = contrib.sum(0)
        return Explanation(sims, contrib, out, output_class(self.ds, out), int(np.argmax(sims)),
                           self.source)


def load_scorer(run_dir: Path, ds: Dataset, protos: PrototypeSet) -> Scorer:
    """A PW-Net scorer when ``core.pwnet`` can load ``RUN/pwnet/<source>``, else the stand-in.

    Expected from ``core.pwnet`` (any one of): ``load_pwnet(path)`` / ``load(path)`` returning
    an object with ``similarities(z [B, d]) -> [B, P]`` and optionally ``weights`` ``[P, O]``.
    """
    path = Path(run_dir) / "pwnet" / protos.source
    if path.is_dir():
        try:
            mod = importlib.import_module("core.pwnet")
            loader = getattr(mod, "load_pwnet", None) or getattr(mod, "load", None)
            if loader is not None:
                model = loader(path)
                if hasattr(model, "similarities"):
                    return PWNetScorer(ds, protos, model, protos.source)
        except Exception:  # noqa: BLE001 - any failure means: fall back, and say so
            pass
    return LatentScorer(ds, protos)
