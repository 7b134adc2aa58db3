"""A latent's similarity to a list of prototypes, as a PW-Net computes it, in numpy.

Shared by the viewer's explanation panel (``ppa_viewer/app/explain.py``) and the study's
"most similar prototype" (``core/study/nearest.py``), so both say the same thing of a state.

Without a trained PW-Net the similarity is PW-Net's own in raw latent space (the ``identity``
projection, what the k-means baseline uses)::

    d_j = ||z - z_j||^2            (float32, as the torch module)
    sim_j = log((d_j + 1) / (d_j + 1e-5))

With one, its similarities are looked up by dataset row: the caller's prototype ``j`` is the
PW-Net's prototype ``map[j]`` when the PW-Net has that row, and ``nan`` (no similarity) when
it lacks it (a class it never saw).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from core.pwnet.primitives import pwnet_similarity_np


def latent_similarities(z: np.ndarray, zp: np.ndarray) -> np.ndarray:
    """``[P]`` PW-Net similarity of one latent ``z`` ``[d]`` to prototype latents ``zp`` ``[P, d]``
    in raw z (float32 distances, as :class:`core.pwnet.model.PWNetModule` with ``identity``)."""
    d = ((np.asarray(z, np.float32)[None] - np.asarray(zp, np.float32)) ** 2).sum(-1)  # [P]
    return pwnet_similarity_np(d)


def row_map(net_rows: np.ndarray, rows: np.ndarray) -> np.ndarray:
    """``[P]`` position of each dataset row of ``rows`` among a PW-Net's prototype rows
    ``net_rows`` (``-1`` where it has none; a repeated row maps to its first position)."""
    pos: dict[int, int] = {}
    for j, r in enumerate(np.asarray(net_rows).ravel()):
        pos.setdefault(int(r), j)
    return np.array([pos.get(int(r), -1) for r in np.asarray(rows).ravel()], dtype=np.int64)


def gather(values: np.ndarray, mapping: np.ndarray) -> np.ndarray:
    """``values`` ``[P_net, ...]`` (one per PW-Net prototype) reordered to the caller's
    prototypes by :func:`row_map`'s ``mapping`` ``[P]``: ``[P, ...]``, ``nan`` where unmapped."""
    v = np.asarray(values, np.float64)
    ok = np.asarray(mapping) >= 0
    out = v[np.clip(mapping, 0, None)]
    return np.where(ok.reshape((-1,) + (1,) * (v.ndim - 1)), out, np.nan)


def saved_rows(net: Any, net_dir: Path) -> np.ndarray | None:
    """The dataset rows of a saved PW-Net's prototypes, in its order: from its metadata
    (``ppa pwnet`` records them), else from ``net_dir/prototypes.json``; ``None`` when
    neither lists as many rows as the PW-Net has prototypes."""
    from core.data.classes import read_prototype_records

    meta = getattr(net, "meta_", {}) or {}
    recs = meta.get("prototypes")
    rows = ([int(r["index"]) for r in recs] if recs else
            [int(i) for i in meta.get("indices", [])])
    if not rows and (Path(net_dir) / "prototypes.json").exists():
        recs, _ = read_prototype_records(Path(net_dir) / "prototypes.json")
        rows = [int(r["index"]) for r in recs]
    if len(rows) != len(net.prototypes_):
        return None
    return np.asarray(rows, np.int64)
