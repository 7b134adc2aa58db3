"""Local linear patches: greedy, PCA-checked neighbourhoods around anchor points.

For an anchor ``a`` the patch ``X_a`` starts as the anchor and its ``m - 1`` nearest neighbours
(Euclidean). The next ``k`` neighbours, in order of distance, are then tried one by one: a
candidate ``c`` is kept iff, after refitting a centred PCA of rank ``q = min(m, |X| - 1)`` on
``X' = X_a + {c}``, every member ``x`` of ``X'`` is reconstructed with quality

    quality(x) = 1 - ||x - x_hat|| / r,     r = sqrt(mean_{x in X'} ||x - mean(X')||^2)

at least ``T``. A patch whose RMS radius is (numerically) zero, i.e. of identical points, has
quality 1. The patch basis ``P_a`` is the top-``m`` principal directions of the final set.

Vectorisation
-------------
Batched over anchors; sequential only along candidate rank. All PCA quantities come from the
small Gram matrix ``G = Y Y^T`` of the centred members ``Y`` [s, d] (s <= m + k), so the
embedding dimension enters once per step. With ``G = U diag(lam) U^T`` (ascending), the
squared residual of member i is ``sum_{j below the top q} lam_j U_ij^2`` (a sum of
non-negative terms, no cancellation), and ``sum_i res_i^2 = sum_{j below top q} lam_j``. So
eigenvalues alone settle most decisions exactly:

* total residual <= ((1 - T) r)^2      -> every member passes   (accept),
* total residual / s > ((1 - T) r)^2   -> some member must fail (reject),

and only the anchors in between need eigenvectors (``eigh`` costs ~2.5x ``eigvalsh``). When
``s - 1 <= m`` the PCA is exact and the candidate is accepted without any eigensolve. The
Gram matrices grow with the largest patch (members are kept compacted at the front), not
with ``m + k``. Decisions are taken in float64.

Two kernels take these decisions. When numba imports (it ships with umap-learn), the greedy
growth, the final bases and the neighbour ordering run compiled, one anchor at a time
(:mod:`core.discovery._numba_kernels`; ~5x cheaper on real latents, where per-round numpy
overhead dominated); otherwise, or with ``kernel="numpy"``, the batched numpy kernel below.
Both are tested against the naive twin and against each other.

Ties in distance (duplicate points) are broken by dataset index; the anchor always comes first.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import torch
from torch import Tensor

from core.discovery import _numba_kernels
from core.discovery._blas import single_blas

#: RMS radius below which a set counts as identical points (quality 1).
RADIUS_EPS = 1e-12
#: Relative eigenvalue (of the trace) below which a principal direction is numerically absent
#: and its basis column is set to zero (all columns are zero for a set of identical points).
RANK_RTOL = 1e-9
#: Initial speculative window (candidates tested at once against an unchanged set): 4 cuts
#: rejection runs to ~3 rounds and costs accept-heavy batches ~5% (measured on this machine).
_WINDOW = 4
#: Safety margin on the eigenvalue-only shortcuts; borderline anchors go to the full test.
_MARGIN = 1e-9


@dataclass
class Patches:
    """A batch of local linear patches (all tensors on one device).

    Attributes
    ----------
    anchors : Tensor [n] int64
        Row index of each patch's anchor in the point set it was built on.
    members : Tensor [n, L] int64
        Member row indices in acceptance order (anchor first), padded with -1; L = min(N, m + k).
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


def _centred_gram(K: np.ndarray, ranks: np.ndarray, size: np.ndarray,
                  L: int) -> tuple[np.ndarray, np.ndarray]:
    """Centred Gram matrices [b, S, S] of member sets from the uncentred Gram ``K``.

    ``ranks`` [b, S] index rows of ``K`` (row ``L`` is all zeros: padding); ``size`` [b].
    ``G = H K_sub H`` with ``H`` the centring on the members; padding rows/cols are zero.
    """
    b = np.arange(len(ranks))
    Kt = K[b[:, None, None], ranks[:, :, None], ranks[:, None, :]]  # [b, S, S]
    inv = 1.0 / size
    rm = Kt.sum(2) * inv[:, None]  # row means over members (padding entries are 0)
    tot = rm.sum(1) * inv
    mask = ranks < L
    G = Kt - rm[:, :, None] - rm[:, None, :] + tot[:, None, None]
    G *= mask[:, :, None] & mask[:, None, :]
    return G, mask


