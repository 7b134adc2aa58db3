"""Numba-compiled discovery kernels: greedy patch growth, one sequential pass per anchor.

This is the one production kernel of patch growth (numba is a required dependency). The
batched numpy version of the same rule (``tests/discovery/numpy_twin.py``, once the
fallback, now a test twin) pays ~1 us of interpreter and dispatch overhead per array
operation, dozens of operations per round; on real latents (small patches, mixed accepts and
rejects) that overhead, not the arithmetic, is most of its cost. This kernel runs the rule
straight, anchor by anchor and candidate by candidate, compiled, and decides every candidate
exactly as the numpy twin's ``_residual_ok`` does (the naive twin's per-member test), with
the same cheap shortcuts in front, each safe by a relative margin:

1. ``|X'| - 1 <= m`` or an RMS radius ~0: accept (exact PCA / identical points);
2. Ky Fan bound with the frame of the last eigendecomposition: ``total <= trace - ||Y B||^2``
   for any orthonormal m-frame ``B``; ``<= lim`` accepts (no eigensolve);
3. Cholesky of the centred Gram with its structural null direction lifted:
   ``lam_min > |X'| lim / j`` rejects, and for ``j = 1`` ``lam_min <= lim`` accepts;
4. full eigendecomposition and every member's residual ``sum_{j below top m} lam_j U_ij^2 <= lim``
   (an eigenvalues-only step before it, as in the numpy twin, was measured slower here:
   on real latents most of the tests it cannot settle are rejections it cannot certify).

Eigendecompositions use a compiled tred2/tqli (:func:`_sym_eigh`, ~1 us at 5x5, ~4 us at
9x9) instead of LAPACK through numba (~3 and ~8 us: per-call overhead, and ~6 s more compile
time); a compiled cyclic Jacobi (slower above 6x6, always converges) is the fallback should
QL not converge.

All arithmetic is float64 in the anchor-shifted frame (entries at patch scale), from the
uncentred Gram ``K`` of each anchor's neighbours; the embedding dimension enters only in
``K`` and in the final bases.

Imported only through :mod:`core.discovery._numba_kernels` (which keeps ``import numba``
off the import path of :mod:`core.discovery`).
"""

from __future__ import annotations

import numpy as np
from numba import njit

#: Relative margin of the Ky Fan (frame) shortcut, wider than the others: a frame built from
#: eigenvectors is orthonormal only to ~eps * trace / lam, see ``_FRAME_RTOL``.
_FRAME_MARGIN = 1e-6
#: Frame columns need eigenvalue > this times the trace (orthonormal to ~1e-10 then); dropping
#: a column only loosens the bound.
_FRAME_RTOL = 1e-6


@njit(cache=True, nogil=True)
def _pythag(a, b):  # pragma: no cover - compiled
    """sqrt(a^2 + b^2) without overflow."""
    absa = abs(a)
    absb = abs(b)
    if absa > absb:
        return absa * np.sqrt(1.0 + (absb / absa) ** 2)
    if absb == 0.0:
        return 0.0
    return absb * np.sqrt(1.0 + (absa / absb) ** 2)


