"""Vectorised numpy twin of the patch growth: the test reference beside the numba kernel.

Production grows patches with one kernel only, the compiled per-anchor loop of
:mod:`core.discovery._numba_impl` (numba is a required dependency). This module is the same
greedy rule written a second way, batched over anchors in numpy float64, so that the two can
be checked against each other on many batches (and both against the naive loop twin in
:mod:`tests.discovery.naive`, which is the spec). It was the production fallback before numba
became required; its decisions are the kernel's exactly.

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
"""

from __future__ import annotations

import numpy as np
import torch
from torch import Tensor

from core.discovery._blas import single_blas
from core.discovery.patches import (
    _MARGIN,
    RADIUS_EPS,
    RANK_RTOL,
    Patches,
    _assemble,
    neighbour_order,
)

#: Initial speculative window (candidates tested at once against an unchanged set): 4 cuts
#: rejection runs to ~3 rounds and costs accept-heavy batches ~5% (measured on this machine).
_WINDOW = 4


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


@torch.no_grad()
def build_patches_numpy(points: Tensor, anchors: Tensor, m: int = 3, n_candidates: int = 20,
                        threshold: float = 0.9) -> Patches:
    """:func:`core.discovery.patches.build_patches` with the batched numpy growth above."""
    Xn = points.detach().to("cpu", torch.float64).numpy()
    an = anchors.detach().to("cpu", torch.long).numpy()
    L = min(Xn.shape[0], m + n_candidates)
    with single_blas():
        order, d2 = neighbour_order(Xn, an, L)
        Xo = Xn[order] - Xn[an][:, None, :]  # [n, L, d]
        ranks, counts = _grow_numpy(Xo, m, threshold, window=_WINDOW)
        centers, bases = pca_bases(Xo, ranks, counts, m)
    return _assemble(points, anchors, Xn, an, order, d2, ranks, counts, centers, bases)
