"""Benchmark prototype discovery: vectorised kernel beside the naive loop twin, one process.

Prints JSON with, per (d_z, anchors): median seconds per batch of patches + similarity and of
a whole training step, for the vectorised kernel and the naive twin
(``tests/discovery/naive.py``), their ratio, and whether both built identical patches; then
the wall time of a full discovery on a synthetic dataset (93k x 256 by default), measured
over ``--epochs`` epochs and extrapolated to 200 unless ``--full``.

    python -m benchmarks.discovery                 # per-batch table + 2-epoch estimate
    python -m benchmarks.discovery --full          # the whole 200-epoch run (long)
    python -m benchmarks.discovery --epochs 0      # per-batch table only
    python -m benchmarks.discovery --dz 64 --anchors 16 --dataset RUN/dataset  # real latents
    python -m benchmarks.discovery --dz 64 --anchors 16 --batch-dataset RUN/dataset  # + real-like
    python -m benchmarks.discovery --dataset RUN/dataset --full-run --epochs 200  # real full run

The full run first fits 1 epoch on 256 states, so one-time imports (torch's first Adam step
imports torch._dynamo, ~2 s) are not counted.

``--full-run`` (real dataset, exactly ``--epochs`` epochs, no synthetic table unless ``--dz``
is given) reports the whole per-epoch wall-time curve and, per epoch, the seconds spent in
patches and in the similarity; it records ``--sample-batches`` mini-batches (embeddings and
anchors, as the training step saw them) at the epochs of ``--sample-epochs`` (default: 1, 2,
the middle and the last), and after the run times the kernel and the naive twin on each in
the same process, with their ratio and whether both agree (``--save-batches`` keeps them).
"""

from __future__ import annotations

import argparse
import json
import platform
import statistics
import sys
import time
from pathlib import Path

import numpy as np
import torch

from core.discovery import PPA, DiscoveryConfig, _numba_kernels
from core.discovery import ppa as ppa_module
from core.discovery.embedding import Embedding
from core.discovery.losses import manifold_loss, proxy_anchor_loss
from core.discovery.patches import build_patches
from core.discovery.proxies import Proxies
from core.discovery.similarity import manifold_similarity
from core.threads import current as threads_in_force
from core.threads import set_threads
from tests.discovery import naive

ROOT = Path(__file__).resolve().parents[1]