def _principal(Xo: np.ndarray, ranks: np.ndarray, mask: np.ndarray, lam: np.ndarray,
               U: np.ndarray, m: int) -> np.ndarray:
    """Top-m principal directions [b, d, m] in R^d from a Gram eigendecomposition.

    ``P = Y^T U_m diag(lam_m)^(-1/2)`` with ``Y`` the centred members; columns whose
    eigenvalue is below ``RANK_RTOL`` times the trace are zero.
    """
    b, L1, d = Xo.shape
    S = ranks.shape[1]
    q = min(m, S)
    X = Xo[np.arange(b)[:, None], ranks] * mask[..., None]  # [b, S, d] (pad row is zeros)
    cnt = mask.sum(1)[:, None]
    Y = (X - (X.sum(1) / cnt)[:, None, :]) * mask[..., None]  # centred members
    lam_q = lam[:, ::-1][:, :q]  # descending
    U_q = U[:, :, ::-1][:, :, :q]
    trace = np.maximum(lam, 0.0).sum(1, keepdims=True)  # [b, 1]
    keep = (lam_q > RANK_RTOL * trace) & (trace > cnt * RADIUS_EPS ** 2)
    scale = np.where(keep, 1.0 / np.sqrt(np.where(keep, lam_q, 1.0)), 0.0)  # [b, q]
    P = Y.transpose(0, 2, 1) @ (U_q * scale[:, None, :])  # [b, d, q]
    if q < m:
        P = np.concatenate([P, np.zeros((b, d, m - q))], axis=2)
    return P


