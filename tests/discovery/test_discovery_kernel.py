"""The vectorised patch and similarity kernel agrees with the naive loop twin."""

from __future__ import annotations

import zlib

import numpy as np
import pytest
import torch

from core.discovery.patches import build_patches
from core.discovery.similarity import assign_patches, manifold_similarity
from tests.discovery.naive import naive_patches, naive_similarity
from tests.discovery.synthetic import unit


def _batch(kind: str, N: int, n_classes: int, rng: np.random.Generator) -> np.ndarray:
    d = 50
    if kind == "random":
        return unit(rng.normal(size=(N, d)))
    if kind == "clustered":  # one tight low-dimensional blob per class
        c = rng.integers(0, n_classes, N)
        centres = unit(rng.normal(size=(n_classes, d)))
        frames = rng.normal(size=(n_classes, 3, d))
        coef = rng.normal(size=(N, 3)) * 0.05
        x = centres[c] + np.einsum("nk,nkd->nd", coef, frames[c]) + 1e-4 * rng.normal(size=(N, d))
        return unit(x)
    if kind == "lowdim":
        return unit(rng.normal(size=(N, 4)) @ rng.normal(size=(4, d))
                    + 1e-3 * rng.normal(size=(N, d)))
    if kind == "duplicates":  # a few distinct points, each repeated many times
        base = unit(rng.normal(size=(max(2, n_classes), d)))
        return base[rng.integers(0, len(base), N)]
    if kind == "curve":
        t = rng.uniform(0, 3, N)
        x = np.zeros((N, d))
        x[:, 0], x[:, 1], x[:, 2] = np.cos(t), np.sin(t), 0.1 * t ** 2
        return x + 1e-6 * rng.normal(size=(N, d))
    raise ValueError(kind)


CASES = [(kind, N, C) for kind in ("random", "clustered", "lowdim", "duplicates", "curve")
         for N, C in ((48, 2), (64, 17))] + [("random", 12, 2), ("lowdim", 15, 17),
                                             ("duplicates", 9, 2), ("clustered", 128, 4)]


@pytest.mark.parametrize("kind,N,n_classes", CASES)
def test_kernel_matches_naive_twin(kind: str, N: int, n_classes: int) -> None:
    rng = np.random.default_rng(zlib.crc32(f"{kind}-{N}-{n_classes}".encode()))
    E = _batch(kind, N, n_classes, rng)
    n = min(16, N)
    anchors = rng.choice(N, n, replace=False)
    ref = naive_patches(E, anchors, m=3, n_candidates=20, T=0.9)
    P = build_patches(torch.from_numpy(E), torch.from_numpy(anchors), m=3, n_candidates=20,
                      threshold=0.9)
    for a in range(n):
        got = P.members[a][P.members[a] >= 0].tolist()
        assert got == ref[a][0], f"patch {a}: {got} != {ref[a][0]}"
        np.testing.assert_allclose(P.centers[a].numpy(), ref[a][1], atol=1e-10)
        proj = P.bases[a].numpy() @ P.bases[a].numpy().T
        proj_ref = ref[a][2] @ ref[a][2].T
        np.testing.assert_allclose(proj, proj_ref, atol=1e-6)
    s = manifold_similarity(torch.from_numpy(E), P, 4.0, 0.5).numpy()
    s_ref = naive_similarity(E, anchors, ref, 4.0, 0.5)
    np.testing.assert_allclose(s, s_ref, atol=1e-6, rtol=0)