def synthetic(n: int, d_z: int, n_classes: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Latents on per-class curved 2-D sheets in R^d_z plus noise (like the quality test)."""
    rng = np.random.default_rng(seed)
    y = rng.integers(0, n_classes, n)
    Z = np.empty((n, d_z), dtype=np.float32)
    for c in range(n_classes):
        idx = np.flatnonzero(y == c)
        Q, _ = np.linalg.qr(rng.normal(size=(d_z, 4)))
        o = rng.normal(size=d_z) * 2.0
        u, v = rng.uniform(0, np.pi, idx.size), rng.uniform(-1, 1, idx.size)
        pts = o + 3 * (np.cos(u)[:, None] * Q[:, 0] + np.sin(u)[:, None] * Q[:, 1]) \
            + v[:, None] * Q[:, 2] + 0.3 * (v ** 2)[:, None] * Q[:, 3]
        Z[idx] = pts + 0.05 * rng.normal(size=pts.shape)
    return Z, y.astype(np.int64)


def _median_time(fn, reps: int) -> float:
    """Median CPU seconds of this process per call (``time.process_time``).

    CPU time, not wall time: the benchmark machine is shared with trainings, and CPU time is
    what the kernel costs when it has a core to itself. (BLAS threads would count here too;
    the kernel keeps numpy's BLAS single-threaded.)
    """
    fn()  # warm-up
    ts = []
    for _ in range(reps):
        t = time.process_time()
        fn()
        ts.append(time.process_time() - t)
    return statistics.median(ts)


def per_batch(naive, d_z: int, n_anchors: int, reps: int, naive_reps: int, cfg: DiscoveryConfig,
              n_classes: int = 4) -> dict:
    Z, y = synthetic(cfg.batch_size * 8, d_z, n_classes, seed=d_z)
    torch.manual_seed(0)
    net = Embedding(d_z, cfg.embed_dim)
    proxies = Proxies(n_classes, cfg.embed_dim, 1, cfg.gamma)
    opts = [torch.optim.Adam(net.parameters(), cfg.lr), torch.optim.Adam(proxies.parameters(), cfg.lr)]
    z, yb = torch.from_numpy(Z[:cfg.batch_size]), torch.from_numpy(y[:cfg.batch_size])
    anchors = torch.randperm(cfg.batch_size, generator=torch.Generator().manual_seed(1))[:n_anchors]
    with torch.no_grad():
        e = net(z)
    E64 = e.double().numpy()
    an = anchors.numpy()

    def vec_kernel():
        P = build_patches(e, anchors, cfg.m, cfg.k, cfg.T)
        return P, manifold_similarity(e, P, cfg.n_alpha, cfg.n_beta)

    def naive_kernel():
        ps = naive.naive_patches(E64, an, cfg.m, cfg.k, cfg.T)
        return ps, torch.from_numpy(naive.naive_similarity(E64, an, ps, cfg.n_alpha, cfg.n_beta))

    def step(kernel):
        def run():
            eb = net(z)
            _, s = kernel()
            loss = proxy_anchor_loss(eb, yb, proxies.theta_q, proxies.labels, cfg.alpha, cfg.eps) \
                + manifold_loss(eb, s, cfg.delta)
            for o in opts:
                o.zero_grad()
            loss.backward()
            for o in opts:
                o.step()
            proxies.momentum_update()
        return run

    (P, s), (ps, s_ref) = vec_kernel(), naive_kernel()
    same = all(P.members[a][P.members[a] >= 0].tolist() == ps[a][0] for a in range(len(an)))
    t_vec = _median_time(vec_kernel, reps)
    t_naive = _median_time(naive_kernel, naive_reps)
    t_step_vec = _median_time(step(vec_kernel), reps)
    t_step_naive = _median_time(step(naive_kernel), naive_reps)
    return {"d_z": d_z, "anchors": n_anchors, "batch": cfg.batch_size,
            "mean_patch_size": float(P.counts.double().mean()),
            "identical_patches": bool(same),
            "max_abs_similarity_diff": float((s - s_ref).abs().max()),
            "kernel_s": {"vectorised": t_vec, "naive": t_naive, "ratio": t_naive / t_vec},
            "step_s": {"vectorised": t_step_vec, "naive": t_step_naive,
                       "ratio": t_step_naive / t_step_vec}}


def per_batch_real(naive, dataset: str, anchors: list[int], epochs: int, reps: int,
                   naive_reps: int, cfg: DiscoveryConfig, n_batches: int = 4) -> list[dict]:
    """Kernel vs naive twin on real-like batches: a dataset's latents embedded by a PPA
    trained ``epochs`` epochs (small patches, mixed accepts/rejects), ``n_batches`` batches."""
    from core.data.dataset import load_dataset

    ds = load_dataset(dataset)
    p = PPA(epochs=epochs, device="cpu").fit(ds.latents, ds.labels, n_classes=ds.n_classes,
                                            progress=False)
    E_all = torch.from_numpy(p.transform(ds.latents))
    rng = np.random.default_rng(0)
    rows = []
    for n_anchors in anchors:
        t_vec = t_naive = 0.0
        same, sizes, diff = True, [], 0.0
        for _ in range(n_batches):
            e = E_all[rng.choice(len(E_all), cfg.batch_size, replace=False)]
            an = torch.from_numpy(rng.choice(cfg.batch_size, n_anchors, replace=False))
            E64, a_np = e.double().numpy(), an.numpy()

            def vec_kernel(e=e, an=an):
                P = build_patches(e, an, cfg.m, cfg.k, cfg.T)
                return P, manifold_similarity(e, P, cfg.n_alpha, cfg.n_beta)

            def naive_kernel(E64=E64, a_np=a_np):
                ps = naive.naive_patches(E64, a_np, cfg.m, cfg.k, cfg.T)
                return ps, naive.naive_similarity(E64, a_np, ps, cfg.n_alpha, cfg.n_beta)

            (P, s), (ps, s_ref) = vec_kernel(), naive_kernel()
            same &= all(P.members[a][P.members[a] >= 0].tolist() == ps[a][0]
                        for a in range(n_anchors))
            diff = max(diff, float(np.abs(s.numpy() - s_ref).max()))
            sizes.append(float(P.counts.double().mean()))
            t_vec += _median_time(vec_kernel, reps) / n_batches
            t_naive += _median_time(naive_kernel, naive_reps) / n_batches
        rows.append({"data": dataset, "trained_epochs": epochs, "anchors": n_anchors,
                     "batch": cfg.batch_size, "mean_patch_size": statistics.mean(sizes),
                     "identical_patches": bool(same), "max_abs_similarity_diff": diff,
                     "kernel_s": {"vectorised": t_vec, "naive": t_naive,
                                  "ratio": t_naive / t_vec}})
    return rows


def full_run(n: int, d_z: int, n_classes: int, epochs: int, full: bool,
             dataset: str | None = None) -> dict:
    if dataset:
        from core.data.dataset import load_dataset

        ds = load_dataset(dataset)
        Z, y, n_classes = ds.latents, ds.labels, ds.n_classes
        n, d_z = Z.shape
    else:
        Z, y = synthetic(n, d_z, n_classes)
    PPA(epochs=1, device="cpu").fit(Z[:256], y[:256], n_classes=n_classes, progress=False)
    run_epochs = 200 if full else epochs
    p = PPA(epochs=run_epochs, device="cpu")
    t, c = time.perf_counter(), time.process_time()
    p.fit(Z, y, n_classes=n_classes, progress=False)
    wall, cpu = time.perf_counter() - t, time.process_time() - c
    per_epoch = [h["seconds"] for h in p.history_]
    steps = -(-n // p.config.batch_size)
    return {"data": dataset or "synthetic", "n": n, "d_z": d_z, "classes": n_classes,
            "epochs_run": run_epochs,
            "wall_s": wall, "cpu_s": cpu, "epoch_s_median": statistics.median(per_epoch),
            "cpu_step_ms": 1e3 * cpu / (steps * run_epochs),
            "estimated_200_epochs_cpu_min": cpu / run_epochs * 200 / 60,
            "step_ms": 1e3 * statistics.median(per_epoch) / steps,
            "estimated_200_epochs_min": None if full else statistics.median(per_epoch) * 200 / 60,
            "estimated_200_epochs_cpu_min_at_93k": cpu / run_epochs * 200 / 60 * 93_000 / n,
            "measured_200_epochs_min": wall / 60 if full else None,
            "final_losses": {k: p.history_[-1][k] for k in ("loss_pa", "loss_manifold")}}


def _steps_per_epoch(n: int, batch_size: int) -> int:
    """Training steps per epoch of :meth:`PPA.fit` (a last batch of one row is skipped)."""
    return sum(1 for s in range(0, n, batch_size) if min(batch_size, n - s) >= 2)


class _SamplingPPA(PPA):
    """:class:`PPA` that also records chosen mini-batches of its own training.

    ``wanted`` maps a global step number (0-based, over the whole run) to (epoch, batch); for
    those steps the embeddings ``e = h_theta(z)`` [B, D] (the training step's own, h_theta is
    stateless) and anchors [n] are kept in ``samples_``. Nothing else changes: same seed, same
    random draws, same results.
    """

    def __init__(self, config: DiscoveryConfig, wanted: dict[int, tuple[int, int]],
                 steps_per_epoch: int) -> None:
        super().__init__(config)
        self._wanted = wanted
        self._spe = steps_per_epoch
        self._step_no = 0
        self.samples_: list[dict] = []
        self.epoch_cpu_: list[float] = []  # CPU seconds of the steps of each epoch

    def _step(self, net, proxies, z, y, anchors, opts):
        where = self._wanted.get(self._step_no)
        if self._step_no % self._spe == 0:
            self.epoch_cpu_.append(0.0)
        self._step_no += 1
        t = time.process_time()
        if where is not None:
            with torch.no_grad():
                e = net(z).detach().clone()
            self.samples_.append({"epoch": where[0], "batch": where[1], "e": e,
                                  "anchors": anchors.detach().clone()})
        out = super()._step(net, proxies, z, y, anchors, opts)
        self.epoch_cpu_[-1] += time.process_time() - t
        return out


class _PhaseTimer:
    """Wall seconds per epoch spent in ``build_patches`` and ``manifold_similarity`` of the
    training step, and the mean patch size, by wrapping the two names in
    :mod:`core.discovery.ppa` for the duration of a ``with`` block."""

    def __init__(self, steps_per_epoch: int, epochs: int) -> None:
        self.spe = steps_per_epoch
        self.patches_s = np.zeros(epochs)
        self.similarity_s = np.zeros(epochs)
        self.size_sum = np.zeros(epochs)
        self.calls = np.zeros(epochs)
        self._n_patches = 0

    def __enter__(self) -> _PhaseTimer:
        self._orig = (ppa_module.build_patches, ppa_module.manifold_similarity)
        bp, ms = self._orig

        def build(*a, **kw):
            ep = min(self._n_patches // self.spe, len(self.calls) - 1)
            self._n_patches += 1
            t = time.perf_counter()
            P = bp(*a, **kw)
            self.patches_s[ep] += time.perf_counter() - t
            self.size_sum[ep] += float(P.counts.double().mean())
            self.calls[ep] += 1
            return P

        def similarity(*a, **kw):
            ep = min((self._n_patches - 1) // self.spe, len(self.calls) - 1)
            t = time.perf_counter()
            S = ms(*a, **kw)
            self.similarity_s[ep] += time.perf_counter() - t
            return S

        ppa_module.build_patches, ppa_module.manifold_similarity = build, similarity
        return self

    def __exit__(self, *exc) -> None:
        ppa_module.build_patches, ppa_module.manifold_similarity = self._orig


def _sample_row(smp: dict, cfg: DiscoveryConfig, reps: int, naive_reps: int) -> dict:
    """Kernel (patches + similarity) beside the naive twin on one recorded batch."""
    e, an = smp["e"], smp["anchors"]
    E64, a_np = e.double().numpy(), an.numpy()

    def vec_kernel():
        P = build_patches(e, an, cfg.m, cfg.k, cfg.T)
        return P, manifold_similarity(e, P, cfg.n_alpha, cfg.n_beta)

    def naive_kernel():
        ps = naive.naive_patches(E64, a_np, cfg.m, cfg.k, cfg.T)
        return ps, naive.naive_similarity(E64, a_np, ps, cfg.n_alpha, cfg.n_beta)

    (P, s), (ps, s_ref) = vec_kernel(), naive_kernel()
    same = all(P.members[a][P.members[a] >= 0].tolist() == ps[a][0] for a in range(len(a_np)))
    t_vec = _median_time(vec_kernel, reps)
    t_naive = _median_time(naive_kernel, naive_reps)
    return {"epoch": smp["epoch"], "batch": smp["batch"],
            "mean_patch_size": float(P.counts.double().mean()),
            "max_patch_size": int(P.counts.max()), "identical_patches": bool(same),
            "max_abs_similarity_diff": float(np.abs(s.numpy() - s_ref).max()),
            "kernel_s": t_vec, "naive_s": t_naive, "ratio": t_naive / t_vec}


def full_run_real(dataset: str, epochs: int, sample_epochs: list[int] | None,
                  sample_batches: int, reps: int, naive_reps: int,
                  save_batches: str | None = None, seed: int = 0) -> dict:
    """A whole discovery run on a real dataset: per-epoch curve, then the twin on its batches.

    Wall time per epoch is :attr:`PPA.history_`'s ``seconds``; ``epoch_cpu_s`` is this
    process's CPU time in the training steps of the epoch (on a shared machine wall time
    also counts waiting for a core; CPU time is the work). ``patches_s`` and ``similarity_s``
    are the wall seconds inside the two kernels (the rest is the network, the losses and
    Adam). Samples are timed after the run (CPU seconds, median of ``reps``).
    """
    from core.data.dataset import load_dataset

    ds = load_dataset(dataset)
    Z, y, C = ds.latents, ds.labels, ds.n_classes
    n, d_z = Z.shape
    cfg = DiscoveryConfig(epochs=epochs, device="cpu", seed=seed)
    spe = _steps_per_epoch(n, cfg.batch_size)
    if sample_epochs is None:
        sample_epochs = [1, 2, max(1, epochs // 2), epochs]
    sample_epochs = sorted({e for e in sample_epochs if 1 <= e <= epochs})
    nb = max(0, min(sample_batches, spe))
    wanted = {(ep - 1) * spe + (spe * j) // max(nb, 1): (ep, (spe * j) // max(nb, 1))
              for ep in sample_epochs for j in range(nb)}
    PPA(epochs=1, device="cpu").fit(Z[:256], y[:256], n_classes=C, progress=False)  # warm-up
    p = _SamplingPPA(cfg, wanted, spe)
    with _PhaseTimer(spe, epochs) as ph:
        t, c = time.perf_counter(), time.process_time()
        p.fit(Z, y, n_classes=C, progress=False)
        wall, cpu = time.perf_counter() - t, time.process_time() - c
    per_epoch = [h["seconds"] for h in p.history_]
    samples = [_sample_row(smp, cfg, reps, naive_reps) for smp in p.samples_]
    if save_batches:
        np.savez(save_batches, **{f"e_{i}": smp["e"].numpy() for i, smp in enumerate(p.samples_)},
                 **{f"anchors_{i}": smp["anchors"].numpy() for i, smp in enumerate(p.samples_)},
                 epochs=np.array([smp["epoch"] for smp in p.samples_]))

    def ratio(rows: list[dict]) -> float | None:
        return statistics.median(r["ratio"] for r in rows) if rows else None

    last = max(sample_epochs) if sample_epochs else None
    tail = min(10, epochs)
    r4 = lambda xs: [round(float(x), 4) for x in xs]  # noqa: E731
    return {"data": dataset, "n": n, "d_z": d_z, "classes": C, "epochs": epochs,
            "steps_per_epoch": spe, "seed": seed, "threads": threads_in_force(),
            "total_s": wall, "cpu_s": cpu, "sum_epoch_s": float(sum(per_epoch)),
            "epoch_s": {"first": per_epoch[0], "median": statistics.median(per_epoch),
                        "last": per_epoch[-1], "min": min(per_epoch), "max": max(per_epoch),
                        f"mean_first_{tail}": statistics.mean(per_epoch[:tail]),
                        f"mean_last_{tail}": statistics.mean(per_epoch[-tail:])},
            "epoch_cpu_s": {"first": p.epoch_cpu_[0], "median": statistics.median(p.epoch_cpu_),
                            "last": p.epoch_cpu_[-1], "max": max(p.epoch_cpu_)},
            "curve": {"epoch_s": r4(per_epoch), "epoch_cpu_s": r4(p.epoch_cpu_),
                      "patches_s": r4(ph.patches_s),
                      "similarity_s": r4(ph.similarity_s),
                      "mean_patch_size": r4(ph.size_sum / np.maximum(ph.calls, 1))},
            "kernel_share": float((ph.patches_s.sum() + ph.similarity_s.sum())
                                  / max(sum(per_epoch), 1e-12)),
            "samples": samples,
            "naive_ratio": {"early": ratio([r for r in samples if r["epoch"] <= 2]),
                            "late": ratio([r for r in samples if r["epoch"] == last]),
                            "all_identical": all(r["identical_patches"] for r in samples)},
            "prototypes": p.prototypes_.tolist(),
            "final_losses": {k: p.history_[-1][k] for k in ("loss_pa", "loss_manifold")}}


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--dz", type=int, nargs="*", default=None,
                    help="d_z of the synthetic per-batch table (none: skip it; default 64 256 "
                         "512, or none with --full-run)")
    ap.add_argument("--anchors", type=int, nargs="+", default=[4, 32, 128])
    ap.add_argument("--reps", type=int, default=15)
    ap.add_argument("--naive-reps", type=int, default=2)
    ap.add_argument("--n", type=int, default=93_000, help="states of the full-run dataset")
    ap.add_argument("--full-dz", type=int, default=256)
    ap.add_argument("--epochs", type=int, default=2,
                    help="epochs measured for the estimate (with --full-run: epochs of the run)")
    ap.add_argument("--full", action="store_true", help="run all 200 epochs")
    ap.add_argument("--dataset", default=None,
                    help="a real dataset directory for the full run (default: synthetic)")
    ap.add_argument("--full-run", action="store_true",
                    help="real-dataset run of exactly --epochs epochs (needs --dataset): the "
                         "per-epoch time curve, and the naive twin on batches of that run")
    ap.add_argument("--sample-epochs", type=int, nargs="*", default=None,
                    help="--full-run: epochs whose batches are timed beside the naive twin "
                         "(default: 1, 2, the middle and the last)")
    ap.add_argument("--sample-batches", type=int, default=3,
                    help="--full-run: batches recorded per sampled epoch (spread over it)")
    ap.add_argument("--save-batches", default=None,
                    help="--full-run: save the recorded batches (embeddings, anchors) to this .npz")
    ap.add_argument("--seed", type=int, default=0, help="--full-run: discovery seed")
    ap.add_argument("--batch-dataset", default=None,
                    help="also time per-batch kernels on this dataset's latents, embedded by a "
                         "briefly trained PPA (real-like patches)")
    ap.add_argument("--batch-epochs", type=int, default=8,
                    help="epochs of that PPA (--batch-dataset)")
    ap.add_argument("--threads", type=int, default=1,
                    help="CPU threads of torch, numba and BLAS (core.threads.set_threads)")
    args = ap.parse_args(argv)
    if args.full_run and not args.dataset:
        ap.error("--full-run needs --dataset RUN/dataset")
    if args.dz is None:
        args.dz = [] if args.full_run else [64, 256, 512]
    _numba_kernels.ready()  # import numba (the one patch kernel) before limiting threads
    set_threads(args.threads)  # after numba's import, so that its pool is limited too
    t = time.process_time()
    build_patches(torch.eye(8, dtype=torch.float64), torch.arange(2))  # load/compile the kernel
    first_call = time.process_time() - t
    cfg = DiscoveryConfig()
    out = {"machine": {"python": sys.version.split()[0], "torch": torch.__version__,
                       "platform": platform.platform(), "threads": threads_in_force()},
           "kernel": {"patches": "numba", "first_call_cpu_s": first_call},
           "config": {"m": cfg.m, "k": cfg.k, "T": cfg.T, "batch": cfg.batch_size},
           "per_batch": []}
    for d_z in args.dz:
        for a in args.anchors:
            row = per_batch(naive, d_z, a, args.reps, args.naive_reps, cfg)
            out["per_batch"].append(row)
            print(json.dumps(row), file=sys.stderr, flush=True)
    if args.batch_dataset:
        out["per_batch_real"] = per_batch_real(naive, args.batch_dataset, args.anchors,
                                               args.batch_epochs, args.reps, args.naive_reps, cfg)
        for row in out["per_batch_real"]:
            print(json.dumps(row), file=sys.stderr, flush=True)
    if args.full_run:
        out["full_run_real"] = full_run_real(args.dataset, args.epochs, args.sample_epochs,
                                             args.sample_batches, args.reps, args.naive_reps,
                                             args.save_batches, args.seed)
    elif args.epochs > 0 or args.full:
        out["full_run"] = full_run(args.n, args.full_dz, 4, args.epochs, args.full, args.dataset)
    print(json.dumps(out, indent=2))


if __name__ == "__main__":
    main()
