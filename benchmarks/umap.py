"""How long the viewer's UMAP layout of 10k real states takes, new vs umap-learn, and how good.

Each layout runs in a fresh Python subprocess, so imports and numba's compile count, with its
own ``NUMBA_CACHE_DIR``: **cold** is an empty cache folder (a newcomer right after
``pip install``), **warm** the same folder once more (every later start). Measured:

* ``new``: the viewer's projection, :func:`core.data.projection.compute_projection` with the
  default :class:`~core.data.projection.ProjectionParams` (``core.data.umap_layout``);
* ``old``: what the viewer ran before, ``umap.UMAP(n_components=3, n_neighbors=15,
  min_dist=0.1, random_state=0, init="spectral").fit_transform`` (umap-learn's defaults,
  500 epochs up to 10k rows);

``total_s`` is the subprocess's wall time, ``import_s`` the import of the layout's module
(umap-learn compiles pynndescent's typed kernels on import), ``fit_s`` the call, ``cpu_s``
the subprocess's CPU time (all of it, imports included: the figure a shared machine's load
does not inflate; one thread throughout). Quality, on
a seeded subsample of 2,000 of the rows (the same for every layout): sklearn's
``trustworthiness`` (k = 15) and the mean share of each row's 15 nearest input neighbours
that are among its 15 nearest in the layout (``knn_preservation``), for both and for PCA.
A competing CPU-bound process (a Python busy loop) occupies one core unless ``--no-load``.
Prints JSON. Usage (from the repository root)::

    python -m benchmarks.umap                          # new and old, cold and warm: minutes
    python -m benchmarks.umap --skip-old               # the new layout only (~1 min)
    python -m benchmarks.umap --latents runs/CartPole-v1/dataset/latents.npy --n 2000
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from benchmarks.first_start import BUSY_LOOP

ROOT = Path(__file__).resolve().parents[1]
DEFAULT_LATENTS = ROOT / "runs" / "LunarLander-v3" / "dataset" / "latents.npy"
QUALITY_ROWS = 2000
K = 15


def sample(latents: Path, n: int, seed: int = 0) -> np.ndarray:
    """``n`` rows of ``latents`` (a seeded choice, in file order), float32."""
    X = np.load(latents, mmap_mode="r")
    if n > len(X):
        raise SystemExit(f"--n {n}: {latents} has only {len(X)} rows")
    rows = np.sort(np.random.default_rng(seed).choice(len(X), n, replace=False))
    return np.ascontiguousarray(X[rows], dtype=np.float32)


def child(which: str, latents: Path, n: int, out: Path) -> dict:
    """Fit one layout in this process (the subprocess side); saves it to ``out``."""
    X = sample(latents, n)
    t0 = time.perf_counter()
    if which == "new":
        from core.data.projection import ProjectionParams, compute_projection

        t1 = time.perf_counter()
        Y = compute_projection(X, ProjectionParams()).coords
    else:
        import warnings

        import umap

        t1 = time.perf_counter()
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            Y = umap.UMAP(n_components=3, n_neighbors=K, min_dist=0.1, random_state=0,
                          init="spectral").fit_transform(X)
    t2 = time.perf_counter()
    np.save(out, np.asarray(Y, dtype=np.float32))
    return {"import_s": round(t1 - t0, 2), "fit_s": round(t2 - t1, 2),
            "cpu_s": round(time.process_time(), 2)}


def run_child(which: str, latents: Path, n: int, cache: Path, out: Path) -> dict:
    """One layout in a fresh subprocess with ``NUMBA_CACHE_DIR=cache``; its times."""
    env = dict(os.environ, NUMBA_CACHE_DIR=str(cache), OMP_NUM_THREADS="1", NUMBA_NUM_THREADS="1",
               OPENBLAS_NUM_THREADS="1", MKL_NUM_THREADS="1", PYTHONPATH=str(ROOT))
    t0 = time.perf_counter()
    p = subprocess.run([sys.executable, "-m", "benchmarks.umap", "--child", which, "--latents",
                        str(latents), "--n", str(n), "--out", str(out)],
                       env=env, cwd=ROOT, capture_output=True, text=True)
    total = time.perf_counter() - t0
    if p.returncode != 0:
        raise SystemExit(f"the {which} layout failed:\n{p.stderr[-2000:]}")
    times = json.loads(p.stdout.strip().splitlines()[-1])
    return {"total_s": round(total, 2), **times, "loadavg": round(os.getloadavg()[0], 2)}


def knn_sets(X: np.ndarray, k: int) -> np.ndarray:
    """Each row's ``k`` nearest other rows (exact, Euclidean): [n, k]."""
    X = X.astype(np.float64)
    sq = (X ** 2).sum(1)
    d2 = sq[:, None] - 2 * X @ X.T + sq[None, :]
    np.fill_diagonal(d2, np.inf)
    return np.argpartition(d2, k, axis=1)[:, :k]