@njit(cache=True, nogil=True)
def _sym_eigh(A, n, d, e, z):  # pragma: no cover - compiled
    """Eigendecomposition of the symmetric ``A[:n, :n]``: Householder tridiagonalisation and
    implicit QL with eigenvectors (Numerical Recipes' ``tred2``/``tqli``, the algorithm LAPACK's
    ``dsteqr`` path uses at these sizes, without its per-call overhead: 2-2.5x cheaper up to
    12x12). ``d[:n]`` eigenvalues ascending, ``z[:n, :n]`` eigenvectors as columns. Returns
    False when QL does not converge (the caller then uses LAPACK)."""
    for i in range(n):
        for j in range(n):
            z[i, j] = A[i, j]
    for i in range(n - 1, 0, -1):
        lo = i - 1
        h = 0.0
        scale = 0.0
        if lo > 0:
            for k in range(i):
                scale += abs(z[i, k])
            if scale == 0.0:
                e[i] = z[i, lo]
            else:
                for k in range(i):
                    z[i, k] /= scale
                    h += z[i, k] * z[i, k]
                f = z[i, lo]
                g = -np.sqrt(h) if f >= 0.0 else np.sqrt(h)
                e[i] = scale * g
                h -= f * g
                z[i, lo] = f - g
                f = 0.0
                for j in range(i):
                    z[j, i] = z[i, j] / h
                    g = 0.0
                    for k in range(j + 1):
                        g += z[j, k] * z[i, k]
                    for k in range(j + 1, i):
                        g += z[k, j] * z[i, k]
                    e[j] = g / h
                    f += e[j] * z[i, j]
                hh = f / (h + h)
                for j in range(i):
                    f = z[i, j]
                    g = e[j] - hh * f
                    e[j] = g
                    for k in range(j + 1):
                        z[j, k] -= f * e[k] + g * z[i, k]
        else:
            e[i] = z[i, lo]
        d[i] = h
    d[0] = 0.0
    e[0] = 0.0
    for i in range(n):
        if d[i] != 0.0:
            for j in range(i):
                g = 0.0
                for k in range(i):
                    g += z[i, k] * z[k, j]
                for k in range(i):
                    z[k, j] -= g * z[k, i]
        d[i] = z[i, i]
        z[i, i] = 1.0
        for j in range(i):
            z[j, i] = 0.0
            z[i, j] = 0.0
    # implicit QL
    eps = 2.220446049250313e-16
    for i in range(1, n):
        e[i - 1] = e[i]
    e[n - 1] = 0.0
    for lo in range(n):
        it = 0
        while True:
            m = lo
            while m < n - 1:
                dd = abs(d[m]) + abs(d[m + 1])
                if abs(e[m]) <= eps * dd:
                    break
                m += 1
            if m == lo:
                break
            if it == 60:
                return False
            it += 1
            g = (d[lo + 1] - d[lo]) / (2.0 * e[lo])
            r = _pythag(g, 1.0)
            g = d[m] - d[lo] + e[lo] / (g + (abs(r) if g >= 0.0 else -abs(r)))
            s = 1.0
            c = 1.0
            p = 0.0
            early = False
            i = m - 1
            while i >= lo:
                f = s * e[i]
                b = c * e[i]
                r = _pythag(f, g)
                e[i + 1] = r
                if r == 0.0:
                    d[i + 1] -= p
                    e[m] = 0.0
                    early = True
                    break
                s = f / r
                c = g / r
                g = d[i + 1] - p
                r = (d[i] - g) * s + 2.0 * c * b
                p = s * r
                d[i + 1] = g + p
                g = c * r - b
                for k in range(n):
                    f = z[k, i + 1]
                    z[k, i + 1] = s * z[k, i] + c * f
                    z[k, i] = c * z[k, i] - s * f
                i -= 1
            if early:
                continue
            d[lo] -= p
            e[lo] = g
            e[m] = 0.0
    # sort ascending
    for i in range(1, n):
        j = i
        while j > 0 and d[j - 1] > d[j]:
            t = d[j]
            d[j] = d[j - 1]
            d[j - 1] = t
            for r2 in range(n):
                t = z[r2, j]
                z[r2, j] = z[r2, j - 1]
                z[r2, j - 1] = t
            j -= 1
    return True


