"""A stable PPA, beyond the paper: S discovery seeds vote among a few fixed candidate states.

The paper's PPA grounds each proxy to the one training state nearest it in h_theta. Which
state that is depends on the discovery seed far more than on any hyper-parameter the paper
tunes (on the tables' runs, five seeds' prototypes of a class lie 0.23-0.93 of the cloud's
RMS radius apart in z, and share a state in 0-20 % of pairs), so a person shown "the class's
prototype" is shown an accident of one seed as often as not.

This source keeps PPA's choice of *where* in a class the prototype lies, and removes the
seed's choice of *which state*:

1. **Candidates** (no seed involved): each class c's training states ``T_c`` are split into
   ``m = CANDIDATES * K`` groups by k-means in the black box's latent space z (fixed
   ``random_state=0``), and each centre is snapped to its nearest state of ``T_c``::

       C_c = {argmin_{i in T_c} ||z_i - mu_g|| : g = 1..m}      (distinct rows)

2. **Votes**: the S discovery seeds (:func:`core.pwnet.sources.ppa.for_seed`: the very
   discoveries ``ppa evaluate`` trains on, cached in ``RUN/discovery_seeds/``) each ground
   their class-c prototypes ``q``; each votes for its nearest candidate in z::

       votes_c(k) = #{q in Q_c : argmin_{k'} ||q - z_{k'}|| = k}

3. **Prototypes**: the K candidates with the most votes; ties go to the candidate nearest
   the seeds' mean ``mean(Q_c)`` in z, then to the lower row.

A seed that lands anywhere in a candidate's cell gives the same answer, so two seed groups
give the same state unless their majorities fall in different cells. Training ``t`` of
``ppa evaluate --method ppa-stable`` (PW-Net seed ``t``) uses the seed group
``t*S .. t*S + S - 1`` (disjoint groups), so its ± includes discovery like PPA's; ``ppa
quality``'s stability compares groups 0..4, i.e. discovery seeds 0..5S-1.

**Design: 3 seeds x 2 candidates** (:func:`design`). 3 x 3 was shipped first; the sweep of
seeds per vote x candidates per prototype on the tables' CarRacing, HumanoidStandup and
BipedalWalker runs (``docs/stable_ppa/``, cached seeds, no fit) found 3 x 2 more stable on all
three (overlap across groups 1.00 / 0.88 / 0.83 against 0.90 / 0.76 / 0.76) at a raw-z
agreement within 0.02 of 3 x 3's; one candidate (the class centre) loses the agreement. The
other four envs played no part in the choice (Acrobot's 3 x 3 was measured, its 3 x 2 never;
Pong, CartPole and LunarLander had no seeds to vote with).

What was tried first (measured in ``docs/stable_ppa/``): the seeds' mean snapped to the
nearest training state (5 seeds per group). On Acrobot (3,000 steps) its overlap across groups
was 0.33 (single seeds 0.17) and raw-z agreement 0.35 against the heuristic's 0.90: a mean of
scattered prototypes is an atypical point, and its nearest state is any state.

``meta`` records the seeds, per class the votes of each chosen candidate, and the seeds'
spread ``mean ||q - mean(Q_c)|| / r`` (r the cloud's RMS radius): a large spread says the
seeds disagree and the majority is thin.
"""

from __future__ import annotations

import numpy as np

from core.pwnet.config import PWNetConfig
from core.pwnet.prototypes import Prototypes, class_rows
from core.pwnet.task import Task

#: Discovery seeds per vote (S).
GROUP = 3
#: Candidate states per prototype of a class (m = CANDIDATES * K). 3 was shipped first; 2 was
#: chosen from the sweep of ``benchmarks/stable_ppa.py --design`` (see the module docstring).
CANDIDATES = 2


def design(seeds: int | None = None, candidates_per: int | None = None) -> str:
    """The vote's design, ``"SxC"`` (seeds per vote x candidates per prototype; default: the
    shipped one): recorded in every prototype set's ``meta`` and every quality JSON, and
    compared before a stored result is reused, so results of another design are never mixed
    into a table."""
    s = GROUP if seeds is None else seeds  # read at call time, not at definition
    c = CANDIDATES if candidates_per is None else candidates_per
    return f"{int(s)}x{int(c)}"


def quality_design(quality: dict | None) -> str | None:
    """The design a ``ppa quality`` JSON measured ppa-stable at (None: not recorded)."""
    src = ((quality or {}).get("sources") or {}).get("ppa-stable") or {}
    return (src.get("stability") or {}).get("design")


