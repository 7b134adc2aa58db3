"""``ppa trust``: how far to trust each prototype, stored beside it in ``prototypes.json``.

A prototype is shown to a person as *the* state that stands for its class. Three figures say
how far that holds, for prototype ``j`` (dataset row ``r_j``, latent ``p_j``, class ``c_j``):

**seed support** — is it the class's prototype, or an accident of one seed? The source is run
again with seeds ``0..S-1`` (PPA: discovery seed s, :func:`core.pwnet.sources.ppa.for_seed`,
the very discoveries ``ppa evaluate`` trains on; random, k-means, PW-Net*: their own seeds;
the heuristic is deterministic). Seed s *agrees* when one of its class-``c_j`` prototypes lies
within ``rho`` of ``p_j`` in z::

    agrees_s = [min_{q in Q^s_{c_j}} ||p_j - q|| <= rho],    rho = f * r,
    r = sqrt(mean_i ||z_i - mean(z)||^2)                      (the cloud's RMS radius)
    seed_support = mean_s agrees_s                            (f = --radius, default 0.2)

and ``same_state`` counts the seeds that ground to the very row ``r_j``.

**typicality** — is it a typical state of its class, or an outlier? With ``mu_c`` the mean
latent of class c's training states ``T_c``::

    typicality = mean_{i in T_c} [||z_i - mu_c|| >= ||p_j - mu_c||]

(1: the most central state of its class; near 0: one of its most atypical. The heuristic's
discrete prototypes are the states nearest their class mean, so theirs is 1 by construction.)

**coverage** and **purity** — how much does it explain? On the held-out states ``H`` with
``j*(i)`` their nearest prototype in z (:func:`core.bench.quality.nearest_prototype`)::

    coverage = mean_{i in H, y_i = c_j} [j*(i) = j]      purity = mean_{i in H, j*(i) = j} [y_i = c_j]

Each record of ``RUN/discovery/prototypes.json`` (ppa) and of every
``RUN/pwnet/<source>/prototypes.json`` gains ``trust`` with these figures (rewritten
atomically; the rows and their order are unchanged), and ``RUN/eval/trust.json`` keeps them
all with the settings. Naive twins of the formulas are in ``tests/bench/test_prototype_trust.py``.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from core.bench.quality import nearest_prototype
from core.errors import PPAError

#: Sources that draw their prototypes with a seed (the heuristic's are the same for any seed).
SEEDED = ("ppa", "ppa-stable", "random", "kmeans", "learned")


def cloud_radius(Z: np.ndarray) -> float:
    """``r = sqrt(mean_i ||z_i - mean(z)||^2)`` (1 for a degenerate cloud)."""
    Z = np.asarray(Z, np.float64)
    return float(np.sqrt(((Z - Z.mean(0)) ** 2).sum(1).mean())) or 1.0


def seed_support(P: np.ndarray, labels: np.ndarray, rows: np.ndarray,
                 seed_sets: Sequence[tuple[np.ndarray, np.ndarray]], Z: np.ndarray,
                 rho: float) -> tuple[np.ndarray, np.ndarray]:
    """Per prototype: how many seeds ground its class within ``rho`` of it, and to its row.

    Parameters
    ----------
    P : ndarray [K, d]
        Prototype latents; ``labels`` [K] their classes, ``rows`` [K] their dataset rows.
    seed_sets : sequence of (rows [M_s], labels [M_s])
        Each seed's prototypes (dataset rows and classes).
    Z : ndarray [N, d]
        The dataset's latents (the seed sets' rows index it).
    rho : float
        The agreement radius in z.

    Returns
    -------
    (agreeing [K] int64, same_state [K] int64)
    """
    P = np.asarray(P, np.float64)
    labels = np.asarray(labels, np.int64)
    rows = np.asarray(rows, np.int64)
    agree = np.zeros(len(P), np.int64)
    same = np.zeros(len(P), np.int64)
    for s_rows, s_labels in seed_sets:
        s_rows, s_labels = np.asarray(s_rows, np.int64), np.asarray(s_labels, np.int64)
        if len(s_rows) == 0:
            continue
        Q = np.asarray(Z[s_rows], np.float64)  # [M, d]
        d = np.sqrt(np.maximum(((P[:, None, :] - Q[None]) ** 2).sum(-1), 0.0))  # [K, M]
        mine = labels[:, None] == s_labels[None]  # [K, M]: same class
        d = np.where(mine, d, np.inf)
        agree += (mine.any(axis=1) & (d.min(axis=1) <= rho)).astype(np.int64)
        same += (mine & (rows[:, None] == s_rows[None])).any(axis=1).astype(np.int64)
    return agree, same


def typicality(P: np.ndarray, labels: np.ndarray, Z_train: np.ndarray,
               y_train: np.ndarray) -> np.ndarray:
    """Per prototype: the share of its class's training states at least as far from the
    class mean as it is (``nan`` for a class without training states). float64 ``[K]``."""
    P = np.asarray(P, np.float64)
    Z_train = np.asarray(Z_train, np.float64)
    y_train = np.asarray(y_train, np.int64)
    out = np.full(len(P), np.nan)
    for c in np.unique(labels):
        Zc = Z_train[y_train == c]
        if len(Zc) == 0:
            continue
        mu = Zc.mean(0)
        dc = np.linalg.norm(Zc - mu, axis=1)  # [n_c]
        js = np.flatnonzero(labels == c)
        dj = np.linalg.norm(P[js] - mu, axis=1)  # [k_c]
        out[js] = (dc[None, :] >= dj[:, None] - 1e-12 * (1 + dj[:, None])).mean(axis=1)
    return out


def coverage_purity(P: np.ndarray, labels: np.ndarray, Z_held: np.ndarray,
                    y_held: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per prototype: coverage of its class's held-out states and purity of those it claims
    (``nan`` where the class has no held-out state, or the prototype claims none)."""
    labels = np.asarray(labels, np.int64)
    y_held = np.asarray(y_held, np.int64)
    cov = np.full(len(P), np.nan)
    pur = np.full(len(P), np.nan)
    if len(Z_held) == 0 or len(P) == 0:
        return cov, pur
    j = nearest_prototype(Z_held, P)  # [H]
    for k in range(len(P)):
        mine = y_held == labels[k]
        if mine.any():
            cov[k] = float(np.mean(j[mine] == k))
        claimed = j == k
        if claimed.any():
            pur[k] = float(np.mean(y_held[claimed] == labels[k]))
    return cov, pur


