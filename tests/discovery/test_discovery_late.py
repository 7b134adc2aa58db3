"""Late-epoch batches: the patch kernel and its numpy twin agree with the naive twin where patches are largest.

Fixture ``data/cartpole_late_batches.npz``: two training mini-batches (``E`` [2, 128, 50]
float32 unit embeddings, ``anchors`` [2, 16] int64) recorded at epoch 200 of a default PPA run
on 20,000 CartPole-v1 states (``ppa collect --steps 20000 --seed 0``; ``python -m
benchmarks.discovery --full-run --save-batches``), the two with the largest mean patch size.
Here patches reach the full ``m + k`` members and most candidate tests need the exact
per-member (eigendecomposition) test, unlike the early-epoch LunarLander fixture.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from core.discovery.patches import build_patches
from tests.discovery.numpy_twin import build_patches_numpy
from tests.discovery.test_discovery_numba import BUILDERS, KERNELS, _check

DATA = Path(__file__).parent / "data" / "cartpole_late_batches.npz"


def _late(b: int) -> tuple[np.ndarray, np.ndarray]:
    with np.load(DATA) as z:
        return z["E"][b].astype(np.float64), z["anchors"][b]


def test_late_batches_have_full_patches() -> None:
    """The fixture exercises the late-epoch regime: some patches take all m + k candidates."""
    for b in range(2):
        E, an = _late(b)
        P = build_patches(torch.from_numpy(E), torch.from_numpy(an), m=3, n_candidates=20,
                          threshold=0.9)
        assert int(P.counts.max()) == 23 and float(P.counts.double().mean()) > 12


@pytest.mark.parametrize("kernel", KERNELS)
@pytest.mark.parametrize("b", [0, 1])
def test_late_batches_match_naive(b: int, kernel: str) -> None:
    E, an = _late(b)
    _check(E, an, kernel)


@pytest.mark.parametrize("kernel", KERNELS)
@pytest.mark.parametrize("k,T", [(40, 0.9), (60, 0.85)])
def test_late_batches_larger_patches_match_naive(k: int, T: float, kernel: str) -> None:
    """More candidates (and a looser T): patches of 30-60 members, Gram matrices to 63x63."""
    E, an = _late(0)
    sel = an[::2]
    _check(E, sel, kernel, m=3, k=k, T=T)
    P = BUILDERS[kernel](torch.from_numpy(E), torch.from_numpy(sel), m=3, n_candidates=k,
                         threshold=T)
    assert int(P.counts.max()) > 23


def test_late_batches_kernels_identical() -> None:
    """numba and numpy kernels: same members, centres and projectors on every late anchor."""
    for b in range(2):
        E, an = _late(b)
        A = build_patches(torch.from_numpy(E), torch.from_numpy(an))
        B = build_patches_numpy(torch.from_numpy(E), torch.from_numpy(an))
        assert torch.equal(A.members, B.members) and torch.equal(A.counts, B.counts)
        torch.testing.assert_close(A.centers, B.centers, atol=1e-12, rtol=0)
        torch.testing.assert_close(A.bases @ A.bases.transpose(1, 2),
                                   B.bases @ B.bases.transpose(1, 2), atol=1e-6, rtol=0)
