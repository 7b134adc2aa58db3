"""core.pwnet.scoring against naive twins written from its docstring, and the torch module."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from core.pwnet.scoring import gather, latent_similarities, row_map, saved_rows


def naive_similarities(z, zp):
    out = []
    for p in zp:
        d = sum((float(np.float32(a)) - float(np.float32(b))) ** 2 for a, b in zip(z, p))
        out.append(math.log((d + 1.0) / (d + 1e-5)))
    return np.array(out)


def naive_row_map(net_rows, rows):
    out = []
    for r in rows:
        hit = -1
        for j, n in enumerate(net_rows):
            if int(n) == int(r):
                hit = j
                break
        out.append(hit)
    return np.array(out, dtype=np.int64)


def naive_gather(values, mapping):
    values = np.asarray(values, np.float64)
    out = np.full((len(mapping),) + values.shape[1:], np.nan)
    for j, m in enumerate(mapping):
        if m >= 0:
            out[j] = values[m]
    return out


@pytest.mark.parametrize("case", ["random", "identical", "one_prototype", "far"])
def test_latent_similarities_match_the_formula(case):
    rng = np.random.default_rng(0)
    zp = rng.normal(size=(6, 5)).astype(np.float32)
    z = rng.normal(size=5).astype(np.float32)
    if case == "identical":
        z = zp[2].copy()
    elif case == "one_prototype":
        zp = zp[:1]
    elif case == "far":
        z = z + 1e3
    got = latent_similarities(z, zp)
    assert got.shape == (len(zp),)
    np.testing.assert_allclose(got, naive_similarities(z, zp), rtol=1e-5, atol=1e-5)
    if case == "identical":
        assert int(np.argmax(got)) == 2 and got[2] == pytest.approx(math.log(1 / 1e-5), rel=1e-6)


def test_latent_similarities_are_the_modules_identity_projection():
    from core.pwnet.primitives import pwnet_similarity

    rng = np.random.default_rng(1)
    zp = rng.normal(size=(4, 8)).astype(np.float32)
    z = rng.normal(size=8).astype(np.float32)
    d = ((torch.from_numpy(z)[None] - torch.from_numpy(zp)) ** 2).sum(-1)
    np.testing.assert_allclose(latent_similarities(z, zp), pwnet_similarity(d).numpy(), rtol=1e-5)  # torch: float32


@pytest.mark.parametrize("net_rows,rows", [
    ([5, 9, 2], [2, 5, 9]),          # a permutation
    ([5, 9, 2], [7, 9, 1]),          # some missing
    ([5, 9, 2], [1, 3]),             # none present
    ([4, 4, 8], [4, 8]),             # a repeated net row maps to its first position
    ([], [1, 2]),                    # a net without prototypes
    ([3, 1], []),                    # nothing asked
])
def test_row_map_matches_a_naive_search(net_rows, rows):
    got = row_map(np.asarray(net_rows, np.int64), np.asarray(rows, np.int64))
    assert got.dtype == np.int64
    np.testing.assert_array_equal(got, naive_row_map(net_rows, rows))


@pytest.mark.parametrize("shape", [(5,), (5, 3)])
@pytest.mark.parametrize("mapping", [[0, 1, 2, 3, 4], [4, -1, 0], [-1, -1], [2, 2, 2]])
def test_gather_matches_a_naive_loop(shape, mapping):
    values = np.random.default_rng(2).normal(size=shape)
    m = np.asarray(mapping, np.int64)
    got = gather(values, m)
    np.testing.assert_array_equal(np.isnan(got), np.isnan(naive_gather(values, m)))
    np.testing.assert_allclose(np.nan_to_num(got), np.nan_to_num(naive_gather(values, m)))


class _Net:
    def __init__(self, n, meta):
        self.prototypes_ = np.zeros((n, 2))
        self.meta_ = meta


def test_saved_rows_reads_the_records_then_the_indices_then_the_file(tmp_path):
    recs = [{"index": 7, "class": 0}, {"index": 3, "class": 1}]
    np.testing.assert_array_equal(saved_rows(_Net(2, {"prototypes": recs}), tmp_path), [7, 3])
    np.testing.assert_array_equal(saved_rows(_Net(2, {"indices": [4, 1]}), tmp_path), [4, 1])
    assert saved_rows(_Net(3, {"indices": [4, 1]}), tmp_path) is None  # not one row per prototype
    assert saved_rows(_Net(2, {}), tmp_path) is None  # nothing recorded, no file