@njit(cache=True, nogil=True)
def _jacobi_eigh(A0, s, lam, V, a):  # pragma: no cover - compiled
    """Fallback eigendecomposition of ``A0[:s, :s]`` by cyclic Jacobi (Numerical Recipes'
    ``jacobi``: always converges, slower than :func:`_sym_eigh`). ``lam`` ascending, ``V``
    eigenvectors as columns, ``a`` workspace [s, s]."""
    for i in range(s):
        for j in range(s):
            a[i, j] = A0[i, j]
            V[i, j] = 0.0
        V[i, i] = 1.0
    b = np.empty(s)
    z = np.zeros(s)
    d = np.empty(s)
    for i in range(s):
        d[i] = a[i, i]
        b[i] = d[i]
    for sweep in range(60):
        sm = 0.0
        for p in range(s - 1):
            for q in range(p + 1, s):
                sm += abs(a[p, q])
        if sm == 0.0:
            break
        tresh = 0.2 * sm / (s * s) if sweep < 3 else 0.0
        for p in range(s - 1):
            for q in range(p + 1, s):
                g = 100.0 * abs(a[p, q])
                if sweep > 3 and abs(d[p]) + g == abs(d[p]) and abs(d[q]) + g == abs(d[q]):
                    a[p, q] = 0.0
                elif abs(a[p, q]) > tresh:
                    h = d[q] - d[p]
                    if abs(h) + g == abs(h):
                        t = a[p, q] / h
                    else:
                        theta = 0.5 * h / a[p, q]
                        t = 1.0 / (abs(theta) + np.sqrt(1.0 + theta * theta))
                        if theta < 0.0:
                            t = -t
                    c = 1.0 / np.sqrt(1 + t * t)
                    sn = t * c
                    tau = sn / (1.0 + c)
                    h = t * a[p, q]
                    z[p] -= h
                    z[q] += h
                    d[p] -= h
                    d[q] += h
                    a[p, q] = 0.0
                    for j in range(p):
                        g = a[j, p]
                        h = a[j, q]
                        a[j, p] = g - sn * (h + g * tau)
                        a[j, q] = h + sn * (g - h * tau)
                    for j in range(p + 1, q):
                        g = a[p, j]
                        h = a[j, q]
                        a[p, j] = g - sn * (h + g * tau)
                        a[j, q] = h + sn * (g - h * tau)
                    for j in range(q + 1, s):
                        g = a[p, j]
                        h = a[q, j]
                        a[p, j] = g - sn * (h + g * tau)
                        a[q, j] = h + sn * (g - h * tau)
                    for j in range(s):
                        g = V[j, p]
                        h = V[j, q]
                        V[j, p] = g - sn * (h + g * tau)
                        V[j, q] = h + sn * (g - h * tau)
        for p in range(s):
            b[p] += z[p]
            d[p] = b[p]
            z[p] = 0.0
    # sort ascending (insertion sort), permute V columns
    for i in range(s):
        lam[i] = d[i]
    for i in range(1, s):
        j = i
        while j > 0 and lam[j - 1] > lam[j]:
            tmp = lam[j]
            lam[j] = lam[j - 1]
            lam[j - 1] = tmp
            for r in range(s):
                tmp = V[r, j]
                V[r, j] = V[r, j - 1]
                V[r, j - 1] = tmp
            j -= 1


@njit(cache=True, nogil=True)
def _eigh(A, s, lam, U, e):  # pragma: no cover - compiled
    """Eigendecomposition of ``A[:s, :s]`` into ``lam[:s]`` (ascending), ``U[:s, :s]``."""
    if not _sym_eigh(A, s, lam, e, U):  # pragma: no cover - QL has not failed in tests
        _jacobi_eigh(A, s, lam, U, np.empty((s, s)))


@njit(cache=True, nogil=True)
def _shifted_pd(A, c, s, work):  # pragma: no cover - compiled
    """Is ``A[:s, :s] - c I`` positive definite?  (Cholesky, stops at the first failure.)"""
    for j in range(s):
        v = A[j, j] - c
        for k in range(j):
            v -= work[j, k] * work[j, k]
        if not v > 0.0:  # also catches NaN
            return False
        dj = np.sqrt(v)
        work[j, j] = dj
        for i in range(j + 1, s):
            t = A[i, j]
            for k in range(j):
                t -= work[i, k] * work[j, k]
            work[i, j] = t / dj
    return True


@njit(cache=True, nogil=True)
def _residuals_ok(lam, U, s, m, lim):  # pragma: no cover - compiled
    """Every member's squared residual below the top-m directions is <= lim."""
    for i in range(s):
        r = 0.0
        for j in range(s - m):
            if lam[j] > 0.0:
                r += lam[j] * U[i, j] * U[i, j]
        if r > lim:
            return False
    return True


@njit(cache=True, nogil=True)
def _refresh_frame(Ka, trial, s, lam, U, m, W):  # pragma: no cover - compiled
    """Coordinates ``W[r] = B^T x_r`` of every neighbour in the top-m frame of the set
    ``trial[:s]`` (``B = Y^T U_m lam_m^-1/2``, columns with tiny eigenvalues zero)."""
    L = Ka.shape[0]
    tr = 0.0
    for j in range(s):
        if lam[j] > 0.0:
            tr += lam[j]
    coef = np.zeros((s, m))
    for k in range(min(m, s)):
        jj = s - 1 - k
        if lam[jj] > _FRAME_RTOL * tr and lam[jj] > 0.0:
            sc = 1.0 / np.sqrt(lam[jj])
            for i in range(s):
                coef[i, k] = U[i, jj] * sc
    for r in range(L):
        mu = 0.0
        for i in range(s):
            mu += Ka[r, trial[i]]
        mu /= s
        for k in range(m):
            w = 0.0
            for i in range(s):
                w += (Ka[r, trial[i]] - mu) * coef[i, k]
            W[r, k] = w


