"""Explanation quality: what reward cannot tell about a prototype set.

Random prototypes keep PPA's reward (within one SE or above it) on 4 of the 7 tables' envs
(docs/results.md), so reward does not judge whether
the prototypes *explain*. These measures do, each on the held-out states ``i`` (latent
``z_i``, the black box's action class ``y_i``) of a run, for a prototype set
``{(p_j, c_j)}_{j=1..P}`` in the black box's latent space:

(a) **prototype-only agreement** — how well "this state is like prototype j" alone predicts
    the agent, with no learned projection::

        j*(i) = argmin_j ||z_i - p_j||^2        agreement = mean_i [c_{j*(i)} = y_i]

(b) **deletion faithfulness** — remove the prototype that contributes most to the PW-Net's
    decision and see whether the decision moves. With similarities ``s_ij`` and the fixed
    ``W'``, the output is ``o_i = squash(sum_j s_ij W'_j)``. For discrete actions, with
    ``a_i = argmax o_i``, prototype j contributes ``s_ij W'_{j, a_i}`` and
    ``k_i = argmax_j s_ij W'_{j, a_i}``; for continuous ones ``k_i = argmax_j |s_ij| ||W'_j||``.
    Then ``o'_i`` is the output without ``k_i``'s term and::

        change rate = mean_i [class(o'_i) != class(o_i)]
        score drop  = mean_i (softmax(o_i)_{a_i} - softmax(o'_i)_{a_i})     (discrete)
                    = mean_i ||o_i - o'_i||^2                               (continuous)

    With one prototype per class on discrete actions the top prototype carries every vote
    for the chosen class (``W'`` is one-hot and every ``s_ij > 0``), so the change rate is 1 by
    construction; it discriminates with ``--prototypes-per-class`` > 1, the score drop in every case.

(c) **stability** — the same source run with S seeds gives prototype sets
    ``{p^s_c}``; over pairs of seeds and the classes both ground::

        overlap    = mean [row(p^s_c) = row(p^t_c)]
        z-distance = mean ||p^s_c - p^t_c|| / r,     r = sqrt(mean_i ||z_i - mean(z)||^2)

(d) **coverage** — per class c, the share of its held-out states whose nearest prototype is
    of class c; reported per class and as the mean over the classes that occur::

        coverage_c = mean_{i: y_i = c} [c_{j*(i)} = c]

Every source gets the same missing-class rule (``--fill-missing``, see
:mod:`core.pwnet.prototypes`) before (a), (b) and (d), which therefore score the prototype
set its PW-Net really uses; the filled classes are recorded per source. Stability (c) scores
what each source grounds itself: its sets are drawn with ``fill_missing="none"`` for every
source (a filled prototype is the heuristic's, the same for every seed, and would inflate the
overlap of whichever source needs more fills).

(a') and (d') are (a) and (d) in discovery's embedding ``e = h_theta(z) / ||h_theta(z)||``
    (``RUN/discovery/embedding.npy``) instead of raw z, for every source alike: PPA makes its
    prototypes representative there, so this compares the sources in PPA's own space.

**Random as a distribution.** One random set says little, so the random source is drawn
``N`` times (``--random-draws``, seeds ``0 .. N-1``, the same missing-class rule as every
source) and each measure ``m`` (agreement and coverage in z and in h_theta, the deletion score
drop, and the change rate where it can differ) gets the draws' band: mean, sd (``ddof = 1``) and the 2.5/50/97.5 percentiles (linear
interpolation, ``numpy.percentile``'s default). Every source's value ``v`` of ``m`` is placed
among the draws' values ``x_1..x_N``::

    percentile(v) = (#{n: x_n < v} + #{n: x_n = v} / 2) / N

(0.5: as good as a typical random set; 1: above every draw). Agreement and coverage need no
PW-Net; the deletion drop needs a trained one per draw, so it is drawn for the first ``M``
draws only (``--deletion-draws``, default 20: on 20,000-step CartPole and Acrobot runs, one
thread, a draw's deletion took 4 and 9 s, its other measures 0.03 and 0.05 s).

**What favours whom by construction.** (a') and (d') are taken in the space PPA's prototypes
were chosen in: they favour PPA. k-means' PW-Net compares in raw z (identity projection), so
its deletion drop measures another network and is not comparable with the other sources'.
With one prototype per class on discrete actions the deletion change rate is 1 for every
source (see (b)): it is recorded, and shown only where it can differ.

Every quality JSON names what it measured: the dataset (``dataset.sha256``, the value the
eval JSONs record as ``trainings[*].prototype_set.dataset.sha256``), the split, the discovery
(its config and ``sha256`` over ``config.json`` and ``prototypes.json``,
:func:`core.data.dataset.files_sha256`) and the provenance (commit, ``clean_tree``).

Naive twins (loops written from these formulas) are in ``tests/bench/test_quality.py``.
"""

