"""Per-state explanations: PW-Net action, similarity to every prototype, contributions.

With a trained PW-Net for the selected prototype set (``RUN/pwnet/<source>/``, written by
``ppa pwnet`` and loaded with ``core.pwnet.PWNet.load``), similarities, contributions
(``sim_j * W'_j``) and the action come from it. Without one, :class:`LatentScorer` stands in and says so in the panel: the
k-means baseline's rule (docs/method.md, "Baselines"), i.e. ``d_j = ||z - z_j||^2`` in raw latent space, with
PW-Net's own similarity and fixed ``W'`` from :mod:`core.pwnet.primitives`.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol

import numpy as np

from core.data.dataset import Dataset
from core.pwnet.primitives import fixed_weights, output_class
from core.pwnet.scoring import gather, latent_similarities, row_map, saved_rows
from ppa_viewer.app.data import PrototypeSet


@dataclass
class Explanation:
    sims: np.ndarray  # [P] similarity to each prototype (nan for missing prototypes)
    contributions: np.ndarray  # [P, O] prototype j's share of the output (W'_j * sim_j)
    output: np.ndarray  # [O] PW-Net output (before squashing)
    action_class: int  # discretised PW-Net action
    nearest: int  # prototype with the largest similarity
    source: str  # "PW-Net (<set>)" or a description of the stand-in
    action: np.ndarray | None = None  # [O] what the PW-Net plays: logits, or the squashed env action


class Scorer(Protocol):
    def explain(self, z: np.ndarray) -> Explanation: ...


class LatentScorer:
    """Stand-in for PW-Net: the k-means baseline's rule, similarity in raw z with the fixed ``W'``.

    What a :class:`core.pwnet.model.PWNetModule` with the ``identity`` projection computes
    (nothing to train): ``d_j = ||z - z_j||^2`` in float32 and PW-Net's own similarity
    (:func:`core.pwnet.primitives.pwnet_similarity_np`), in numpy, so a run without a trained
    PW-Net is explained without importing torch (a test checks it against the module).
    """

    def __init__(self, ds: Dataset, protos: PrototypeSet) -> None:
        self.ds = ds
        self.protos = protos
        self.valid = protos.valid
        self.zp = ds.latents[np.where(self.valid, protos.index, 0)].astype(np.float32)  # [P, d]
        self.W = fixed_weights(ds.discretizer, ds.n_classes, ds.actions.shape[1], protos.label)
        self.source = f"stand-in: latent similarity, fixed W' ({protos.source} set; no PW-Net yet)"

    def explain(self, z: np.ndarray) -> Explanation:
        sims = np.where(self.valid, latent_similarities(z, self.zp), np.nan)  # [P], as the module's
        contrib = np.nan_to_num(sims)[:, None] * self.W
        out = contrib.sum(0)
        nearest = int(np.nanargmax(sims)) if np.isfinite(sims).any() else -1
        return Explanation(sims, contrib, out, output_class(self.ds.discretizer, out), nearest, self.source)


class PWNetScorer:
    """A trained :class:`core.pwnet.PWNet` for one prototype set.

    The PW-Net's prototypes are matched to the set's by dataset row, so a set that lists a
    prototype the PW-Net lacks (a class never seen) shows ``nan`` for it.
    """

    def __init__(self, ds: Dataset, protos: PrototypeSet, net: Any, net_rows: np.ndarray,
                 name: str) -> None:
        self.ds, self.protos, self.net = ds, protos, net
        self.map = row_map(net_rows, protos.index)  # [P] the set's prototype j is the net's map[j]
        self.W = np.asarray(net.module_.W_prime.detach().cpu().numpy(), np.float64)  # [P_net, O]
        self.source = f"PW-Net trained on the {name} prototypes"

    def explain(self, z: np.ndarray) -> Explanation:
        z2 = np.asarray(z, np.float32)[None]
        s_net = np.asarray(self.net.similarities(z2), np.float64)[0]
        act = np.asarray(self.net.output(z2), np.float64)[0]  # logits, or the squashed env action
        out = s_net @ self.W  # [O] before squashing: the sum of every prototype's contribution
        sims = gather(s_net, self.map)  # [P]
        contrib = np.nan_to_num(gather(s_net[:, None] * self.W, self.map))  # [P, O]
        cls = output_class(self.ds.discretizer, act)
        nearest = int(np.nanargmax(sims)) if np.isfinite(sims).any() else -1
        return Explanation(sims, contrib, out, cls, nearest, self.source, act)


def load_scorer(run_dir: Path, ds: Dataset, protos: PrototypeSet) -> Scorer:
    """The PW-Net saved in ``RUN/pwnet/<source>/`` when it loads, else the stand-in."""
    path = Path(run_dir) / "pwnet" / protos.source
    if (path / "pwnet.json").exists():
        try:
            from core.pwnet import PWNet

            net = PWNet.load(path)
            rows = saved_rows(net, path)
            if rows is not None:
                return PWNetScorer(ds, protos, net, rows, protos.source)
        except Exception as e:  # noqa: BLE001 - a broken PW-Net must not break the viewer
            sc = LatentScorer(ds, protos)
            sc.source += f" (PW-Net at {path} failed to load: {e})"
            return sc
    return LatentScorer(ds, protos)