@njit(cache=True, nogil=True)
def grow(K, m, threshold, radius_eps, margin):  # pragma: no cover - compiled
    """Greedy growth in rank space for every anchor.

    Parameters
    ----------
    K : float64 [n, L, L]
        Uncentred Gram of each anchor's neighbours in distance order (rank 0 = the anchor),
        minus the anchor.

    Returns
    -------
    ranks : int64 [n, L], accepted ranks compacted at the front, padded with L.
    counts : int64 [n].
    """
    n, L, _ = K.shape
    ranks = np.full((n, L), L, np.int64)
    counts = np.zeros(n, np.int64)
    thr = (1.0 - threshold) ** 2
    tiny2 = radius_eps * radius_eps
    G = np.empty((L, L))
    Gs = np.empty((L, L))
    work = np.empty((L, L))
    W = np.zeros((L, m))
    rm = np.empty(L)
    trial = np.empty(L, np.int64)
    lam = np.empty(L)
    U = np.empty((L, L))
    ebuf = np.empty(L)
    first = min(L, m + 1)
    for a in range(n):
        Ka = K[a]
        for r in range(first):
            ranks[a, r] = r
            trial[r] = r
        cnt = first
        have_frame = False
        for c in range(first, L):
            s = cnt + 1
            trial[cnt] = c
            # centred Gram of the trial set, G = H K_sub H
            tot = 0.0
            for i in range(s):
                acc = 0.0
                ti = trial[i]
                for j in range(s):
                    acc += Ka[ti, trial[j]]
                rm[i] = acc / s
                tot += rm[i]
            tot /= s
            trace = 0.0
            for i in range(s):
                ti = trial[i]
                for j in range(s):
                    G[i, j] = Ka[ti, trial[j]] - rm[i] - rm[j] + tot
                trace += G[i, i]
            lim = thr * trace / s
            decided = False
            ok = False
            if trace <= s * tiny2:
                decided = True
                ok = True
            if not decided and have_frame:  # Ky Fan upper bound on the total residual
                fro = 0.0
                for k in range(m):
                    mu = 0.0
                    for i in range(s):
                        mu += W[trial[i], k]
                    mu /= s
                    for i in range(s):
                        v = W[trial[i], k] - mu
                        fro += v * v
                if trace - fro <= lim * (1.0 - _FRAME_MARGIN):
                    decided = True
                    ok = True
            if not decided:  # Cholesky bounds on the smallest non-null eigenvalue
                jres = s - 1 - m
                lift = (2.0 * trace + 1e-300) / s
                for i in range(s):
                    for j in range(s):
                        Gs[i, j] = G[i, j] + lift
                if _shifted_pd(Gs, s * lim * (1.0 + margin) / jres, s, work):
                    decided = True  # reject
                elif jres == 1 and not _shifted_pd(Gs, lim * (1.0 - margin), s, work):
                    decided = True
                    ok = True
            if not decided:  # exact per-member test (eigvalsh first was measured slower)
                _eigh(G, s, lam, U, ebuf)
                ok = _residuals_ok(lam, U, s, m, lim)
                if ok:
                    _refresh_frame(Ka, trial, s, lam, U, m, W)
                    have_frame = True
            if ok:
                ranks[a, cnt] = c
                cnt += 1
        counts[a] = cnt
    return ranks, counts


@njit(cache=True, nogil=True)
def bases(Xo, K, ranks, counts, m, rank_rtol, radius_eps):  # pragma: no cover - compiled
    """Centres [n, d] (relative to the anchor) and top-m bases [n, d, m] of the final sets.

    Same rule as :func:`core.discovery.patches._principal`: ``P = Y^T U_m lam_m^-1/2``,
    columns with eigenvalue <= ``rank_rtol`` times the trace zero, all zero for a set of
    identical points.
    """
    n, L, d = Xo.shape
    centers = np.zeros((n, d))
    P = np.zeros((n, d, m))
    G = np.empty((L, L))
    rm = np.empty(L)
    lam = np.empty(L)
    U = np.empty((L, L))
    ebuf = np.empty(L)
    for a in range(n):
        s = counts[a]
        if s == 0:
            continue
        idx = ranks[a, :s]
        Ka = K[a]
        for i in range(s):
            for t in range(d):
                centers[a, t] += Xo[a, idx[i], t]
        for t in range(d):
            centers[a, t] /= s
        tot = 0.0
        for i in range(s):
            acc = 0.0
            for j in range(s):
                acc += Ka[idx[i], idx[j]]
            rm[i] = acc / s
            tot += rm[i]
        tot /= s
        for i in range(s):
            for j in range(s):
                G[i, j] = Ka[idx[i], idx[j]] - rm[i] - rm[j] + tot
        _eigh(G, s, lam, U, ebuf)
        tr = 0.0
        for j in range(s):
            if lam[j] > 0.0:
                tr += lam[j]
        if not tr > s * radius_eps * radius_eps:
            continue
        for k in range(min(m, s)):
            jj = s - 1 - k
            if not lam[jj] > rank_rtol * tr:
                continue
            sc = 1.0 / np.sqrt(lam[jj])
            for i in range(s):
                w = U[i, jj] * sc
                row = idx[i]
                for t in range(d):
                    P[a, t, k] += (Xo[a, row, t] - centers[a, t]) * w
    return centers, P