from __future__ import annotations

import itertools
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np


def nearest_prototype(Z: np.ndarray, P: np.ndarray) -> np.ndarray:
    """``j*(i) = argmin_j ||z_i - p_j||^2`` (ties: the lowest j): int64 ``[N]``."""
    Z = np.asarray(Z, np.float64)  # [N, d]
    P = np.asarray(P, np.float64)  # [K, d]
    d2 = (Z * Z).sum(1)[:, None] - 2.0 * Z @ P.T + (P * P).sum(1)[None]  # [N, K]
    return d2.argmin(axis=1).astype(np.int64)


def prototype_agreement(Z: np.ndarray, labels: np.ndarray, P: np.ndarray,
                        P_labels: np.ndarray) -> float:
    """(a): the share of states whose nearest prototype is of the state's own class."""
    if len(Z) == 0:
        return float("nan")
    j = nearest_prototype(Z, P)
    return float(np.mean(np.asarray(P_labels)[j] == np.asarray(labels)))


def coverage(Z: np.ndarray, labels: np.ndarray, P: np.ndarray, P_labels: np.ndarray,
             n_classes: int) -> dict[str, Any]:
    """(d): per-class coverage (``None`` for a class with no state) and their mean."""
    labels = np.asarray(labels, np.int64)
    hit = np.asarray(P_labels)[nearest_prototype(Z, P)] == labels  # [N]
    per = [float(hit[labels == c].mean()) if np.any(labels == c) else None
           for c in range(n_classes)]
    present = [v for v in per if v is not None]
    return {"per_class": per, "mean": float(np.mean(present)) if present else float("nan")}


def _softmax(x: np.ndarray) -> np.ndarray:
    e = np.exp(x - x.max(axis=1, keepdims=True))
    return e / e.sum(axis=1, keepdims=True)


def deletion(sims: np.ndarray, W: np.ndarray, kind: str,
             squash: Callable[[np.ndarray], np.ndarray] | None = None,
             classes: Callable[[np.ndarray], np.ndarray] | None = None) -> dict[str, float]:
    """(b): remove each state's top-contributing prototype; how often and how much it matters.

    Parameters
    ----------
    sims : ndarray [N, P]
        PW-Net similarities ``s_ij``.
    W : ndarray [P, O]
        The fixed ``W'``.
    kind : str
        ``discrete`` (outputs are logits) or ``box``.
    squash : callable, optional
        Box only: pre-activation ``[N, O]`` -> env action (PW-Net's squashing).
    classes : callable, optional
        Box only: env actions ``[N, O]`` -> action class ``[N]`` (the discretiser).
    """
    sims = np.asarray(sims, np.float64)
    W = np.asarray(W, np.float64)
    n = len(sims)
    if n == 0:
        return {"change_rate": float("nan"), "score_drop": float("nan")}
    pre = sims @ W  # [N, O]
    rows = np.arange(n)
    if kind == "discrete":
        a = pre.argmax(axis=1)  # [N]
        k = (sims * W[:, a].T).argmax(axis=1)  # [N]: s_ij W'_{j, a_i}
        after = pre - sims[rows, k][:, None] * W[k]  # [N, O]
        changed = after.argmax(axis=1) != a
        drop = _softmax(pre)[rows, a] - _softmax(after)[rows, a]
        return {"change_rate": float(changed.mean()), "score_drop": float(drop.mean())}
    if squash is None or classes is None:
        raise ValueError("deletion on continuous actions needs squash and classes")
    k = (np.abs(sims) * np.linalg.norm(W, axis=1)[None]).argmax(axis=1)  # [N]
    after = pre - sims[rows, k][:, None] * W[k]
    out, out2 = squash(pre), squash(after)
    changed = np.asarray(classes(out)) != np.asarray(classes(out2))
    return {"change_rate": float(changed.mean()),
            "score_drop": float(((out - out2) ** 2).sum(axis=1).mean())}