def meta_design(meta: dict) -> str | None:
    """The design a prototype set's ``meta`` records (``"SxC"``; sets made before
    :func:`design` was recorded give it by their seeds and candidate count; None: neither)."""
    if "design" in meta:
        return str(meta["design"])
    if "discovery_seeds" in meta and "candidates_per_prototype" in meta:
        return design(len(meta["discovery_seeds"]), meta["candidates_per_prototype"])
    return None


def designs_of(result: dict | None) -> set[str | None]:
    """The designs the trainings of a ``ppa evaluate --method ppa-stable`` JSON record."""
    return {meta_design(((t.get("prototype_set") or {}).get("source_config") or {}).get("meta")
                        or {}) for t in (result or {}).get("trainings", [])}


def candidates(Z: np.ndarray, rows: np.ndarray, m: int) -> np.ndarray:
    """Step 1: class rows ``rows`` split by k-means (``random_state=0``) into ``m`` groups, each
    centre snapped to its nearest row (distinct rows, in centre order)."""
    from sklearn.cluster import KMeans

    Zc = np.asarray(Z[rows], np.float64)  # [n_c, d]
    k = min(m, len(np.unique(Zc, axis=0)))
    if k <= 1:
        return np.asarray(rows[:1], np.int64)
    centres = KMeans(n_clusters=k, n_init=4, random_state=0).fit(Zc).cluster_centers_  # [k, d]
    out: list[int] = []
    for mu in centres:
        for o in np.argsort(((Zc - mu) ** 2).sum(1), kind="stable"):
            if int(rows[o]) not in out:
                out.append(int(rows[o]))
                break
    return np.asarray(out, np.int64)


def vote(Z: np.ndarray, cand: np.ndarray, seed_points: np.ndarray, K: int) -> tuple[list[int], list[int]]:
    """Steps 2-3: the K most voted candidates (rows) and their votes.

    ``seed_points`` ``[n_q, d]``: the seeds' prototypes of the class in z.
    """
    C = np.asarray(Z[cand], np.float64)  # [m, d]
    Q = np.asarray(seed_points, np.float64)  # [n_q, d]
    nearest = ((Q[:, None, :] - C[None]) ** 2).sum(-1).argmin(1)  # [n_q]
    votes = np.bincount(nearest, minlength=len(cand))  # [m]
    to_mean = ((C - Q.mean(0)) ** 2).sum(1)  # [m]
    order = sorted(range(len(cand)), key=lambda k: (-int(votes[k]), float(to_mean[k]), int(cand[k])))
    pick = order[:K]
    return [int(cand[k]) for k in pick], [int(votes[k]) for k in pick]


def consensus(task: Task, seeds: list[int] | range, candidates_per: int = CANDIDATES) -> Prototypes:
    """The voted prototypes of discovery seeds ``seeds`` (see the module docstring), among
    ``candidates_per * K`` candidates per class (``benchmarks/stable_ppa.py`` sweeps it)."""
    from core.bench.prototype_trust import cloud_radius
    from core.pwnet.sources.ppa import for_seed

    ds = task.ds
    Z = np.asarray(ds.latents, np.float64)
    K = task.prototypes_per_class
    found = [for_seed(task, int(s))[0] for s in seeds]
    r = cloud_radius(Z)
    idx: list[int] = []
    lab: list[int] = []
    spread: dict[str, float] = {}
    votes: dict[str, list[int]] = {}
    for c, rows in sorted(class_rows(task).items()):
        pts = np.asarray([Z[i] for f in found for i, cl in zip(f.indices, f.labels, strict=True)
                          if cl == c])  # [S*K, d]
        if len(pts) == 0:
            continue
        picked, v = vote(Z, candidates(Z, rows, candidates_per * K), pts, K)
        idx += picked
        lab += [c] * len(picked)
        name = str(ds.class_names[c])
        spread[name] = round(float(np.linalg.norm(pts - pts.mean(0), axis=1).mean() / r), 6)
        votes[name] = v
    return Prototypes(np.asarray(idx, np.int64), np.asarray(lab, np.int64), "ppa-stable",
                      meta={"discovery_seeds": [int(s) for s in seeds], "seed_spread": spread,
                            "votes": votes, "candidates_per_prototype": candidates_per,
                            "design": design(len(list(seeds)), candidates_per)})


def select(task: Task, per_class: int = 1, seed: int = 0,
           pwnet: PWNetConfig | None = None) -> Prototypes:
    """Voted prototypes of discovery seeds ``seed*S .. seed*S + S - 1``.

    Parameters
    ----------
    task : Task
    seed : int
        The seed group (PW-Net training t of ``ppa evaluate`` passes seed t).
    per_class, pwnet :
        Unused: K is the run's (the discoveries' own).
    """
    return consensus(task, range(int(seed) * GROUP, int(seed) * GROUP + GROUP))
