"""Explanations of many states at once: what :meth:`Scorer.explain` gives for one, for ``n``.

The colourings (:mod:`ppa_viewer.app.colouring`) need the PW-Net's action class or one
prototype's similarity for every state, and the CSV export (:mod:`ppa_viewer.app.table`) the
similarities and contributions of every selected state; one call per state would load
torch's per-call overhead 100k times. These functions compute the same numbers as
:class:`~ppa_viewer.app.explain.LatentScorer` and :class:`~ppa_viewer.app.explain.PWNetScorer`
do row by row (``tests/viewer/test_colouring.py`` checks them against ``explain``).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from core.pwnet.primitives import pwnet_similarity_np
from ppa_viewer.app.explain import LatentScorer, PWNetScorer, Scorer

CHUNK = 8192  # rows per block: [CHUNK, P, d] float32 distances stay a few hundred MB at most


@dataclass
class BatchExplanation:
    """The per-state fields of :class:`~ppa_viewer.app.explain.Explanation`, stacked."""

    sims: np.ndarray  # [n, P] similarity to each prototype (nan for missing prototypes)
    contributions: np.ndarray  # [n, P, O] sim_j * W'_j
    classes: np.ndarray  # [n] int64: the PW-Net's action class


def similarities(scorer: Scorer, Z: np.ndarray) -> np.ndarray:
    """Similarity of every row of ``Z`` [n, d] to every prototype of ``scorer``: [n, P] float64."""
    Z = np.asarray(Z, np.float32)
    if isinstance(scorer, PWNetScorer):
        out = np.empty((len(Z), len(scorer.map)), np.float64)
        ok = scorer.map >= 0
        for a in range(0, len(Z), CHUNK):
            s_net = np.asarray(scorer.net.similarities(Z[a:a + CHUNK]), np.float64)
            out[a:a + CHUNK] = np.where(ok[None], s_net[:, np.clip(scorer.map, 0, None)], np.nan)
        return out
    if isinstance(scorer, LatentScorer):
        out = np.empty((len(Z), len(scorer.zp)), np.float64)
        for a in range(0, len(Z), CHUNK):
            d = ((Z[a:a + CHUNK, None] - scorer.zp[None]) ** 2).sum(-1)  # float32, as explain's
            out[a:a + CHUNK] = np.where(scorer.valid[None], pwnet_similarity_np(d), np.nan)
        return out
    raise TypeError(f"no batched similarities for {type(scorer).__name__}")


def explain_batch(scorer: Scorer, Z: np.ndarray) -> BatchExplanation:
    """Similarities, contributions and PW-Net action classes of every row of ``Z`` [n, d]."""
    Z = np.asarray(Z, np.float32)
    sims = similarities(scorer, Z)
    disc = scorer.ds.discretizer  # type: ignore[attr-defined]
    if isinstance(scorer, PWNetScorer):
        ok = scorer.map >= 0
        W = np.where(ok[:, None], scorer.W[np.clip(scorer.map, 0, None)], 0.0)  # [P, O]
        contrib = np.nan_to_num(sims)[:, :, None] * W[None]
        acts = np.vstack([np.asarray(scorer.net.output(Z[a:a + CHUNK]), np.float64)
                          for a in range(0, len(Z), CHUNK)]) if len(Z) else np.zeros((0, W.shape[1]))
    else:
        contrib = np.nan_to_num(sims)[:, :, None] * scorer.W[None]  # type: ignore[attr-defined]
        acts = contrib.sum(1)
    if not len(acts):
        classes = np.zeros(0, np.int64)
    elif disc.kind != "box":  # as core.pwnet.primitives.output_class, row by row
        classes = acts.argmax(1).astype(np.int64)
    else:
        classes = np.asarray(disc.labels(acts.astype(np.float32)), np.int64)
    return BatchExplanation(sims, contrib, classes)