def stability(sets: Sequence[dict[int, int]], Z: np.ndarray) -> dict[str, float]:
    """(c): overlap and scaled z-distance of per-class prototype rows across seeds.

    ``sets[s]`` maps class -> dataset row of seed ``s``'s prototype of that class.
    """
    Z = np.asarray(Z, np.float64)
    r = float(np.sqrt(((Z - Z.mean(0)) ** 2).sum(1).mean())) or 1.0
    same, dist = [], []
    for a, b in itertools.combinations(sets, 2):
        for c in sorted(set(a) & set(b)):
            same.append(a[c] == b[c])
            dist.append(float(np.linalg.norm(Z[a[c]] - Z[b[c]])) / r)
    if not same:
        return {"overlap": float("nan"), "z_distance": float("nan"), "pairs": 0}
    return {"overlap": float(np.mean(same)), "z_distance": float(np.mean(dist)),
            "pairs": len(same)}


def percentile_among(values: Sequence[float | None], draws: Sequence[float]) -> list[float | None]:
    """Each value's percentile among ``draws``: ``(#below + #equal / 2) / N``, in [0, 1].

    ``None`` for a value that is ``None`` or nan, and for every value when no draw is finite.
    """
    x = np.sort(_finite(draws))  # [N]
    v = np.array([np.nan if a is None else a for a in values], np.float64)  # [M]
    if len(x) == 0:
        return [None] * len(v)
    below = np.searchsorted(x, v, side="left")  # #{x_n < v}
    equal = np.searchsorted(x, v, side="right") - below  # #{x_n = v}
    pct = (below + 0.5 * equal) / len(x)
    return [None if np.isnan(a) else float(p) for a, p in zip(v, pct, strict=True)]


def band(draws: Sequence[float | None]) -> dict[str, Any]:
    """The draws' ``n``, mean, sd (``ddof = 1``; ``None`` for one draw) and 2.5/50/97.5
    percentiles, over the finite ones (all ``None`` when there is none)."""
    x = _finite(draws)
    if len(x) == 0:
        return {"n": 0, "mean": None, "sd": None, "p2.5": None, "p50": None, "p97.5": None}
    q = np.percentile(x, [2.5, 50.0, 97.5])
    return {"n": int(len(x)), "mean": float(x.mean()),
            "sd": float(x.std(ddof=1)) if len(x) > 1 else None,
            "p2.5": float(q[0]), "p50": float(q[1]), "p97.5": float(q[2])}


def _finite(draws: Sequence[float | None]) -> np.ndarray:
    x = np.array([np.nan if a is None else a for a in draws], np.float64)
    return x[np.isfinite(x)]


#: The measures a source is placed among the random draws on: key -> (entry key, sub-key).
MEASURES = {"agreement": ("agreement", None), "agreement_embedding": ("agreement_embedding", None),
            "coverage": ("coverage", "mean"), "coverage_embedding": ("coverage_embedding", "mean"),
            "deletion_score_drop": ("deletion", "score_drop"),
            "deletion_change_rate": ("deletion", "change_rate")}


def headline(entry: dict[str, Any]) -> dict[str, float | None]:
    """The :data:`MEASURES` of one source's (or draw's) entry."""
    out: dict[str, float | None] = {}
    for name, (key, sub) in MEASURES.items():
        v = entry.get(key)
        out[name] = v if sub is None or v is None else v.get(sub)
    return out


# -- the ``ppa quality`` command ----------------------------------------------------------------

def check_arguments(cfg: Any) -> None:
    """Refuse ``cfg``'s bad arguments before the run is read (:class:`PPAError` naming them)."""
    from core.errors import PPAError
    from core.pwnet.config import SOURCES
    from core.rundir import check_fill

    check_fill(cfg.fill_missing)
    unknown = [s for s in cfg.sources if s not in SOURCES]
    if unknown:
        raise PPAError(f"--sources: unknown prototype source(s) {unknown}; choose from "
                       f"{', '.join(SOURCES)}")
    if cfg.stability_seeds < 0 or cfg.epochs < 0:
        raise PPAError(f"--stability-seeds and --epochs must be >= 0, got {cfg.stability_seeds} "
                       f"and {cfg.epochs}")
    if cfg.random_draws < 1:
        raise PPAError(f"--random-draws must be >= 1, got {cfg.random_draws}")
    if not 0 <= cfg.deletion_draws <= cfg.random_draws:
        raise PPAError(f"--deletion-draws must be in 0..{cfg.random_draws} (at most "
                       f"--random-draws), got {cfg.deletion_draws}")
    if cfg.stability_epochs is not None and cfg.stability_epochs < 1:
        raise PPAError(f"--stability-epochs must be >= 1, got {cfg.stability_epochs}")


