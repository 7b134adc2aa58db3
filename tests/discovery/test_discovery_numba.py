"""The numba patch kernel and its batched numpy twin both agree with the naive loop twin.

Families: the kernel test's synthetic ones (random, clustered, low-dimensional, duplicates,
curve; 2 and 17 classes; fewer points than ``m + k``) and real-like latents: unit embeddings of
LunarLander-v3 policy latents (``ppa collect`` 3000 steps, PPA trained 8 epochs), 256 rows in
``data/lunarlander_embeddings.npz``; on these patches are small with mixed accepts/rejects.
"""

from __future__ import annotations

import zlib
from pathlib import Path

import numpy as np
import pytest
import torch

from core.discovery import _numba_kernels
from core.discovery.patches import build_patches
from core.discovery.similarity import manifold_similarity
from tests.discovery.naive import naive_patches, naive_similarity
from tests.discovery.numpy_twin import build_patches_numpy
from tests.discovery.test_discovery_kernel import CASES, _batch, _flat_with_outlier

#: Patch builders under test: the production (numba) kernel and the vectorised numpy twin.
BUILDERS = {"numba": build_patches, "numpy": build_patches_numpy}
KERNELS = list(BUILDERS)
DATA = Path(__file__).parent / "data" / "lunarlander_embeddings.npz"


def _real_latents() -> np.ndarray:
    return np.load(DATA)["E"].astype(np.float64)


def _check(E: np.ndarray, anchors: np.ndarray, kernel: str, m: int = 3, k: int = 20,
           T: float = 0.9) -> None:
    ref = naive_patches(E, anchors, m=m, n_candidates=k, T=T)
    P = BUILDERS[kernel](torch.from_numpy(E), torch.from_numpy(anchors), m=m, n_candidates=k,
                         threshold=T)
    for a in range(len(anchors)):
        got = P.members[a][P.members[a] >= 0].tolist()
        assert got == ref[a][0], f"patch {a}: {got} != {ref[a][0]}"
        np.testing.assert_allclose(P.centers[a].numpy(), ref[a][1], atol=1e-10)
        np.testing.assert_allclose(P.bases[a].numpy() @ P.bases[a].numpy().T,
                                   ref[a][2] @ ref[a][2].T, atol=1e-6)
    s = manifold_similarity(torch.from_numpy(E), P, 4.0, 0.5).numpy()
    np.testing.assert_allclose(s, naive_similarity(E, anchors, ref, 4.0, 0.5), atol=1e-6, rtol=0)


@pytest.mark.parametrize("kernel", KERNELS)
@pytest.mark.parametrize("kind,N,n_classes", CASES)
def test_kernels_match_naive_twin(kind: str, N: int, n_classes: int, kernel: str) -> None:
    rng = np.random.default_rng(zlib.crc32(f"{kind}-{N}-{n_classes}".encode()))
    E = _batch(kind, N, n_classes, rng)
    _check(E, rng.choice(N, min(16, N), replace=False), kernel)


@pytest.mark.parametrize("kernel", KERNELS)
@pytest.mark.parametrize("seed,n_anchors", [(0, 16), (1, 32), (2, 4)])
def test_kernels_match_naive_on_real_latents(seed: int, n_anchors: int, kernel: str) -> None:
    E_all = _real_latents()
    rng = np.random.default_rng(seed)
    E = E_all[rng.choice(len(E_all), 128, replace=False)]
    _check(E, rng.choice(128, n_anchors, replace=False), kernel)


def test_real_latents_have_mixed_decisions() -> None:
    """The fixture exercises both outcomes: patches grow past m + 1 but far from m + k."""
    E = _real_latents()[:128]
    P = build_patches(torch.from_numpy(E), torch.arange(0, 128, 4))
    c = P.counts.double()
    assert 4 < c.mean() < 15 and c.max() > 4


@pytest.mark.parametrize("m,k,T", [(1, 5, 0.8), (2, 30, 0.95), (5, 10, 0.99), (3, 40, 0.9)])
def test_numba_other_hyper_parameters(m: int, k: int, T: float) -> None:
    rng = np.random.default_rng(3)
    E = _batch("lowdim", 40, 2, rng)
    _check(E, rng.choice(40, 8, replace=False), "numba", m=m, k=k, T=T)
    E = _real_latents()[:64]
    _check(E, rng.choice(64, 8, replace=False), "numba", m=m, k=k, T=T)


@pytest.mark.parametrize("h", np.linspace(0.03, 0.09, 25).round(4).tolist())
def test_numba_outlier_near_threshold_matches_naive(h: float) -> None:
    E = _flat_with_outlier(h, np.random.default_rng(5))
    ref = naive_patches(E, [0], m=3, n_candidates=30, T=0.9)
    P = build_patches(torch.from_numpy(E), torch.tensor([0]), m=3, n_candidates=30,
                      threshold=0.9)
    assert P.members[0][P.members[0] >= 0].tolist() == ref[0][0]