def test_kernel_other_hyper_parameters() -> None:
    rng = np.random.default_rng(3)
    E = _batch("lowdim", 40, 2, rng)
    anchors = rng.choice(40, 8, replace=False)
    for m, k, T in ((1, 5, 0.8), (2, 30, 0.95), (5, 10, 0.99)):
        ref = naive_patches(E, anchors, m=m, n_candidates=k, T=T)
        P = build_patches(torch.from_numpy(E), torch.from_numpy(anchors), m=m, n_candidates=k,
                          threshold=T)
        for a in range(8):
            assert P.members[a][P.members[a] >= 0].tolist() == ref[a][0]
        s = manifold_similarity(torch.from_numpy(E), P, 2.0, 1.0).numpy()
        np.testing.assert_allclose(s, naive_similarity(E, anchors, ref, 2.0, 1.0), atol=1e-6)


def test_patch_growth_is_selective() -> None:
    """On data that is 3-D plus an outlier cloud, patches take the plane and skip the cloud."""
    rng = np.random.default_rng(0)
    plane = np.zeros((30, 10))
    plane[:, :3] = rng.uniform(-1, 1, (30, 3))
    cloud = rng.normal(size=(10, 10)) * 0.5
    E = np.concatenate([plane, cloud])
    P = build_patches(torch.from_numpy(E), torch.tensor([0]), m=3, n_candidates=39, threshold=0.9)
    mem = set(P.members[0][P.members[0] >= 0].tolist())
    assert set(range(30)) <= mem
    assert len(mem & set(range(30, 40))) <= 1  # at most the first cloud point (exact PCA step)


def test_identical_points_form_one_patch_with_zero_basis() -> None:
    E = np.tile(unit(np.ones((1, 8))), (10, 1))
    P = build_patches(torch.from_numpy(E), torch.tensor([0, 5]), m=3, n_candidates=20,
                      threshold=0.9)
    assert P.counts.tolist() == [10, 10]
    assert torch.all(P.bases == 0)
    s = manifold_similarity(torch.from_numpy(E), P)
    assert torch.allclose(s, torch.ones(10, 10, dtype=s.dtype))


def test_similarity_properties() -> None:
    rng = np.random.default_rng(1)
    E = torch.from_numpy(_batch("clustered", 60, 3, rng))
    P = build_patches(E, torch.arange(0, 60, 6))
    s = manifold_similarity(E, P)
    assert torch.equal(s, s.T)
    assert torch.all(torch.diagonal(s) == 1)
    assert torch.all((s > 0) & (s <= 1))


def test_assignment_prefers_containing_patch() -> None:
    """p is in A's patch but nearer to anchor B (whose patch lacks it): p uses A's patch;
    q is in no patch: it uses the nearest anchor's (B)."""
    E = torch.tensor([[0.0, 0.0], [1.0, 0.0], [1.6, 0.0], [2.2, 0.0],  # A, a1, p, q
                      [3.0, 0.0], [3.0, 0.5], [3.0, -0.5]], dtype=torch.float64)  # B, b1, b2
    P = build_patches(E, torch.tensor([0, 4]), m=3, n_candidates=0, threshold=0.9)  # no growth
    assert [sorted(r) for r in P.members.tolist()] == [[0, 1, 2], [4, 5, 6]]
    assert assign_patches(E, P).tolist() == [0, 0, 0, 1, 1, 1, 1]


def test_large_point_set_uses_topk_path() -> None:
    rng = np.random.default_rng(2)
    E = _batch("lowdim", 9000, 2, rng)
    anchors = np.array([0, 17, 4000])
    ref = naive_patches(E[:9000], anchors, m=3, n_candidates=20, T=0.9)
    P = build_patches(torch.from_numpy(E), torch.from_numpy(anchors))
    for a in range(3):
        assert P.members[a][P.members[a] >= 0].tolist() == ref[a][0]


def _flat_with_outlier(h: float, rng: np.random.Generator) -> np.ndarray:
    """30 points in a 3-D ball of radius 0.5 on a 3-flat around the anchor (row 0), then one
    point at height h off the flat, just outside the ball (rank 30): its test runs on a fresh
    frame, with the residual carried mostly by that single member."""
    d = 6
    near = np.zeros((30, d))
    v = rng.normal(size=(29, 3))
    near[1:, :3] = v / np.linalg.norm(v, axis=1, keepdims=True) * rng.uniform(0.1, 0.5, (29, 1))
    out = np.zeros((1, d))
    out[0, :3] = [0.52, 0.0, 0.0]
    out[0, 3] = h
    return np.concatenate([near, out])


