"""Local linear patches: greedy, PCA-checked neighbourhoods around anchor points.

For an anchor ``a`` the patch ``X_a`` starts as the anchor and its ``m - 1`` nearest neighbours
(Euclidean). The next ``n_candidates`` neighbours (``DiscoveryConfig.k``), in order of
distance, are then tried one by one: a
candidate ``c`` is kept iff, after refitting a centred PCA of rank ``q = min(m, |X| - 1)`` on
``X' = X_a + {c}``, every member ``x`` of ``X'`` is reconstructed with quality

    quality(x) = 1 - ||x - x_hat|| / r,     r = sqrt(mean_{x in X'} ||x - mean(X')||^2)

at least ``T``. A patch whose RMS radius is (numerically) zero, i.e. of identical points, has
quality 1. The patch basis ``P_a`` is the top-``m`` principal directions of the final set.

Kernel
------
One production kernel takes these decisions: the compiled per-anchor loop of
:mod:`core.discovery._numba_impl` (numba is a required dependency), which also builds the
final bases and, up to 8192 points, the neighbour ordering. Candidate tests use the small
Gram matrix of the members (the embedding dimension enters once), cheap exact shortcuts in
front of a full eigendecomposition, and float64 throughout. It is checked against two test
twins: the naive loop twin (``tests/discovery/naive.py``, the rule as written above) and a
batched numpy version of the same growth (``tests/discovery/numpy_twin.py``). Where the
paper is silent (RMS radius, rank cap, ties), see ``docs/method.md`` section "Patches".

Ties in distance (duplicate points) are broken by dataset index; the anchor always comes first.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch
from torch import Tensor

from core.discovery import _numba_kernels
from core.discovery._blas import single_blas
from core.discovery.arrays import PatchArrays, save_patches  # noqa: F401 - save_patches re-exported

#: RMS radius below which a set counts as identical points (quality 1).
RADIUS_EPS = 1e-12
#: Relative eigenvalue (of the trace) below which a principal direction is numerically absent
#: and its basis column is set to zero (all columns are zero for a set of identical points).
RANK_RTOL = 1e-9
#: Safety margin on the cheap shortcuts; borderline candidates go to the full test.
_MARGIN = 1e-9


@dataclass
class Patches:
    """A batch of local linear patches (all tensors on one device).

    Attributes
    ----------
    anchors : Tensor [n] int64
        Row index of each patch's anchor in the point set it was built on.
    members : Tensor [n, L] int64
        Member row indices in acceptance order (anchor first), padded with -1;
        L = min(N, m + n_candidates).
    counts : Tensor [n] int64
        Number of members per patch.
    centers : Tensor [n, d] float64
        Mean of each patch's members.
    bases : Tensor [n, d, m] float64
        Orthonormal top-m principal directions, by decreasing variance; columns beyond the
        patch's numerical rank are zero.
    sq_dists : ndarray [n, N] float64, optional
        Squared distances anchor -> every point (CPU), kept for the similarity's assignment.
    """

    anchors: Tensor
    members: Tensor
    counts: Tensor
    centers: Tensor
    bases: Tensor
    sq_dists: np.ndarray | None = field(default=None, repr=False)


def _sq_dists_to(points: np.ndarray, targets: np.ndarray,
                 chunk_elems: int = 1 << 22) -> np.ndarray:
    """Squared distances ``||targets_a - points_j||^2`` as [n, N], by explicit differences.

    Differences (not the ``|a|^2 + |b|^2 - 2ab`` expansion) make duplicate points exactly tied.
    Chunked over points so that memory stays ~``chunk_elems`` doubles.
    """
    n, d = targets.shape
    N = points.shape[0]
    step = max(1, chunk_elems // max(1, n * d))
    out = np.empty((n, N))
    for s in range(0, N, step):
        diff = targets[:, None, :] - points[None, s:s + step, :]  # [n, c, d]
        out[:, s:s + step] = np.einsum("ncd,ncd->nc", diff, diff)
    return out


def neighbour_order(points: np.ndarray, anchors: np.ndarray,
                    length: int) -> tuple[np.ndarray, np.ndarray]:
    """The first ``length`` points by distance from each anchor, anchor first.

    Ties are broken by index. Up to 8192 points a full stable sort is used; above that an
    ``argpartition`` pre-selection (exact except for ties exactly at the cut-off).

    Returns
    -------
    order : ndarray [n, length] int64
    sq_dists : ndarray [n, N] float64, squared distances anchor -> point (anchor itself 0).
    """
    d2 = _sq_dists_to(points, points[anchors])  # [n, N]
    key = d2.copy()
    key[np.arange(len(anchors)), anchors] = -1.0  # the anchor itself always comes first
    N = points.shape[0]
    if N <= 8192:
        return np.argsort(key, axis=1, kind="stable")[:, :length], d2
    idx = np.sort(np.argpartition(key, length - 1, axis=1)[:, :length], axis=1)
    vals = np.take_along_axis(key, idx, axis=1)
    perm = np.argsort(vals, axis=1, kind="stable")  # idx is sorted: ties stay in index order
    return np.take_along_axis(idx, perm, axis=1), d2


def _assemble(points: Tensor, anchors: Tensor, Xn: np.ndarray, an: np.ndarray,
              order: np.ndarray, d2: np.ndarray, ranks: np.ndarray, counts: np.ndarray,
              centers: np.ndarray, bases: np.ndarray) -> Patches:
    """:class:`Patches` on the device of ``points`` from the growth's rank-space result."""
    dev = points.device
    centers = centers + Xn[an]
    order_pad = np.concatenate([order, np.full((len(order), 1), -1)], axis=1)
    members = np.take_along_axis(order_pad, ranks, axis=1)  # [n, L], -1 padded
    return Patches(anchors=anchors.detach().to(dev, torch.long),
                   members=torch.from_numpy(members).to(dev),
                   counts=torch.from_numpy(counts).to(dev),
                   centers=torch.from_numpy(centers).to(dev),
                   bases=torch.from_numpy(bases).to(dev), sq_dists=d2)


