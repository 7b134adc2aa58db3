"""Explanation quality: what reward cannot tell about a prototype set.

With a learned projection per prototype a PW-Net imitates the black box from almost any
anchors (random prototypes keep the reward on 6 of 7 envs), so reward does not judge whether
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

Naive twins (loops written from these formulas) are in ``tests/bench/test_quality.py``.
"""

from __future__ import annotations

import itertools
from collections.abc import Callable, Sequence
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


# -- the ``ppa quality`` command ----------------------------------------------------------------

def _source_rows(task: Any, source: str, seed: int, pwnet_cfg: Any,
                 ppa_epochs: int | None) -> dict[int, int]:
    """Class -> dataset row of the source's first (rank 0) prototype, drawn with ``seed``.

    ``ppa`` is discovery refitted with ``seed`` on the training rows
    (:func:`core.pwnet.sources.ppa.discover`, the run's discovery config otherwise).
    """
    import dataclasses

    from core.discovery.run import read_discovery_config
    from core.pwnet.prototypes import select_prototypes
    from core.pwnet.sources.ppa import discover

    if source == "ppa":
        base = read_discovery_config(task.run_dir)
        dcfg = dataclasses.replace(base, seed=seed,
                                   epochs=base.epochs if ppa_epochs is None else ppa_epochs)
        protos = discover(task, dcfg)
    else:
        protos = select_prototypes(source, task, None, seed, pwnet_cfg, fill="none")
    out: dict[int, int] = {}
    for i, c in zip(protos.indices, protos.labels, strict=True):
        out.setdefault(int(c), int(i))  # the first prototype of each class
    return out


def quality(cfg: Any) -> dict[str, Any]:
    """Measure (a)-(d) for every source of ``cfg`` on a run; write ``RUN/eval/quality.json``."""
    import time
    from pathlib import Path

    import torch

    from core.data.classes import prototype_records
    from core.errors import PPAError
    from core.io import atomic_write_json, read_npy
    from core.provenance import provenance
    from core.pwnet.config import SOURCES, PWNetConfig
    from core.pwnet.prototypes import check_fill
    from core.pwnet.run import train_pwnet
    from core.pwnet.task import load_task_with_policy
    from core.threads import current, set_threads

    check_fill(cfg.fill_missing)
    unknown = [s for s in cfg.sources if s not in SOURCES]
    if unknown:
        raise PPAError(f"--sources: unknown prototype source(s) {unknown}; choose from "
                       f"{', '.join(SOURCES)}")
    if cfg.stability_seeds < 0 or cfg.epochs < 0:
        raise PPAError(f"--stability-seeds and --epochs must be >= 0, got {cfg.stability_seeds} "
                       f"and {cfg.epochs}")
    set_threads(cfg.threads)
    run = Path(cfg.run)
    task, adapter = load_task_with_policy(run, cfg.holdout, cfg.policy, cfg.prototypes_per_class)
    ds, held = task.ds, task.held_rows
    if len(held) == 0:
        raise PPAError(f"{run}: no held-out episodes to measure on (holdout {task.holdout})")
    Z, y = ds.latents[held], ds.labels[held]
    emb_path = run / "discovery" / "embedding.npy"
    # [N, D], discovery's h_theta space; one of another dataset (other rows) is not used
    E = read_npy(emb_path, "discovery's embedding", ndim=2, kinds="f") if emb_path.exists() else None
    if E is not None and len(E) != len(ds):
        E = None
    pwnet_cfg = PWNetConfig(epochs=cfg.epochs)
    results: dict[str, Any] = {}
    for src in cfg.sources:
        t0 = time.time()
        net, protos = train_pwnet(task, src, None, cfg.seed, pwnet_cfg, cfg.fill_missing)
        P, PL = ds.latents[protos.indices], protos.labels
        module = net.module_

        def squash(pre: np.ndarray, module=module) -> np.ndarray:
            with torch.inference_mode():
                return module.squash(torch.as_tensor(pre, dtype=torch.float32)).numpy()

        entry: dict[str, Any] = {
            "prototypes": prototype_records(ds, protos.indices, protos.labels),
            "fill_missing": protos.meta.get("fill_missing"),
            "missing_classes": protos.meta.get("missing_classes", []),
            "filled_classes": protos.meta.get("filled_classes", []),
            "agreement": prototype_agreement(Z, y, P, PL),
            "coverage": coverage(Z, y, P, PL, task.n_classes),
            "agreement_embedding": (None if E is None else prototype_agreement(
                E[held], y, E[protos.indices], PL)),
            "coverage_embedding": (None if E is None else coverage(
                E[held], y, E[protos.indices], PL, task.n_classes)),
            "deletion": deletion(net.similarities(Z),
                                 module.W_prime.detach().cpu().numpy(), task.kind, squash,
                                 ds.discretizer.labels),
        }
        if cfg.stability_seeds >= 2:
            sets = [_source_rows(task, src, cfg.seed + s, pwnet_cfg, cfg.stability_epochs)
                    for s in range(cfg.stability_seeds)]
            entry["stability"] = {**stability(sets, ds.latents), "seeds": cfg.stability_seeds}
        entry["wall_time_s"] = round(time.time() - t0, 2)
        results[src] = entry
    out = {"schema": "ppa-quality", "schema_version": 1, "env_id": ds.env_id, "run": str(run),
           "held_out_states": int(len(held)), "n_classes": int(task.n_classes),
           "class_names": list(ds.class_names), "seed": cfg.seed, "holdout": task.holdout,
           "prototypes_per_class": task.prototypes_per_class,
           "fill_missing": cfg.fill_missing, "threads": current(), "provenance": provenance(), "sources": results}
    task.record("ppa quality")
    atomic_write_json(run / "eval" / "quality.json", out)
    return out


def quality_table(result: dict[str, Any]) -> str:
    """The quality JSON as a Markdown table (one row per source)."""
    head = ("| source | agreement (a) | deletion change (b) | deletion drop (b) | "
            "stability overlap (c) | stability z-dist (c) | coverage (d) | agreement in h_θ (a') | "
            "coverage in h_θ (d') |")
    lines = [f"{result['env_id']}: {result['held_out_states']} held-out states", "", head,
             "|" + " --- |" * 9]

    def f(v: Any) -> str:
        return "–" if v is None or (isinstance(v, float) and np.isnan(v)) else f"{v:.3f}"

    for src, e in result["sources"].items():
        st = e.get("stability", {})
        lines.append(f"| {src} | {f(e['agreement'])} | {f(e['deletion']['change_rate'])} | "
                     f"{f(e['deletion']['score_drop'])} | {f(st.get('overlap'))} | "
                     f"{f(st.get('z_distance'))} | {f(e['coverage']['mean'])} | "
                     f"{f(e.get('agreement_embedding'))} | "
                     f"{f((e.get('coverage_embedding') or {}).get('mean'))} |")
    return "\n".join(lines)


def run_quality(cfg: Any) -> str:
    """``ppa quality RUN``: measure and print the table."""
    return quality_table(quality(cfg))
