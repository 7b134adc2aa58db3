"""A stable PPA, beyond the paper: each class grounded where S discovery seeds agree.

The paper's PPA grounds each proxy to the one training state nearest it in h_theta. Which
state that is depends on the discovery seed far more than on any hyper-parameter the paper
tunes (across seeds the prototypes overlap 0.00-0.38 on our seven envs), so a person shown
"the class's prototype" is shown an accident of seed 0 as often as not.

This source runs discovery with S seeds (:func:`core.pwnet.sources.ppa.for_seed`: the very
discoveries ``ppa evaluate`` trains on, cached in ``RUN/discovery_seeds/``) and grounds each
class at their consensus in the black box's own latent space::

    Q_c = {z_{r_{s,c}} : s in seeds}          the seeds' prototypes of class c (K = 1)
    m_c = mean(Q_c)                            their consensus
    p_c = argmin_{i in T_c} ||z_i - m_c||      snapped to the nearest training state of class c

For K > 1 the S x K points of a class are split into K groups by k-means (seeded) and each
group's mean is snapped the same way (distinct states). The seeds' mean varies across seed
groups by about 1/sqrt(S) of what one seed's prototype varies by, and the snap makes it a real
state. Training ``t`` of ``ppa evaluate --method ppa-stable`` (PW-Net seed ``t``) uses the seed
group ``t*S .. t*S + S - 1``, so its ± includes discovery like PPA's. ``meta`` records the
seeds and, per class, the seeds' spread ``mean ||q - m_c|| / r`` (r the cloud's RMS radius):
a large spread says the seeds disagree and the consensus is a compromise.
"""

from __future__ import annotations

import numpy as np

from core.pwnet.config import PWNetConfig
from core.pwnet.prototypes import Prototypes, class_rows
from core.pwnet.task import Task

#: Discovery seeds per consensus (S).
GROUP = 5


def consensus(task: Task, seeds: list[int] | range) -> Prototypes:
    """The consensus prototypes of discovery seeds ``seeds`` (see the module docstring)."""
    from core.bench.prototype_trust import cloud_radius
    from core.pwnet.sources.ppa import for_seed

    ds = task.ds
    Z = np.asarray(ds.latents, np.float64)
    K = task.prototypes_per_class
    found = [for_seed(task, int(s))[0] for s in seeds]
    r = cloud_radius(Z)
    rows = class_rows(task)
    idx: list[int] = []
    lab: list[int] = []
    spread: dict[str, float] = {}
    voters: dict[str, int] = {}
    for c in sorted(rows):
        pts = np.asarray([Z[i] for f in found for i, cl in zip(f.indices, f.labels, strict=True)
                          if cl == c])  # [S*K, d]
        if len(pts) == 0:
            continue
        centres = _centres(pts, K)
        cand = rows[c]
        Zc = Z[cand]  # [n_c, d]
        taken: set[int] = set()
        for m in centres:
            order = np.argsort(((Zc - m) ** 2).sum(1), kind="stable")
            pick = next((int(cand[o]) for o in order if int(cand[o]) not in taken), None)
            if pick is None:
                break
            taken.add(pick)
            idx.append(pick)
            lab.append(c)
        name = str(ds.class_names[c])
        spread[name] = round(float(np.linalg.norm(pts - pts.mean(0), axis=1).mean() / r), 6)
        voters[name] = int(len(pts))
    return Prototypes(np.asarray(idx, np.int64), np.asarray(lab, np.int64), "ppa-stable",
                      meta={"discovery_seeds": [int(s) for s in seeds], "seed_spread": spread,
                            "seed_prototypes": voters})


def _centres(pts: np.ndarray, K: int) -> np.ndarray:
    """K consensus points of a class's seed prototypes: their mean (K = 1) or k-means centres."""
    if K == 1 or len(pts) <= 1:
        return pts.mean(0, keepdims=True)
    from sklearn.cluster import KMeans

    k = min(K, len(np.unique(pts, axis=0)))
    return KMeans(n_clusters=k, n_init=10, random_state=0).fit(pts).cluster_centers_


def select(task: Task, per_class: int = 1, seed: int = 0,
           pwnet: PWNetConfig | None = None) -> Prototypes:
    """Consensus prototypes of discovery seeds ``seed*S .. seed*S + S - 1``.

    Parameters
    ----------
    task : Task
    seed : int
        The seed group (PW-Net training t of ``ppa evaluate`` passes seed t).
    per_class, pwnet :
        Unused: K is the run's (the discoveries' own).
    """
    return consensus(task, range(int(seed) * GROUP, int(seed) * GROUP + GROUP))
