"""Project latent states to 3-D for the viewer: UMAP (seeded) or PCA, cached on disk.

A :class:`Projection` holds the 3-D coordinates of every dataset row and can place new
points of the same space (``transform``) and local linear structure (``linear``) in the
projected scene:

* **PCA** is linear, so ``transform`` is exact and ``linear`` maps a vector ``v`` to
  ``v @ components.T * scale``.
* **UMAP** (:func:`core.data.umap_layout.umap_layout`, seeded) has no global linear map. Both operations use the *local linear approximation
  from neighbours*: for a query ``y`` take its ``k`` nearest rows ``x_i`` (Euclidean, in the
  input space) with projected positions ``c_i``, fit the affine map
  ``c ~ c_bar + (x - x_bar) J`` by ridge-regularised least squares on those neighbours
  (``J`` is ``[d, 3]``), and evaluate it. A point is placed at ``c_bar + (y - x_bar) J``,
  clamped to the neighbourhood's extent (so a far-away query cannot fly off); a vector
  ``v`` at ``y`` maps to ``v J``. We do not call ``umap.UMAP.transform``: it needs the
  fitted model (pickling it is version-fragile and large) and re-runs an optimisation per
  call, which is too slow for a per-step live view. The same neighbour map also places
  points of *another* space in the scene (e.g. embedding-space proxies while projecting
  raw latents) through :class:`NeighbourMap`, using rows that exist in both spaces.

Coordinates are centred and scaled so the cloud's RMS radius is ``SCENE_RADIUS``; the
cache key covers the data bytes and every parameter, so a stale cache is never read.
This module has no UI imports.
"""

from __future__ import annotations

import hashlib
import json
import os
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Literal

import numpy as np

if TYPE_CHECKING:
    from core.data.umap_layout import Progress

Method = Literal["umap", "pca"]
SCENE_RADIUS = 1.0
CACHE_VERSION = 2  # 2: UMAP by core.data.umap_layout (1: umap-learn's default fit)
UMAP_EPOCHS = 200  # umap-learn's default above 10k rows (500 below); quality in benchmarks/umap.py


@dataclass(frozen=True)
class ProjectionParams:
    """Everything that determines a projection (and its cache key)."""

    method: Method = "umap"
    n_neighbors: int = 15
    min_dist: float = 0.1
    seed: int = 0
    n_components: int = 3

    def key(self, data: np.ndarray, space: str) -> str:
        h = hashlib.sha256()
        h.update(np.ascontiguousarray(data, dtype=np.float32).tobytes())
        h.update(str(data.shape).encode())
        spec = {"v": CACHE_VERSION, "space": space, "method": self.method, "seed": self.seed,
                "k": self.n_components}
        if self.method == "umap":
            spec.update(n_neighbors=self.n_neighbors, min_dist=round(self.min_dist, 6))
        h.update(json.dumps(spec, sort_keys=True).encode())
        return f"{space}-{self.method}-{h.hexdigest()[:16]}"