@dataclass
class HeldOut:
    """What every measure reads: the run's task, its held-out latents ``Z`` [H, d] and classes
    ``y`` [H], and discovery's embedding ``E`` [N, D] of every row (``None`` without one)."""

    task: Any
    Z: np.ndarray
    y: np.ndarray
    E: np.ndarray | None

    def of_set(self, protos: Any) -> dict[str, Any]:
        """(a), (d), (a') and (d') of a prototype set (no PW-Net needed)."""
        ds, held, C = self.task.ds, self.task.held_rows, self.task.n_classes
        P, PL = ds.latents[protos.indices], protos.labels
        E = self.E
        return {"agreement": prototype_agreement(self.Z, self.y, P, PL),
                "coverage": coverage(self.Z, self.y, P, PL, C),
                "agreement_embedding": (None if E is None else prototype_agreement(
                    E[held], self.y, E[protos.indices], PL)),
                "coverage_embedding": (None if E is None else coverage(
                    E[held], self.y, E[protos.indices], PL, C))}

    def of_net(self, net: Any) -> dict[str, float]:
        """(b) of a trained PW-Net."""
        import torch

        module = net.module_

        def squash(pre: np.ndarray) -> np.ndarray:
            with torch.inference_mode():
                return module.squash(torch.as_tensor(pre, dtype=torch.float32)).numpy()

        return deletion(net.similarities(self.Z), module.W_prime.detach().cpu().numpy(),
                        self.task.kind, squash, self.task.ds.discretizer.labels)

    @property
    def change_rate_informative(self) -> bool:
        """False where the deletion change rate is 1 by construction (K = 1, discrete)."""
        return self.task.kind != "discrete" or self.task.prototypes_per_class > 1


def measures_of(held: HeldOut) -> list[str]:
    """The :data:`MEASURES` a run's sources are placed among the random draws on."""
    return [m for m in MEASURES if m != "deletion_change_rate" or held.change_rate_informative]


def random_distribution(held: HeldOut, cfg: Any, pwnet_cfg: Any) -> dict[str, Any]:
    """The random source drawn with seeds ``0 .. N-1``: every draw's measures and their band.

    The deletion measures (a PW-Net training each) are taken on the first
    ``cfg.deletion_draws`` draws.
    """
    import time

    from core.pwnet.prototypes import select_prototypes
    from core.pwnet.run import train_pwnet

    task, names = held.task, measures_of(held)
    values: dict[str, list[float | None]] = {m: [] for m in names}
    t0 = time.time()
    for s in range(cfg.random_draws):
        one = headline(held.of_set(select_prototypes("random", task, None, s, pwnet_cfg,
                                                      cfg.fill_missing)))
        for m in names:
            if MEASURES[m][0] != "deletion":
                values[m].append(one[m])
    t1 = time.time()
    for s in range(cfg.deletion_draws):
        net, _ = train_pwnet(task, "random", None, s, pwnet_cfg, cfg.fill_missing)
        one = headline({"deletion": held.of_net(net)})
        for m in names:
            if MEASURES[m][0] == "deletion":
                values[m].append(one[m])
    t2 = time.time()
    return {"draws": int(cfg.random_draws), "seeds": [0, int(cfg.random_draws) - 1],
            "deletion_draws": int(cfg.deletion_draws), "fill_missing": cfg.fill_missing,
            "bands": {m: band(v) for m, v in values.items()}, "values": values,
            "seconds_per_draw": {
                "agreement_coverage": round((t1 - t0) / cfg.random_draws, 4),
                "deletion": (round((t2 - t1) / cfg.deletion_draws, 3) if cfg.deletion_draws
                             else None)}}


def _first_of_class(protos: Any) -> dict[int, int]:
    """Class -> dataset row of the set's first (rank 0) prototype of that class."""
    out: dict[int, int] = {}
    for i, c in zip(protos.indices, protos.labels, strict=True):
        out.setdefault(int(c), int(i))
    return out