def test_numba_and_numpy_kernels_identical_on_many_batches() -> None:
    """Cheap cross-check without the twin: same members, centres and projectors."""
    E_all = _real_latents()
    rng = np.random.default_rng(11)
    for it in range(40):
        kind = ("real", "random", "clustered", "lowdim", "curve")[it % 5]
        E = E_all[rng.choice(256, 128, replace=False)] if kind == "real" \
            else _batch(kind, 128, 4, rng)
        an = torch.from_numpy(rng.choice(128, 32, replace=False))
        A = build_patches(torch.from_numpy(E), an)
        B = build_patches_numpy(torch.from_numpy(E), an)
        assert torch.equal(A.members, B.members) and torch.equal(A.counts, B.counts)
        torch.testing.assert_close(A.centers, B.centers, atol=1e-12, rtol=0)
        pa = A.bases @ A.bases.transpose(1, 2)
        pb = B.bases @ B.bases.transpose(1, 2)
        torch.testing.assert_close(pa, pb, atol=1e-6, rtol=0)  # as vs the twin


def test_identical_points_zero_bases_both_kernels() -> None:
    E = np.tile(np.full((1, 8), 8 ** -0.5), (10, 1))
    for build in BUILDERS.values():
        P = build(torch.from_numpy(E), torch.tensor([0, 5]))
        assert P.counts.tolist() == [10, 10] and torch.all(P.bases == 0)


def test_without_numba_patches_raise_and_similarity_runs_numpy(
        monkeypatch: pytest.MonkeyPatch) -> None:
    """numba switched off: patch growth refuses (no other production kernel); the manifold
    similarity takes its numpy path, which still matches the twin."""
    rng = np.random.default_rng(4)
    E = _batch("clustered", 48, 2, rng)
    an = rng.choice(48, 8, replace=False)
    ref = naive_patches(E, an)
    P = build_patches(torch.from_numpy(E), torch.from_numpy(an))
    monkeypatch.setattr(_numba_kernels, "AVAILABLE", False)
    with pytest.raises(RuntimeError, match="numba"):
        build_patches(torch.from_numpy(E), torch.from_numpy(an))
    s = manifold_similarity(torch.from_numpy(E), P, 2.3, 0.7).numpy()  # numpy similarity
    np.testing.assert_allclose(s, naive_similarity(E, an, ref, 2.3, 0.7), atol=1e-6, rtol=0)


@pytest.mark.parametrize("numba_on", [True, False])
@pytest.mark.parametrize("n_alpha,n_beta", [(4.0, 0.5), (2.3, 0.7), (0.0, 3.0), (17.0, 0.25)])
def test_similarity_exponents_match_naive(numba_on: bool, n_alpha: float, n_beta: float,
                                          monkeypatch: pytest.MonkeyPatch) -> None:
    """Fused (numba) and numpy similarity, integer and general exponents, vs the twin."""
    E = _real_latents()[64:112]
    an = np.arange(0, 48, 5)
    ref = naive_patches(E, an)
    P = build_patches(torch.from_numpy(E), torch.from_numpy(an))
    monkeypatch.setattr(_numba_kernels, "AVAILABLE", numba_on)  # similarity: fused or numpy
    s = manifold_similarity(torch.from_numpy(E), P, n_alpha, n_beta).numpy()
    np.testing.assert_allclose(s, naive_similarity(E, an, ref, n_alpha, n_beta), atol=1e-6,
                               rtol=0)


@pytest.mark.parametrize("kernel", KERNELS)
@pytest.mark.parametrize("N,m,k", [(1, 3, 20), (2, 3, 20), (3, 3, 20), (4, 3, 0), (5, 1, 0),
                                   (6, 5, 2)])
def test_tiny_sets_match_naive(N: int, m: int, k: int, kernel: str) -> None:
    """Fewer points than m + 1, no candidates, m above the set size: same as the twin."""
    rng = np.random.default_rng(N * 100 + m)
    E = _batch("random", N, 2, rng)
    _check(E, np.arange(N)[: min(N, 3)], kernel, m=m, k=k)


@pytest.mark.parametrize("solver", ["_sym_eigh", "_jacobi_eigh"])
def test_compiled_eigensolvers_match_lapack(solver: str) -> None:
    """tred2/tqli and its Jacobi fallback: eigenvalues, reconstruction and orthonormality to
    ~1e-14 of the scale, on Gram matrices like the kernel's (rank-deficient, tiny tails,
    identical points, n = 1)."""
    from core.discovery import _numba_impl

    fn = getattr(_numba_impl, solver)
    rng = np.random.default_rng(0)
    for trial in range(600):
        s = int(rng.integers(1, 24))
        Y = rng.normal(size=(s, 50)) * rng.uniform(0, 2, 50) ** (6 if trial % 4 == 1 else 1)
        if trial % 4 == 2:
            Y[:, 3:] *= 1e-7
        if trial % 4 == 3:
            Y[1:] = Y[0]
        Y -= Y.mean(0)
        G = Y @ Y.T
        d, z = np.empty(s), np.empty((s, s))
        if solver == "_sym_eigh":
            assert fn(G, s, d, np.empty(s), z)
        else:
            fn(G, s, d, z, np.empty((s, s)))
        ref = np.linalg.eigvalsh(G)
        scale = max(float(np.abs(ref).max()), 1e-300)
        assert np.all(np.diff(d) >= 0)
        assert np.abs(d - ref).max() <= 1e-13 * scale
        assert np.abs(z @ np.diag(d) @ z.T - G).max() <= 1e-13 * scale
        assert np.abs(z.T @ z - np.eye(s)).max() <= 1e-13