@pytest.mark.parametrize("h", np.linspace(0.03, 0.09, 25).round(4).tolist())
def test_outlier_near_threshold_matches_naive(h: float) -> None:
    """Near the quality threshold a single member carries the residual: only the exact
    per-member test (not a total-residual bound) decides these the same way as the twin."""
    rng = np.random.default_rng(5)
    E = _flat_with_outlier(h, rng)
    ref = naive_patches(E, [0], m=3, n_candidates=30, T=0.9)
    P = build_patches(torch.from_numpy(E), torch.tensor([0]), m=3, n_candidates=30, threshold=0.9)
    assert P.members[0][P.members[0] >= 0].tolist() == ref[0][0]


def test_outlier_grid_crosses_the_threshold() -> None:
    """The grid above brackets the decision: small h accepted, large h rejected."""
    got = [30 in naive_patches(_flat_with_outlier(h, np.random.default_rng(5)), [0], 3, 30,
                               0.9)[0][0] for h in (0.03, 0.09)]
    assert got == [True, False]


def test_frame_bound_is_an_upper_bound_on_the_pca_residual() -> None:
    """Ky Fan: for any orthonormal m-frame, trace - ||Y B||^2 >= min over m-subspaces."""
    rng = np.random.default_rng(7)
    for _ in range(50):
        Y = rng.normal(size=(12, 6)) * rng.uniform(0.1, 2.0, 6)
        Y -= Y.mean(0)
        sv = np.linalg.svd(Y, compute_uv=False)
        total = float(np.sum(sv[3:] ** 2))
        B, _ = np.linalg.qr(rng.normal(size=(6, 3)))
        assert np.sum(Y * Y) - np.sum((Y @ B) ** 2) >= total - 1e-12
        V = np.linalg.svd(Y)[2][:3].T  # the PCA frame attains it
        assert np.sum(Y * Y) - np.sum((Y @ V) ** 2) == pytest.approx(total, abs=1e-10)


@pytest.mark.parametrize("size", [5, 6, 9])
def test_decision_shortcuts_match_naive_quality(size: int) -> None:
    """Cholesky and eigenvalue shortcuts decide exactly like the twin's per-member test, on
    many sets straddling the threshold, some with the residual on a single member."""
    from tests.discovery.naive import _quality_ok as naive_ok
    from tests.discovery.numpy_twin import _cholesky_then_eigen, _quality_ok

    rng = np.random.default_rng(size)
    b, d, m, T = 600, 6, 3, 0.9
    X = np.zeros((b, size, d))
    X[:, :, :3] = rng.normal(size=(b, size, 3))
    spread = rng.exponential(size=(b, size, 1)) ** 3  # heavy tails: one member may dominate
    X[:, :, 3:] = rng.normal(size=(b, size, d - 3)) * spread
    X[:, :, 3:] *= rng.uniform(0.01, 1.5, (b, 1, 1)) / spread.max(1, keepdims=True)
    Y = X - X.mean(1, keepdims=True)
    G = Y @ Y.transpose(0, 2, 1)
    trace = G.diagonal(axis1=1, axis2=2).sum(1)
    sz = np.full(b, size)
    lim = (1 - T) ** 2 * trace / sz
    mask = np.ones((b, size), dtype=bool)
    want = np.array([naive_ok(X[i], m, T) for i in range(b)])
    assert 0.1 < want.mean() < 0.9  # the family straddles the threshold
    np.testing.assert_array_equal(_quality_ok(G, sz, lim, m), want)
    np.testing.assert_array_equal(_cholesky_then_eigen(G, sz, lim, mask, trace, m), want)