def stability_sets(task: Any, source: str, cfg: Any,
                   pwnet_cfg: Any) -> tuple[list[dict[int, int]], dict[str, Any]]:
    """The source's unfilled sets for seeds ``cfg.seed .. cfg.seed + S - 1`` (as
    :func:`_first_of_class`) and how they were made.

    ``ppa`` at the run's discovery epochs is :func:`core.pwnet.sources.ppa.for_seed`: the
    run's discovery for its own seed, the others refitted with the run's config and cached in
    ``RUN/discovery_seeds/``, the very discoveries ``ppa evaluate`` trains on (each reuses the
    other's). At other ``--stability-epochs`` it is refitted every time and cached nowhere:
    that cache is keyed by the run's discovery config, and these are not the run's.
    """
    import dataclasses

    from core.discovery.run import read_discovery_config
    from core.pwnet.prototypes import select_prototypes
    from core.pwnet.sources.ppa import discover, for_seed

    seeds = [cfg.seed + s for s in range(cfg.stability_seeds)]
    meta: dict[str, Any] = {"seeds": len(seeds), "seed_values": seeds}
    if source != "ppa":
        sets = [select_prototypes(source, task, None, s, pwnet_cfg, fill="none") for s in seeds]
        if source == "ppa-stable":  # seed s is the group of discovery seeds s*S .. s*S+S-1
            meta["discovery_seed_groups"] = [p.meta["discovery_seeds"] for p in sets]
            meta["design"] = sets[0].meta["design"]
        return [_first_of_class(p) for p in sets], meta
    base = read_discovery_config(task.run_dir)
    if cfg.stability_epochs is None or cfg.stability_epochs == base.epochs:
        got = [for_seed(task, s) for s in seeds]
        meta.update(epochs=int(base.epochs),
                    discovery_from=[where["discovery_from"] for _, where in got])
        return [_first_of_class(p) for p, _ in got], meta
    dcfg = dataclasses.replace(base, epochs=cfg.stability_epochs,
                               prototypes_per_class=task.prototypes_per_class)
    sets = [discover(task, dataclasses.replace(dcfg, seed=s)) for s in seeds]
    meta.update(epochs=int(cfg.stability_epochs), discovery_from=["fitted, not cached"] * len(seeds))
    return [_first_of_class(p) for p in sets], meta


def discovery_record(run: Any) -> dict[str, Any] | None:
    """``{path, config, sha256}`` of ``RUN/discovery`` (sha256 over ``config.json`` then
    ``prototypes.json``, :func:`core.data.dataset.files_sha256`); ``None`` without one."""
    from pathlib import Path

    from core.data.dataset import files_sha256
    from core.discovery.run import read_discovery_config

    d = Path(run) / "discovery"
    names = ("config.json", "prototypes.json")
    if not all((d / n).exists() for n in names):
        return None
    return {"path": str(d), "config": read_discovery_config(run).to_dict(),
            "sha256": files_sha256(d, names)}


