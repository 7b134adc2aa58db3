"""core.data.projection: PCA exactness, the disk cache, the neighbour map, seeded UMAP."""

from __future__ import annotations

import numpy as np
import pytest

from core.data.projection import NeighbourMap, ProjectionParams, compute_projection, load_or_compute


def _data(n: int = 300, d: int = 10, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return rng.normal(size=(n, d)).astype(np.float32) * np.linspace(3, 0.1, d).astype(np.float32)


def test_pca_is_centred_scaled_and_transform_is_exact() -> None:
    X = _data()
    p = compute_projection(X, ProjectionParams(method="pca"))
    assert p.coords.shape == (300, 3)
    np.testing.assert_allclose(p.coords.mean(0), 0, atol=1e-5)
    assert np.sqrt((p.coords ** 2).sum(1).mean()) == pytest.approx(1.0, rel=1e-4)
    np.testing.assert_allclose(p.transform(X[:7]), p.coords[:7], atol=1e-5)
    # linear(): the image of a vector is the difference of the images of its ends
    v = X[1] - X[0]
    np.testing.assert_allclose(p.linear(X[0], v[None])[0], p.coords[1] - p.coords[0], atol=1e-5)


def test_cache_roundtrip_and_key(tmp_path) -> None:
    X = _data()
    a = load_or_compute(X, ProjectionParams(method="pca"), "z", tmp_path)
    assert not a.cached and len(list(tmp_path.glob("projection-*.npz"))) == 1
    b = load_or_compute(X, ProjectionParams(method="pca"), "z", tmp_path)
    assert b.cached
    np.testing.assert_array_equal(a.coords, b.coords)
    np.testing.assert_allclose(b.transform(X[:3]), a.coords[:3], atol=1e-5)
    # a different space name, seed or data gives a different file
    load_or_compute(X, ProjectionParams(method="pca"), "embedding", tmp_path)
    load_or_compute(X + 1, ProjectionParams(method="pca"), "z", tmp_path)
    assert len(list(tmp_path.glob("projection-*.npz"))) == 3
    assert ProjectionParams(method="umap", seed=1).key(X, "z") != ProjectionParams(method="umap").key(X, "z")


def test_neighbour_map_reproduces_training_rows_and_local_linearity() -> None:
    X = _data(400, 5)
    C = X[:, :3] * 0.5 + 0.1  # an exactly linear "projection"
    m = NeighbourMap(X, C, k=15, ridge=1e-6)
    np.testing.assert_allclose(m.points(X[:5]), C[:5], atol=1e-3)
    v = np.eye(5, dtype=np.float32)[:2]
    np.testing.assert_allclose(m.linear(X[0], v), v[:, :3] * 0.5, atol=1e-2)


@pytest.mark.slow
def test_umap_is_seeded_and_cached(tmp_path) -> None:
    X = _data(200, 8)
    prm = ProjectionParams(method="umap", n_neighbors=10, seed=3)
    a = load_or_compute(X, prm, "z", tmp_path)
    b = compute_projection(X, prm)
    np.testing.assert_allclose(a.coords, b.coords, atol=1e-4)
    c = load_or_compute(X, prm, "z", tmp_path)
    assert c.cached
    # transform of training rows lands close to their own coordinates (local linear map)
    err = np.linalg.norm(c.transform(X[:20]) - c.coords[:20], axis=1)
    assert np.median(err) < 0.25
