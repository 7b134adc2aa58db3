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
    python -m benchmarks.discovery --kernel numpy  # the numpy patch kernel (numba off)
    python -m benchmarks.discovery --dz 64 --anchors 16 --batch-dataset RUN/dataset  # + real-like

The full run first fits 1 epoch on 256 states, so one-time imports (torch's first Adam step
imports torch._dynamo, ~2 s) are not counted.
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
from core.discovery.embedding import Embedding
from core.discovery.losses import manifold_loss, proxy_anchor_loss
from core.discovery.patches import build_patches
from core.discovery.proxies import Proxies
from core.discovery.similarity import manifold_similarity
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


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--dz", type=int, nargs="*", default=[64, 256, 512],
                    help="d_z of the synthetic per-batch table (none: skip it)")
    ap.add_argument("--anchors", type=int, nargs="+", default=[4, 32, 128])
    ap.add_argument("--reps", type=int, default=15)
    ap.add_argument("--naive-reps", type=int, default=2)
    ap.add_argument("--n", type=int, default=93_000, help="states of the full-run dataset")
    ap.add_argument("--full-dz", type=int, default=256)
    ap.add_argument("--epochs", type=int, default=2, help="epochs measured for the estimate")
    ap.add_argument("--full", action="store_true", help="run all 200 epochs")
    ap.add_argument("--dataset", default=None,
                    help="a real dataset directory for the full run (default: synthetic)")
    ap.add_argument("--batch-dataset", default=None,
                    help="also time per-batch kernels on this dataset's latents, embedded by a "
                         "briefly trained PPA (real-like patches)")
    ap.add_argument("--batch-epochs", type=int, default=8,
                    help="epochs of that PPA (--batch-dataset)")
    ap.add_argument("--threads", type=int, default=1, help="torch CPU threads")
    ap.add_argument("--kernel", choices=("auto", "numpy"), default="auto",
                    help="patch kernel: auto (numba when importable) or numpy (numba off)")
    args = ap.parse_args(argv)
    torch.set_num_threads(args.threads)
    if args.kernel == "numpy":
        _numba_kernels.AVAILABLE = False
    kernel = "numba" if _numba_kernels.ready() else "numpy"
    t = time.process_time()
    build_patches(torch.eye(8, dtype=torch.float64), torch.arange(2))  # load/compile the kernel
    first_call = time.process_time() - t
    cfg = DiscoveryConfig()
    out = {"machine": {"python": sys.version.split()[0], "torch": torch.__version__,
                       "platform": platform.platform(), "threads": args.threads},
           "kernel": {"patches": kernel, "first_call_cpu_s": first_call},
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
    if args.epochs > 0 or args.full:
        out["full_run"] = full_run(args.n, args.full_dz, 4, args.epochs, args.full, args.dataset)
    print(json.dumps(out, indent=2))


if __name__ == "__main__":
    main()