def _f(v: float) -> float | None:
    return None if not np.isfinite(v) else round(float(v), 6)


def trust_records(task: Any, rows: np.ndarray, labels: np.ndarray,
                  seed_sets: Sequence[tuple[np.ndarray, np.ndarray]],
                  radius: float = 0.2) -> list[dict[str, Any]]:
    """The ``trust`` figures of each prototype (rows, labels) on ``task`` (see the module)."""
    ds = task.ds
    Z = ds.latents
    rows = np.asarray(rows, np.int64)
    labels = np.asarray(labels, np.int64)
    valid = rows >= 0
    P = np.asarray(Z[np.where(valid, rows, 0)], np.float64)
    rho = radius * cloud_radius(Z)
    agree, same = seed_support(P, labels, rows, seed_sets, Z, rho)
    typ = typicality(P, labels, Z[task.train_rows], ds.labels[task.train_rows])
    held = task.held_rows
    cov, pur = coverage_purity(P[valid], labels[valid], Z[held], ds.labels[held])
    cov_all = np.full(len(rows), np.nan)
    pur_all = np.full(len(rows), np.nan)
    cov_all[valid], pur_all[valid] = cov, pur
    S = len(seed_sets)
    out = []
    for k in range(len(rows)):
        if not valid[k]:
            out.append({})
            continue
        out.append({"seeds": S, "seeds_agreeing": int(agree[k]),
                    "seed_support": _f(agree[k] / S) if S else None,
                    "same_state_seeds": int(same[k]), "radius": radius, "rho_z": _f(rho),
                    "typicality": _f(typ[k]), "coverage": _f(cov_all[k]),
                    "purity": _f(pur_all[k])})
    return out


def source_seed_sets(task: Any, source: str, seeds: int, fill: str,
                     pwnet_epochs: int = 10) -> list[tuple[np.ndarray, np.ndarray]]:
    """The source's prototypes drawn with seeds ``0..seeds-1`` (PPA: discovery seeds)."""
    from core.pwnet.config import PWNetConfig
    from core.pwnet.prototypes import fill_missing, select_prototypes
    from core.pwnet.sources.ppa import for_seed

    out = []
    for s in range(seeds):
        if source == "ppa":
            protos = fill_missing(for_seed(task, s)[0], task, fill)
        else:
            protos = select_prototypes(source, task, None, s, PWNetConfig(epochs=pwnet_epochs),
                                       fill)
        out.append((np.asarray(protos.indices, np.int64), np.asarray(protos.labels, np.int64)))
    return out