@njit(cache=True, nogil=True)
def neighbour_order(X, anchors, length):  # pragma: no cover - compiled
    """The first ``length`` points by distance from each anchor (anchor first, ties by index),
    and squared distances [n, N] by explicit differences (duplicates tie exactly).

    Same rule as :func:`core.discovery.patches.neighbour_order` (a stable sort of the squared
    distances with the anchor's own entry set to -1), by selection instead of a full sort.
    """
    N, d = X.shape
    n = anchors.shape[0]
    d2 = np.empty((n, N))
    order = np.empty((n, length), np.int64)
    key = np.empty(N)
    best = np.empty(max(length, 1))
    XT = np.ascontiguousarray(X.T)  # [d, N]: the inner loop over points vectorises
    for a in range(n):
        xa = X[anchors[a]]
        key[:] = 0.0
        for t in range(d):  # per point, the sum still runs over t in order
            c = xa[t]
            row = XT[t]
            for j in range(N):
                v = c - row[j]
                key[j] += v * v
        d2[a] = key
        key[anchors[a]] = -1.0
        # the `length` smallest by (key, index): insertion into a sorted buffer, points in
        # index order, a tie going after the earlier point (O(N) when most points miss)
        cnt = 0
        for j in range(N):
            kj = key[j]
            if cnt == length and not kj < best[length - 1]:
                continue
            p = cnt if cnt < length else length - 1
            while p > 0 and best[p - 1] > kj:
                best[p] = best[p - 1]
                order[a, p] = order[a, p - 1]
                p -= 1
            best[p] = kj
            order[a, p] = j
            if cnt < length:
                cnt += 1
    return order, d2


@njit(cache=True, nogil=True)
def _inv_pow(x, a, two_a):  # pragma: no cover - compiled
    """``x ** -a`` for x >= 1; by repeated squaring when ``two_a = 2a`` is a small integer
    (-1 otherwise), the same operations as :func:`core.discovery.similarity._inv_pow`."""
    if two_a < 0:
        return np.exp(-a * np.log(x))
    r = 1.0 / x
    out = np.sqrt(r) if two_a % 2 else 1.0
    e = two_a // 2
    while e:
        if e & 1:
            out = out * r
        e >>= 1
        if e:
            r = r * r
    return out


@njit(cache=True, nogil=True)
def fused_manifold_similarity(XP, assign, sq, gram, n_alpha, two_alpha, n_beta,
                              two_beta):  # pragma: no cover
    """Symmetric similarity [N, N] from the projections ``XP[i, a] = P_a^T e_i`` [N, n, m].

    ``p^2 = ||XP[i, a(j)] - XP[j, a(j)]||^2``, ``o^2 = max(||e_i - e_j||^2 - p^2, 0)`` with
    ``||e_i - e_j||^2 = sq_i + sq_j - 2 gram_ij``; ``s'`` and ``s`` as in the module
    :mod:`core.discovery.similarity`; diagonal 1.
    """
    N, _, m = XP.shape
    s1 = np.empty((N, N))
    for j in range(N):
        aj = assign[j]
        for i in range(N):
            p2 = 0.0
            for k in range(m):
                v = XP[i, aj, k] - XP[j, aj, k]
                p2 += v * v
            o2 = sq[i] + sq[j] - 2.0 * gram[i, j] - p2
            if o2 < 0.0:
                o2 = 0.0
            s1[i, j] = _inv_pow(1.0 + o2, n_alpha, two_alpha) \
                * _inv_pow(1.0 + np.sqrt(p2), n_beta, two_beta)
    out = np.empty((N, N))
    for i in range(N):
        for j in range(N):
            out[i, j] = 0.5 * (s1[i, j] + s1[j, i])
        out[i, i] = 1.0
    return out