def quality(X: np.ndarray, Y: np.ndarray, rows: np.ndarray) -> dict:
    """Trustworthiness and k-NN preservation of layout ``Y`` of ``X`` on ``rows``."""
    from sklearn.manifold import trustworthiness

    a, b = knn_sets(X[rows], K), knn_sets(Y[rows], K)
    kept = np.mean([len(np.intersect1d(p, q)) / K for p, q in zip(a, b, strict=True)])
    return {"trustworthiness": round(float(trustworthiness(X[rows], Y[rows], n_neighbors=K)), 4),
            "knn_preservation": round(float(kept), 4)}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--latents", type=Path, default=DEFAULT_LATENTS, help="a run's latents.npy")
    ap.add_argument("--n", type=int, default=10_000, help="rows laid out (a seeded subsample)")
    ap.add_argument("--skip-old", action="store_true", help="only the new layout")
    ap.add_argument("--no-load", action="store_true", help="without the competing process")
    ap.add_argument("--child", choices=("new", "old"), help=argparse.SUPPRESS)
    ap.add_argument("--out", type=Path, help=argparse.SUPPRESS)
    a = ap.parse_args(argv)
    if not a.latents.is_file():
        ap.error(f"--latents {a.latents}: no such file (a run's dataset/latents.npy)")
    if a.child:
        print(json.dumps(child(a.child, a.latents, a.n, a.out)))
        return 0

    X = sample(a.latents, a.n)
    rows = np.sort(np.random.default_rng(1).choice(a.n, min(QUALITY_ROWS, a.n), replace=False))
    load = None if a.no_load else subprocess.Popen([sys.executable, "-c", BUSY_LOOP.format(seconds=7200)])
    out: dict = {"latents": str(a.latents), "n": a.n, "competing_load": load is not None,
                 "cpu_count": os.cpu_count(), "loadavg_before": round(os.getloadavg()[0], 2)}
    try:
        with tempfile.TemporaryDirectory(prefix="ppa-umap-bench-") as tmp:
            for which in ("new",) if a.skip_old else ("new", "old"):
                cache = Path(tmp) / f"numba-{which}"
                cache.mkdir()
                res, Y = {}, None
                for temp in ("cold", "warm"):
                    path = Path(tmp) / f"{which}-{temp}.npy"
                    res[temp] = run_child(which, a.latents, a.n, cache, path)
                    Y = np.load(path) if Y is None else Y
                    if temp == "warm":
                        res["same_layout_cold_warm"] = bool(np.array_equal(Y, np.load(path)))
                res["quality"] = quality(X, Y, rows)
                out[which] = res
    finally:
        if load is not None:
            load.kill()
            load.wait()
    from core.data.projection import ProjectionParams, compute_projection

    out["pca_quality"] = quality(X, compute_projection(X, ProjectionParams(method="pca")).coords, rows)
    if "old" in out:
        out["speedup_cold"] = round(out["old"]["cold"]["total_s"] / out["new"]["cold"]["total_s"], 2)
        out["speedup_warm"] = round(out["old"]["warm"]["total_s"] / out["new"]["warm"]["total_s"], 2)
    out["loadavg_after"] = round(os.getloadavg()[0], 2)
    print(json.dumps(out, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