def quality(cfg: Any) -> dict[str, Any]:
    """Measure (a)-(d) for every source of ``cfg`` and the random band on a run; write
    ``RUN/eval/quality.json``."""
    import dataclasses
    import time
    from pathlib import Path

    from core.data.classes import prototype_records
    from core.errors import PPAError
    from core.io import atomic_write_json, read_npy
    from core.provenance import provenance
    from core.pwnet.config import PWNetConfig
    from core.pwnet.prototype_set import dataset_record, split_record
    from core.pwnet.run import train_pwnet
    from core.pwnet.task import load_task_with_policy
    from core.threads import current, set_threads

    check_arguments(cfg)
    set_threads(cfg.threads)
    t_start = time.time()
    prov = provenance()  # the code as it was when measuring began (a later commit is not it)
    run = Path(cfg.run)
    task, adapter = load_task_with_policy(run, cfg.holdout, cfg.policy, cfg.prototypes_per_class,
                                          fill_missing=cfg.fill_missing)
    cfg = dataclasses.replace(cfg, fill_missing=task.fill_missing)  # the run's rule, for every set
    ds, rows = task.ds, task.held_rows
    if len(rows) == 0:
        raise PPAError(f"{run}: no held-out episodes to measure on (holdout {task.holdout})")
    emb_path = run / "discovery" / "embedding.npy"
    # [N, D], discovery's h_theta space; one of another dataset (other rows) is not used
    E = read_npy(emb_path, "discovery's embedding", ndim=2, kinds="f") if emb_path.exists() else None
    held = HeldOut(task, ds.latents[rows], ds.labels[rows],
                   E if E is not None and len(E) == len(ds) else None)
    pwnet_cfg = PWNetConfig(epochs=cfg.epochs)
    results: dict[str, Any] = {}
    for src in cfg.sources:
        t0 = time.time()
        net, protos = train_pwnet(task, src, None, cfg.seed, pwnet_cfg, cfg.fill_missing)
        entry: dict[str, Any] = {
            "prototypes": prototype_records(ds, protos.indices, protos.labels),
            "fill_missing": protos.meta.get("fill_missing"),
            "missing_classes": protos.meta.get("missing_classes", []),
            "filled_classes": protos.meta.get("filled_classes", []),
            **held.of_set(protos), "deletion": held.of_net(net)}
        if cfg.stability_seeds >= 2:
            sets, meta = stability_sets(task, src, cfg, pwnet_cfg)
            entry["stability"] = {**stability(sets, ds.latents), **meta}
        entry["wall_time_s"] = round(time.time() - t0, 2)
        results[src] = entry
    rand = random_distribution(held, cfg, pwnet_cfg)
    for entry in results.values():
        one = headline(entry)
        entry["random_percentile"] = {m: percentile_among([one[m]], v)[0]
                                      for m, v in rand["values"].items()}
    dirty = prov["code"].get("dirty")
    out = {"schema": "ppa-quality", "schema_version": 2, "env_id": ds.env_id, "run": str(run),
           "held_out_states": int(len(rows)), "n_classes": int(task.n_classes),
           "class_names": list(ds.class_names), "seed": cfg.seed, "holdout": task.holdout,
           "prototypes_per_class": task.prototypes_per_class,
           "dataset": dataset_record(task), "split": split_record(task),
           "discovery": discovery_record(run),
           "change_rate_informative": held.change_rate_informative,
           "pwnet_epochs": cfg.epochs, "fill_missing": cfg.fill_missing, "threads": current(),
           "provenance": prov, "clean_tree": None if dirty is None else not dirty,
           "random_draws": rand, "sources": results,
           "wall_time_s": round(time.time() - t_start, 1)}
    task.record("ppa quality", fill=True)
    atomic_write_json(run / "eval" / "quality.json", out)
    return out


def _fmt(v: Any) -> str:
    return "–" if v is None or (isinstance(v, float) and np.isnan(v)) else f"{v:.3f}"


def _table_v1(result: dict[str, Any]) -> str:
    """The table of a schema-1 quality JSON (no random band), as docs/quality.md shows them."""
    head = ("| source | agreement (a) | deletion change (b) | deletion drop (b) | "
            "stability overlap (c) | stability z-dist (c) | coverage (d) | agreement in h_θ (a') | "
            "coverage in h_θ (d') |")
    lines = [f"{result['env_id']}: {result['held_out_states']} held-out states", "", head,
             "|" + " --- |" * 9]
    f = _fmt
    for src, e in result["sources"].items():
        st = e.get("stability", {})
        lines.append(f"| {src} | {f(e['agreement'])} | {f(e['deletion']['change_rate'])} | "
                     f"{f(e['deletion']['score_drop'])} | {f(st.get('overlap'))} | "
                     f"{f(st.get('z_distance'))} | {f(e['coverage']['mean'])} | "
                     f"{f(e.get('agreement_embedding'))} | "
                     f"{f((e.get('coverage_embedding') or {}).get('mean'))} |")
    return "\n".join(lines)


#: Column titles of the measures in the schema-2 table; * and † point at the notes below it.
TITLES = {"agreement": "agreement (a)", "coverage": "coverage (d)",
          "agreement_embedding": "agreement in h_θ (a')*", "coverage_embedding": "coverage in h_θ (d')*",
          "deletion_score_drop": "deletion drop (b)†", "deletion_change_rate": "deletion change (b)"}