def _grow_numpy(Xo: np.ndarray, m: int, threshold: float,
                window: int = 1) -> tuple[np.ndarray, np.ndarray]:
    """Greedy growth in rank space (numpy float64; op overhead ~1 us instead of ~5 us).

    Parameters
    ----------
    Xo : ndarray [n, L, d]
        Neighbours of each anchor in distance order (rank 0 = anchor), minus the anchor
        (shifting by the anchor keeps Gram entries at patch scale: no cancellation).

    Returns
    -------
    ranks : ndarray [n, L] int64, accepted ranks compacted at the front, padded with L.
    counts : ndarray [n] int64.

    Notes
    -----
    *Speculative windows.* The greedy rule is sequential along candidate rank, but its
    outcome can be guessed: during a run of rejections the set does not change, so the next
    ``w`` candidates can all be tested against the current set at once (the first accepted
    one is exactly the greedy choice; tests after it are discarded); during a run of
    acceptances the tests are the nested prefixes ``X + c_1``, ``X + c_1 + c_2``, ... (all
    prefixes before the first rejection are exactly the greedy acceptances, and that rejection
    too). Windows double while a run lasts and restart at 2 in the other mode when it ends, so
    a run of length r costs O(log r) batched rounds instead of r. ``window`` is the first
    (reject-run) window.

    *Frames.* Each anchor keeps an orthonormal m-frame ``B`` (the top-m directions of its set
    at its last ``eigh``). By Ky Fan, for any frame ``total = min_V sum_i res_i^2 <=
    trace(G) - ||Y B||_F^2``; when that bound is within the per-member budget the candidate
    is accepted with no eigensolve. ``Y B`` comes from cached coordinates ``W = Xo B``. A stale
    frame (the set grew past it) is refreshed by the next accepting ``eigh``; otherwise the
    eigenvalue shortcuts of :func:`_quality_ok` decide.
    """
    n, L, d = Xo.shape
    m0 = min(m, L)
    Xp = np.concatenate([Xo, np.zeros((n, 1, d))], axis=1)  # [n, L+1, d], zero pad row
    K = Xp @ Xp.transpose(0, 2, 1)  # uncentred Gram [n, L+1, L+1]
    W = np.zeros((n, L + 1, m))  # neighbour coordinates in each anchor's frame
    stale = np.ones(n, dtype=bool)  # frame older than the current set
    ranks = np.full((n, L), L, dtype=np.int64)
    ranks[:, :m0] = np.arange(m0)
    counts = np.full(n, m0, dtype=np.int64)
    # |X| - 1 <= m: the PCA reconstructs exactly, the candidate is accepted (quality 1)
    first = min(L, m + 1)
    ranks[:, m0:first] = np.arange(m0, first)
    counts[:] = first
    pos = np.full(n, first, dtype=np.int64)  # next candidate rank per anchor
    win = np.full(n, max(1, window), dtype=np.int64)  # speculative window
    prefix = np.zeros(n, dtype=bool)  # window mode: accept-run (prefixes) or reject-run
    thr = (1.0 - threshold) ** 2
    tiny2 = RADIUS_EPS ** 2
    while True:
        act = np.flatnonzero(pos < L)
        if act.size == 0:
            break
        w = np.minimum(win[act], L - pos[act])  # window per active anchor
        start = np.cumsum(w) - w  # first pair of each anchor
        pa = np.repeat(act, w)  # pair -> anchor
        local = np.arange(int(w.sum())) - np.repeat(start, w)  # pair -> index in its window
        pm = prefix[pa]
        cand = pos[pa] + local  # the candidate each pair decides
        cnt = counts[pa]
        size = cnt + 1 + np.where(pm, local, 0)  # a prefix pair also holds the earlier ones
        S = int(size.max())
        P = pa.size
        sl = np.arange(S)[None, :]
        trial = ranks[pa, :S].copy()
        fill = (sl >= cnt[:, None]) & (sl < size[:, None])
        trial[fill] = np.where(pm[:, None], pos[pa][:, None] + sl - cnt[:, None],
                               cand[:, None])[fill]
        # centred Gram of the trial sets, G = H K_sub H (padding rows/cols zero)
        Kt = K[pa[:, None, None], trial[:, :, None], trial[:, None, :]]  # [P, S, S]
        inv = 1.0 / size
        rm = Kt.sum(2) * inv[:, None]
        mask = trial < L
        G = Kt - rm[:, :, None] - rm[:, None, :] + (rm.sum(1) * inv)[:, None, None]
        G *= mask[:, :, None] & mask[:, None, :]
        trace = G.diagonal(axis1=1, axis2=2).sum(1)
        lim = thr * trace * inv  # allowed residual^2 per member
        ok = (trace <= size * tiny2) | (size <= m + 1)
        fresh = ~stale[pa]
        if fresh.any():  # Ky Fan upper bound with the cached frames
            Wt = W[pa[:, None], trial]  # [P, S, m] (padding row of W is zero)
            Wc = (Wt - (Wt.sum(1) * inv[:, None])[:, None, :]) * mask[..., None]
            ub = trace - (Wc * Wc).sum((1, 2))
            ok |= fresh & (ub <= lim * (1.0 - _MARGIN))
        todo = ~ok
        full = todo & ~fresh & pm  # acceptance expected: eigh, to refresh the frame
        via_eigh = np.zeros(P, dtype=bool)
        if full.any():
            fi = np.flatnonzero(full)
            lam, U = _eigh(G[fi])
            acc = _residual_ok(lam, U, lim[fi], m)
            ok[fi] = acc
            via_eigh[fi[acc]] = True
            eig_of = np.full(P, -1)
            eig_of[fi] = np.arange(fi.size)
            cheap = todo & ~full
        else:
            cheap = todo
        if cheap.any():
            ok[cheap] = _cholesky_then_eigen(G[cheap], size[cheap], lim[cheap], mask[cheap],
                                             trace[cheap], m)
        # reject-run windows: the first accepted pair is the greedy choice, later ones are
        # discarded; accept-run windows: prefixes up to the first rejection are all accepted
        f_acc = np.minimum.reduceat(np.where(ok, local, L), start)  # [len(act)]
        f_rej = np.minimum.reduceat(np.where(ok, L, local), start)
        am = prefix[act]
        n_acc = np.where(am, np.minimum(f_rej, w), (f_acc < L).astype(np.int64))
        decided = np.where(am, np.minimum(f_rej + 1, w), np.where(f_acc < L, f_acc + 1, w))
        has = n_acc > 0
        if has.any():
            ah, nh = act[has], n_acc[has]
            rows = np.repeat(ah, nh)
            within = np.arange(int(nh.sum())) - np.repeat(np.cumsum(nh) - nh, nh)
            first_new = np.where(am[has], pos[ah], pos[ah] + f_acc[has])  # first accepted rank
            ranks[rows, np.repeat(counts[ah], nh) + within] = np.repeat(first_new, nh) + within
            counts[ah] += nh
            # frames: refreshed by an accepting eigh of the final set, kept by a frame-bound
            # acceptance, stale after an eigenvalue/Cholesky acceptance
            last = start[has] + np.where(am[has], nh - 1, f_acc[has])  # pair of the final set
            ve = via_eigh[last]
            if ve.any():
                g, pr = ah[ve], last[ve]
                e = eig_of[pr]
                B = _principal(Xp[g], trial[pr], mask[pr], lam[e], U[e], m)  # [g, d, m]
                W[g] = Xp[g] @ B
                stale[g] = False
            stale[ah[~ve & cheap[last]]] = True
        pos[act] += decided
        # next window: grow while the run continues, switch mode when it ends
        run_on = np.where(am, f_rej >= w, f_acc >= L)
        win[act] = np.where(run_on, np.minimum(2 * w, L), 2)
        prefix[act] = am ^ ~run_on
    return ranks, counts