class NeighbourMap:
    """Local linear map from an input space to projected coordinates, fitted on neighbours.

    Parameters
    ----------
    X : [n, d] rows in the input space.
    coords : [n, 3] their projected positions.
    k : neighbours used per query.
    ridge : Tikhonov weight, relative to the neighbourhood's mean squared spread.
    """

    def __init__(self, X: np.ndarray, coords: np.ndarray, k: int = 15, ridge: float = 1e-2) -> None:
        self.X = np.ascontiguousarray(X, dtype=np.float32)
        self.coords = np.asarray(coords, dtype=np.float32)
        self.k = int(min(k, len(self.X)))
        self.ridge = ridge
        self._sq = np.einsum("ij,ij->i", self.X, self.X)

    def neighbours(self, y: np.ndarray) -> np.ndarray:
        """Indices of the ``k`` nearest rows to each query: [m, d] -> [m, k]."""
        y = np.atleast_2d(np.asarray(y, dtype=np.float32))
        d2 = self._sq[None, :] - 2.0 * (y @ self.X.T) + np.einsum("ij,ij->i", y, y)[:, None]
        k = self.k
        idx = np.argpartition(d2, k - 1, axis=1)[:, :k] if k < d2.shape[1] else np.tile(
            np.arange(d2.shape[1]), (len(y), 1))
        order = np.take_along_axis(d2, idx, axis=1).argsort(axis=1)
        return np.take_along_axis(idx, order, axis=1)

    def _fit(self, nb: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        Xn = self.X[nb].astype(np.float64)
        Cn = self.coords[nb].astype(np.float64)
        xb, cb = Xn.mean(0), Cn.mean(0)
        A = Xn - xb
        lam = self.ridge * max(float((A ** 2).sum()) / max(len(nb), 1), 1e-12)
        # dual form: J = A^T (A A^T + lam I)^-1 (C - c_bar), cheap since k << d
        G = A @ A.T + lam * np.eye(len(nb))
        J = A.T @ np.linalg.solve(G, Cn - cb)
        return xb, cb, J

    def points(self, Y: np.ndarray) -> np.ndarray:
        """Place query points: [m, d] -> [m, 3]."""
        Y = np.atleast_2d(np.asarray(Y, dtype=np.float64))
        out = np.empty((len(Y), self.coords.shape[1]), dtype=np.float32)
        for i, nb in enumerate(self.neighbours(Y)):
            xb, cb, J = self._fit(nb)
            p = cb + (Y[i] - xb) @ J
            lo, hi = self.coords[nb].min(0), self.coords[nb].max(0)
            pad = 0.5 * (hi - lo)
            out[i] = np.clip(p, lo - pad, hi + pad)
        return out

    def linear(self, at: np.ndarray, vectors: np.ndarray) -> np.ndarray:
        """Map input-space vectors ``[m, d]`` based at point ``at`` ``[d]`` to ``[m, 3]``."""
        nb = self.neighbours(np.asarray(at)[None])[0]
        _, _, J = self._fit(nb)
        return (np.atleast_2d(vectors).astype(np.float64) @ J).astype(np.float32)


@dataclass
class Projection:
    """3-D coordinates of every row of one space, and how to place new points in them."""

    coords: np.ndarray  # float32 [n, 3], centred, RMS radius SCENE_RADIUS
    params: ProjectionParams
    space: str
    data: np.ndarray = field(repr=False)  # the projected rows (for the neighbour map)
    mean: np.ndarray | None = None  # PCA only: input mean [d]
    components: np.ndarray | None = None  # PCA only: [3, d]
    offset: np.ndarray = field(default_factory=lambda: np.zeros(3, np.float32))
    scale: float = 1.0
    seconds: float = 0.0  # time spent computing (0 when read from cache)
    cached: bool = False
    _nmap: NeighbourMap | None = field(default=None, repr=False)

    @property
    def neighbour_map(self) -> NeighbourMap:
        if self._nmap is None:
            self._nmap = NeighbourMap(self.data, self.coords, k=max(self.params.n_neighbors, 8))
        return self._nmap

    def transform(self, Y: np.ndarray) -> np.ndarray:
        """Place new rows of the projected space: [m, d] -> [m, 3]."""
        Y = np.atleast_2d(np.asarray(Y, dtype=np.float64))
        if self.components is not None and self.mean is not None:
            return (((Y - self.mean) @ self.components.T - self.offset) * self.scale).astype(np.float32)
        return self.neighbour_map.points(Y)

    def linear(self, at: np.ndarray, vectors: np.ndarray) -> np.ndarray:
        """Map vectors based at ``at`` (input space) to scene vectors: [m, d] -> [m, 3]."""
        if self.components is not None:
            return (np.atleast_2d(vectors) @ self.components.T * self.scale).astype(np.float32)
        return self.neighbour_map.linear(at, vectors)


def _normalise(Y: np.ndarray) -> tuple[np.ndarray, np.ndarray, float]:
    offset = Y.mean(0)
    Yc = Y - offset
    rms = float(np.sqrt((Yc ** 2).sum(1).mean())) or 1.0
    scale = SCENE_RADIUS / rms
    return (Yc * scale).astype(np.float32), offset.astype(np.float32), scale


def _pca(X: np.ndarray, k: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    X64 = X.astype(np.float64)
    mean = X64.mean(0)
    Xc = X64 - mean
    # eigen-decomposition of the d x d covariance: cheap for d <= a few hundred
    C = Xc.T @ Xc / max(len(X) - 1, 1)
    w, V = np.linalg.eigh(C)
    comps = V[:, ::-1][:, :k].T  # [k, d]
    if comps.shape[0] < k:  # fewer dimensions than components: pad with zeros
        comps = np.vstack([comps, np.zeros((k - comps.shape[0], X.shape[1]))])
    # deterministic sign: largest-magnitude loading positive
    signs = np.sign(comps[np.arange(k), np.abs(comps).argmax(1)])
    comps = comps * np.where(signs == 0, 1, signs)[:, None]
    return Xc @ comps.T, mean, comps


def compute_projection(X: np.ndarray, params: ProjectionParams, space: str = "z",
                       progress: Progress | None = None) -> Projection:
    """Project ``X`` [n, d] to 3-D (no cache).

    ``progress(fraction, stage)`` is called as a UMAP fit goes on (see
    :func:`core.data.umap_layout.umap_layout`); an exception it raises stops the fit and
    propagates (nothing is returned or cached).
    """
    X = np.ascontiguousarray(X, dtype=np.float32)
    t0 = time.perf_counter()
    if params.method == "pca":
        Y, mean, comps = _pca(X, params.n_components)
        coords, offset, scale = _normalise(Y)
        return Projection(coords, params, space, X, mean.astype(np.float32),
                          comps.astype(np.float32), offset, scale, time.perf_counter() - t0)
    if params.method != "umap":
        raise ValueError(f"unknown projection method {params.method!r} (umap or pca)")
    from core.data.umap_layout import umap_layout  # scipy and numba: only when a UMAP is fitted

    Y = umap_layout(X, n_neighbors=params.n_neighbors, min_dist=params.min_dist,
                    n_components=params.n_components, seed=params.seed, n_epochs=UMAP_EPOCHS,
                    progress=progress)
    coords, offset, scale = _normalise(np.asarray(Y, dtype=np.float64))
    return Projection(coords, params, space, X, None, None, offset, scale, time.perf_counter() - t0)


def cache_path(X: np.ndarray, params: ProjectionParams, space: str, cache_dir: str | Path) -> Path:
    """Where :func:`load_or_compute` keeps the projection of ``X`` with ``params``."""
    return Path(cache_dir) / f"projection-{params.key(X, space)}.npz"


def load_cached(X: np.ndarray, params: ProjectionParams, space: str = "z",
                cache_dir: str | Path | None = None) -> Projection | None:
    """The cached projection of ``X`` [n, d], or ``None`` when there is none (never computes).

    Parameters
    ----------
    X : the projected rows (their bytes are part of the cache key).
    params : the projection's parameters (part of the key).
    space : the space's name (part of the key).
    cache_dir : the cache folder; ``None`` means no cache, so ``None`` is returned.

    Returns
    -------
    The projection with ``cached=True``, or ``None`` if the file is absent, unreadable or of
    the wrong shape.
    """
    if cache_dir is None:
        return None
    X = np.ascontiguousarray(X, dtype=np.float32)
    path = cache_path(X, params, space, cache_dir)
    if not path.exists():
        return None
    try:
        with np.load(path, allow_pickle=False) as f:
            mean = f["mean"] if f["mean"].size else None
            comps = f["components"] if f["components"].size else None
            proj = Projection(f["coords"].astype(np.float32), params, space, X, mean,
                              comps, f["offset"], float(f["scale"]), 0.0, True)
    except (OSError, ValueError, KeyError):
        return None  # unreadable cache: the caller recomputes and overwrites
    return proj if proj.coords.shape == (len(X), params.n_components) else None


def load_or_compute(X: np.ndarray, params: ProjectionParams, space: str = "z",
                    cache_dir: str | Path | None = None, progress: Progress | None = None) -> Projection:
    """Like :func:`compute_projection`, reading/writing ``cache_dir/<key>.npz`` when given."""
    X = np.ascontiguousarray(X, dtype=np.float32)
    proj = load_cached(X, params, space, cache_dir)
    if proj is not None:
        return proj
    proj = compute_projection(X, params, space, progress)
    if cache_dir is not None:
        path = cache_path(X, params, space, cache_dir)
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_suffix(f".{os.getpid()}-{threading.get_ident()}.tmp.npz")  # one per writer
        np.savez(tmp, coords=proj.coords, offset=proj.offset, scale=np.float64(proj.scale),
                 mean=proj.mean if proj.mean is not None else np.zeros(0, np.float32),
                 components=proj.components if proj.components is not None else np.zeros(0, np.float32))
        tmp.replace(path)
    return proj