def named(result: dict[str, Any]) -> str:
    """One line naming what a schema-2 JSON measured: dataset, split, discovery, commit."""
    ds, split, disc = result["dataset"], result["split"], result.get("discovery")
    code = result["provenance"]["code"]
    tree = {True: "clean tree", False: "**DIRTY tree**", None: "tree state unknown"}[
        result.get("clean_tree")]
    sha = ds.get("sha256")
    text = (f"dataset sha256 `{sha[:12] if sha else '–'}` ({ds['rows']} rows), holdout "
            f"{split['holdout']} ({len(split['held_episodes'])} held-out episodes)")
    if disc is not None:
        text += (f", discovery sha256 `{disc['sha256'][:12]}` ({disc['config'].get('epochs')} "
                 f"epochs, seed {disc['config'].get('seed')})")
    commit = code.get("commit")
    return text + f", commit `{commit[:10] if commit else '–'}` ({tree})"


def _table_v2(result: dict[str, Any]) -> str:
    rand = result["random_draws"]
    names = [m for m in TITLES if m in rand["bands"]]
    cols = [TITLES[m] for m in names] + ["stability overlap (c)", "stability z-dist (c)"]
    lines = [f"{result['env_id']}: {result['held_out_states']} held-out states; {named(result)}",
             "", "| source | " + " | ".join(cols) + " |", "|" + " --- |" * (len(cols) + 1)]
    for src, e in result["sources"].items():
        one, pct, st = headline(e), e.get("random_percentile", {}), e.get("stability", {})
        cells = []
        for m in names:
            if src == "kmeans" and MEASURES[m][0] == "deletion":
                cells.append(f"{_fmt(one[m])} (not comparable)")
            else:
                p = pct.get(m)
                cells.append(_fmt(one[m]) + ("" if p is None else f" ({p:.2f})"))
        cells += [_fmt(st.get("overlap")), _fmt(st.get("z_distance"))]
        lines.append(f"| {src} | " + " | ".join(cells) + " |")
    bands = [rand["bands"][m] for m in names]
    lines.append(f"| random ×{rand['draws']}: mean ± sd | " + " | ".join(
        f"{_fmt(b['mean'])} ± {_fmt(b['sd'])}" for b in bands) + " | – | – |")
    lines.append("| random: 2.5 / 50 / 97.5 % | " + " | ".join(
        f"{_fmt(b['p2.5'])} / {_fmt(b['p50'])} / {_fmt(b['p97.5'])}" for b in bands) + " | – | – |")
    st = next((e["stability"] for e in result["sources"].values() if "stability" in e), None)
    ppa_st = result["sources"].get("ppa", {}).get("stability")
    notes = [
        "", f"- In brackets: the value's percentile among the {rand['draws']} random draws "
        f"(seeds 0..{rand['draws'] - 1}; 0.5 is a typical random set, 1 above every draw); "
        f"deletion over the first {rand['deletion_draws']} draws only (a PW-Net training each).",
        "- \\* In h_θ, the space PPA's prototypes were chosen in: (a') and (d') favour ppa by "
        "construction.",
        "- † kmeans' PW-Net compares in raw z (identity projection), another network than every "
        "other source's: its deletion measures are not comparable."]
    if not result.get("change_rate_informative", True):
        notes.append("- The deletion change rate is 1 by construction with one prototype per "
                     "class on discrete actions, so it is not shown (the JSON records it).")
    if st is not None:
        text = f"- Stability (c): {st['seeds']} seeds ({st['seed_values'][0]}..{st['seed_values'][-1]})"
        if ppa_st is not None:
            text += (f", ppa at {ppa_st['epochs']}-epoch discoveries "
                     f"({', '.join(sorted(set(ppa_st['discovery_from'])))})")
        notes.append(text + ".")
    groups = result["sources"].get("ppa-stable", {}).get("stability", {}).get("discovery_seed_groups")
    if groups:
        notes.append(f"- ppa-stable's seeds are seed groups: {len(groups)} disjoint groups of "
                     f"{len(groups[0])} discovery seeds ({groups[0][0]}..{groups[-1][-1]}), each "
                     "voting for one set (core/pwnet/sources/ppa_stable.py"
                     + (f", design {d}" if (d := result["sources"]["ppa-stable"]["stability"]
                                            .get("design")) else "") + ").")
    return "\n".join(lines + notes)


def quality_table(result: dict[str, Any]) -> str:
    """The quality JSON as a Markdown table (one row per source; schema 2 adds the random
    band's rows, each value's percentile among the draws and the notes on what it means)."""
    return _table_v2(result) if "random_draws" in result else _table_v1(result)
def run_quality(cfg: Any) -> str:
    """``ppa quality RUN``: measure and print the table."""
    return quality_table(quality(cfg))