try:  # numpy's batched LAPACK gufuncs, without the wrapper's per-call checks (~10 us)
    from numpy.linalg import _umath_linalg as _ul

    def _eigvalsh(G: np.ndarray) -> np.ndarray:
        """Batched eigenvalues, ascending (float64)."""
        return _ul.eigvalsh_lo(G, signature="d->d")

    def _eigh(G: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Batched eigendecomposition, ascending (float64)."""
        return _ul.eigh_lo(G, signature="d->dd")
except (ImportError, AttributeError):  # pragma: no cover - other numpy layouts
    _eigvalsh = np.linalg.eigvalsh
    _eigh = np.linalg.eigh


def _residual_ok(lam: np.ndarray, U: np.ndarray, lim: np.ndarray, m: int) -> np.ndarray:
    """Every member's squared residual below the top-m PCA is <= lim: [b] bool."""
    S = lam.shape[1]
    lam = np.maximum(lam[:, : S - m], 0.0)
    res2 = (U[:, :, : S - m] ** 2 * lam[:, None, :]).sum(2)  # [b, S]
    return (res2 <= lim[:, None]).all(1)


def _positive_definite(A: np.ndarray) -> np.ndarray:
    """Batched test "A is positive definite" by Cholesky (~10x cheaper than eigvalsh)."""
    return torch.linalg.cholesky_ex(torch.from_numpy(A)).info.numpy() == 0


def _cholesky_then_eigen(G: np.ndarray, size: np.ndarray, lim: np.ndarray, mask: np.ndarray,
                         trace: np.ndarray, m: int) -> np.ndarray:
    """Exact quality test; Cholesky settles the sure cases, :func:`_quality_ok` the rest.

    With ``j = |X| - 1 - m`` residual directions, ``total = sum of the j smallest eigenvalues
    of the centred scatter in 1-perp`` >= ``j * lam_min``. ``lam_min`` is compared with a
    constant ``c`` by a Cholesky of ``G_s - c I``, where ``G_s`` is G with its structural zero
    eigenvalue (the all-ones direction of the members) and the padding rows lifted to
    ``2 trace``:

    * ``G_s - (|X| lim / j) I`` positive definite -> total > |X| lim: some member fails (reject);
    * ``j == 1`` and ``G_s - lim I`` not positive definite -> total <= lim: all pass (accept).

    Both compare with a relative margin, so rounding in Cholesky cannot flip a decision.
    """
    b, S, _ = G.shape
    j = size - 1 - m  # >= 1 here
    big = 2.0 * trace + 1e-300
    u = mask / np.sqrt(size)[:, None]
    Gs = G + big[:, None, None] * (u[:, :, None] * u[:, None, :])
    Gs[:, np.arange(S), np.arange(S)] += big[:, None] * ~mask
    eye = np.eye(S)
    reject = _positive_definite(Gs - (size * lim * (1.0 + _MARGIN) / j)[:, None, None] * eye)
    accept = (j == 1) & ~reject
    if accept.any():
        c = lim[accept] * (1.0 - _MARGIN)
        accept[accept] = ~_positive_definite(Gs[accept] - c[:, None, None] * eye)
    ok = accept.copy()
    rest = ~(reject | accept)
    if rest.any():
        ok[rest] = _quality_ok(G[rest], size[rest], lim[rest], m)
    return ok


def _quality_ok(G: np.ndarray, size: np.ndarray, lim: np.ndarray, m: int) -> np.ndarray:
    """Exact PCA-quality test from centred Gram matrices G [b, S, S] of sets of ``size``.

    ``lim`` [b] is the allowed squared residual per member. Eigenvalues settle the sure cases
    (``total <= lim`` accepts, ``total > size * lim`` rejects); ``eigh`` only for the rest.
    """
    S = G.shape[-1]
    lam = _eigvalsh(G)  # [b, S] ascending
    total = np.maximum(lam[:, : S - m], 0.0).sum(1)  # = sum_i res_i^2
    ok = total <= lim * (1.0 - _MARGIN)
    todo = ~(ok | (total > size * lim * (1.0 + _MARGIN)))
    if todo.any():
        lam_t, U = _eigh(G[todo])
        ok[todo] = _residual_ok(lam_t, U, lim[todo], m)
    return ok


def pca_bases(Xo: np.ndarray, ranks: np.ndarray, counts: np.ndarray,
              m: int) -> tuple[np.ndarray, np.ndarray]:
    """Centres [n, d] (relative to ``Xo``'s origin) and top-m bases [n, d, m] of the sets."""
    n, L, d = Xo.shape
    S = max(int(counts.max()), 1)
    Xp = np.concatenate([Xo, np.zeros((n, 1, d))], axis=1)
    K = Xp @ Xp.transpose(0, 2, 1)
    r = ranks[:, :S]
    G, mask = _centred_gram(K, r, counts, L)
    lam, U = _eigh(G)
    P = _principal(Xp, r, mask, lam, U, m)
    X = Xp[np.arange(n)[:, None], r] * mask[..., None]
    return X.sum(1) / counts[:, None], P


#: Kernels :func:`build_patches` accepts; "auto" is numba when importable, else numpy.
KERNELS = ("auto", "numba", "numpy")


def _use_numba(kernel: str) -> bool:
    """Whether ``kernel`` resolves to the numba kernels (validates it)."""
    if kernel not in KERNELS:
        raise ValueError(f"kernel must be one of {KERNELS}, got {kernel!r}")
    if kernel == "numba" and not _numba_kernels.ready():
        raise RuntimeError("kernel='numba' needs numba, which cannot be imported")
    return kernel != "numpy" and _numba_kernels.ready()


def _grow_and_fit(Xo: np.ndarray, m: int, threshold: float,
                  use_numba: bool) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Greedy growth and final PCA: (ranks, counts, centres, bases), by the chosen kernel."""
    if use_numba:
        Xo = np.ascontiguousarray(Xo)
        K = Xo @ Xo.transpose(0, 2, 1)  # uncentred Gram [n, L, L]
        ranks, counts = _numba_kernels.grow(K, m, float(threshold), RADIUS_EPS, _MARGIN)
        centers, bases = _numba_kernels.bases(Xo, K, ranks, counts, m, RANK_RTOL, RADIUS_EPS)
        return ranks, counts, centers, bases
    ranks, counts = _grow_numpy(Xo, m, threshold, window=_WINDOW)
    centers, bases = pca_bases(Xo, ranks, counts, m)
    return ranks, counts, centers, bases


@torch.no_grad()
def build_patches(points: Tensor, anchors: Tensor, m: int = 3, k: int = 20,
                  threshold: float = 0.9, kernel: str = "auto") -> Patches:
    """Grow one local linear patch per anchor (vectorised over anchors).

    Parameters
    ----------
    points : Tensor [N, d]
        The point set (embeddings); converted to float64, never differentiated.
    anchors : Tensor [n] int64
        Row indices of the anchors.
    m : int
        Patch dimension (PCA rank); the initial set is the anchor and its m-1 nearest points.
    k : int
        Further candidates tried, in order of distance.
    threshold : float
        Reconstruction quality T every member must reach.
    kernel : {"auto", "numba", "numpy"}
        Implementation of the greedy growth: the compiled per-anchor loop
        (:mod:`core.discovery._numba_kernels`, default when numba imports) or the batched
        numpy one. Both take the same decisions.

    Returns
    -------
    Patches
        On the device of ``points`` (the greedy growth itself runs in numpy on the CPU).
    """
    if m < 1 or k < 0:
        raise ValueError(f"m must be >= 1 and k >= 0, got m={m}, k={k}")
    use_numba = _use_numba(kernel)
    dev = points.device
    Xn = points.detach().to("cpu", torch.float64).numpy()  # [N, d]
    an = anchors.detach().to("cpu", torch.long).numpy()  # [n]
    N = Xn.shape[0]
    L = min(N, m + k)
    with single_blas():
        if use_numba and N <= 8192:  # above, numpy's argpartition pre-selection wins
            order, d2 = _numba_kernels.neighbour_order(np.ascontiguousarray(Xn),
                                                       np.ascontiguousarray(an), L)
        else:
            order, d2 = neighbour_order(Xn, an, L)
        Xo = Xn[order] - Xn[an][:, None, :]  # [n, L, d]
        ranks, counts, centers, bases = _grow_and_fit(Xo, m, threshold, use_numba)
    centers = centers + Xn[an]
    order_pad = np.concatenate([order, np.full((len(order), 1), -1)], axis=1)
    members = np.take_along_axis(order_pad, ranks, axis=1)  # [n, L], -1 padded
    members_t = torch.from_numpy(members)
    return Patches(anchors=anchors.detach().to(dev, torch.long), members=members_t.to(dev),
                   counts=torch.from_numpy(counts).to(dev),
                   centers=torch.from_numpy(centers).to(dev),
                   bases=torch.from_numpy(bases).to(dev), sq_dists=d2)