def _rewrite_with_trust(path: Path, trust: list[dict[str, Any]]) -> None:
    """Add ``trust`` to each record of a prototypes.json (either form), atomically."""
    from core.io import atomic_write_json

    doc = json.loads(path.read_text())
    records = doc["prototypes"] if isinstance(doc, dict) else doc
    for rec, t in zip(records, trust, strict=True):
        if t:
            rec["trust"] = t
        else:
            rec.pop("trust", None)
    atomic_write_json(path, doc)


def run_trust(cfg: Any) -> str:
    """``ppa trust RUN``: measure every prototype set of the run, store the figures, print them."""
    import time

    from core.data.classes import read_prototype_records
    from core.io import atomic_write_json
    from core.provenance import provenance
    from core.pwnet.task import load_task
    from core.rundir import RunDir, check_fill
    from core.threads import set_threads

    if cfg.seeds < 1:
        raise PPAError(f"--seeds must be at least 1, got {cfg.seeds}")
    if not 0 < cfg.radius <= 2:
        raise PPAError(f"--radius must lie in (0, 2] (a fraction of the cloud's RMS radius), "
                       f"got {cfg.radius}")
    check_fill(cfg.fill_missing)
    set_threads(cfg.threads)
    rd = RunDir(cfg.run)
    task = load_task(cfg.run, fill_missing=cfg.fill_missing)  # the run's rule (refuses another)
    files: dict[str, Path] = {}
    if (rd.discovery / "prototypes.json").exists():
        files["ppa"] = rd.discovery / "prototypes.json"
    if (rd.root / "pwnet").is_dir():
        for sub in sorted(p for p in (rd.root / "pwnet").iterdir() if p.is_dir()):
            f = sub / "prototypes.json"
            if f.exists():
                files[f"pwnet/{sub.name}"] = f
    if cfg.sources:
        files = {k: v for k, v in files.items() if k.split("/")[-1] in cfg.sources}
    if not files:
        raise PPAError(f"{cfg.run}: no prototype set to measure (run ppa discover or ppa pwnet "
                       f"first{'; --sources ' + ', '.join(cfg.sources) if cfg.sources else ''})")
    sets_by_source: dict[str, list] = {}
    result: dict[str, Any] = {}
    lines = [f"{'set':<16} {'class':<18} {'row':>7}  {'seeds':>7}  {'typical':>7}  "
             f"{'coverage':>8}  {'purity':>6}"]
    for name, path in files.items():
        t0 = time.time()
        records, _ = read_prototype_records(path)
        source = name.split("/")[-1]
        fill = "none" if name == "ppa" else task.fill_missing  # discovery's own set is unfilled
        key = (source, fill)
        if key not in sets_by_source:
            n_seeds = cfg.seeds if source in SEEDED else 1
            sets_by_source[key] = source_seed_sets(task, source, n_seeds, fill, cfg.pwnet_epochs)
        rows = np.asarray([int(r["index"]) for r in records], np.int64)
        labels = np.asarray([int(r["class"]) for r in records], np.int64)
        trust = trust_records(task, rows, labels, sets_by_source[key], cfg.radius)
        _rewrite_with_trust(path, trust)
        result[name] = {"file": str(path), "source": source,
                        "deterministic": source not in SEEDED, "wall_time_s": round(time.time() - t0, 2),
                        "prototypes": [{"class": int(r["class"]), "index": int(r["index"]),
                                        "filled": bool(r.get("filled", False)), "trust": t}
                                       for r, t in zip(records, trust, strict=True)]}
        for r, t in zip(records, trust, strict=True):
            if not t:
                continue
            seeds = f"{t['seeds_agreeing']}/{t['seeds']}" + ("*" if source not in SEEDED else "")
            lines.append(f"{name:<16} {task.ds.class_names[int(r['class'])][:18]:<18} "
                         f"{int(r['index']):>7}  {seeds:>7}  {_pct(t['typicality']):>7}  "
                         f"{_pct(t['coverage']):>8}  {_pct(t['purity']):>6}")
    out = {"schema": "ppa-prototype-trust", "schema_version": 1, "env_id": task.ds.env_id,
           "run": str(cfg.run), "seeds": cfg.seeds, "radius": cfg.radius,
           "fill_missing": task.fill_missing, "holdout": task.holdout,
           "provenance": provenance(), "sets": result}
    atomic_write_json(rd.eval / "trust.json", out)
    lines.append(f"seeds: how many of {cfg.seeds} seeds ground the class within {cfg.radius} of "
                 f"the cloud's RMS radius of the prototype (* deterministic source: the same "
                 f"set for every seed); saved to {rd.eval / 'trust.json'} and each prototypes.json")
    return "\n".join(lines)


def _pct(v: float | None) -> str:
    return "-" if v is None else f"{100 * v:.0f} %"