@torch.no_grad()
def build_patches(points: Tensor, anchors: Tensor, m: int = 3, n_candidates: int = 20,
                  threshold: float = 0.9) -> Patches:
    """Grow one local linear patch per anchor (compiled, one anchor at a time).

    Parameters
    ----------
    points : Tensor [N, d]
        The point set (embeddings); converted to float64, never differentiated.
    anchors : Tensor [n] int64
        Row indices of the anchors.
    m : int
        Patch dimension (PCA rank); the initial set is the anchor and its m-1 nearest points.
    n_candidates : int
        Further nearest neighbours tried, in order of distance (``DiscoveryConfig.k``).
    threshold : float
        Reconstruction quality T every member must reach.

    Returns
    -------
    Patches
        On the device of ``points`` (the greedy growth itself runs on the CPU).
    """
    if m < 1 or n_candidates < 0:
        raise ValueError(f"m must be >= 1 and n_candidates >= 0, got m={m}, "
                         f"n_candidates={n_candidates}")
    if not _numba_kernels.ready():
        raise RuntimeError("patch growth needs numba (a required dependency), which cannot be "
                           "imported here")
    Xn = points.detach().to("cpu", torch.float64).numpy()  # [N, d]
    an = anchors.detach().to("cpu", torch.long).numpy()  # [n]
    N = Xn.shape[0]
    L = min(N, m + n_candidates)
    with single_blas():
        if N <= 8192:  # above, numpy's argpartition pre-selection wins
            order, d2 = _numba_kernels.neighbour_order(np.ascontiguousarray(Xn),
                                                       np.ascontiguousarray(an), L)
        else:
            order, d2 = neighbour_order(Xn, an, L)
        Xo = np.ascontiguousarray(Xn[order] - Xn[an][:, None, :])  # [n, L, d], anchor-shifted
        K = Xo @ Xo.transpose(0, 2, 1)  # uncentred Gram [n, L, L]
        ranks, counts = _numba_kernels.grow(K, m, float(threshold), RADIUS_EPS, _MARGIN)
        centers, bases = _numba_kernels.bases(Xo, K, ranks, counts, m, RANK_RTOL, RADIUS_EPS)
    return _assemble(points, anchors, Xn, an, order, d2, ranks, counts, centers, bases)


# -- the viewer's patches on disk (RUN/discovery/patches.npz) ---------------------------------

def load_patches(path: str | Path) -> Patches:
    """Read ``patches.npz`` (:func:`save_patches`) as :class:`Patches` on the CPU.

    ``anchors`` and ``members`` are dataset rows (the patches were built on the whole
    dataset); ``bases`` are ``[A, D, m]``. Read by :meth:`PatchArrays.load` (ValueError when a
    key is missing or the shapes do not agree).
    """
    a = PatchArrays.load(path)
    return Patches(torch.as_tensor(a.anchors), torch.as_tensor(a.members), torch.as_tensor(a.counts),
                   torch.as_tensor(a.centers), torch.as_tensor(a.bases))
