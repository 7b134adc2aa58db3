"""The PPA estimator: quality on a known answer, persistence, determinism, validation."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest
import torch

from core.discovery import PPA, DiscoveryConfig
from tests.discovery.synthetic import manifold_classes

FAST = {"epochs": 2, "batch_size": 64, "n_anchors": 4, "k": 8}


@pytest.fixture(scope="module")
def small():
    Z, y, _ = manifold_classes(40, 3, dim=16, seed=1)
    return Z, y


@pytest.mark.slow
def test_prototypes_on_class_manifolds_and_losses_fall() -> None:
    Z, y, dist = manifold_classes(200, 3, dim=64, seed=0)
    p = PPA(epochs=15, seed=0).fit(Z, y, progress=False)
    h = p.history_
    assert [r["epoch"] for r in h] == list(range(1, 16))
    assert h[-1]["loss_manifold"] < 0.85 * h[0]["loss_manifold"]
    assert h[-1]["loss_pa"] < h[0]["loss_pa"]
    emb = p.transform(Z)
    q = p.proxies_m_ / np.linalg.norm(p.proxies_m_, axis=1, keepdims=True)
    nearest_proxy = np.argmin(((emb[:, None] - q[None]) ** 2).sum(-1), axis=1)
    assert (p.proxy_labels_[nearest_proxy] == y).mean() > 0.95  # proxies are discriminative
    assert p.prototypes_.shape == (3,) and p.prototype_labels_.tolist() == [0, 1, 2]
    for c, idx in enumerate(p.prototypes_):
        assert y[idx] == c
        own = dist(Z[idx:idx + 1], c)[0]
        assert own < 0.2  # on its manifold (noise is 0.01 per coordinate, ~0.08 in norm)
        assert all(dist(Z[idx:idx + 1], o)[0] > 10 * own for o in range(3) if o != c)
        # grounding: the nearest sample of its class to the normalised theta_m
        d_own = np.linalg.norm(emb[y == c] - q[c], axis=1)
        assert np.linalg.norm(emb[idx] - q[c]) == pytest.approx(d_own.min(), abs=1e-6)


def test_fit_attributes_and_shapes(small) -> None:
    Z, y = small
    p = PPA(prototypes_per_class=2, **FAST).fit(Z, y, progress=False)
    assert p.proxies_q_.shape == p.proxies_m_.shape == (6, 50)
    assert p.proxy_labels_.tolist() == [0, 0, 1, 1, 2, 2]
    assert p.prototypes_.dtype == np.int64 and p.prototypes_.shape == (6,)
    assert np.all(y[p.prototypes_] == p.prototype_labels_)
    assert set(p.history_[0]) == {"epoch", "loss_pa", "loss_manifold", "loss_total", "seconds"}
    assert p.history_[0]["loss_total"] == pytest.approx(
        p.history_[0]["loss_pa"] + p.history_[0]["loss_manifold"], rel=1e-6)
    e = p.transform(Z)
    assert e.shape == (len(Z), 50) and e.dtype == np.float32
    np.testing.assert_allclose(np.linalg.norm(e, axis=1), 1.0, atol=1e-5)
    assert not np.allclose(p.proxies_q_, p.proxies_m_)  # theta_q trained, theta_m lags


def test_dataset_like_input_and_missing_class(small) -> None:
    Z, y = small
    ds = SimpleNamespace(latents=Z, labels=y, n_classes=5)  # classes 3 and 4 never occur
    with pytest.warns(UserWarning, match=r"classes \[3, 4\] have no samples"):
        p = PPA(**FAST).fit(ds, progress=False)
    assert p.missing_classes_ == [3, 4]
    assert p.prototypes_[3] == -1 and p.prototypes_[4] == -1
    assert np.all(p.prototypes_[:3] >= 0)


def test_save_load_round_trip(small, tmp_path) -> None:
    Z, y = small
    p = PPA(seed=3, **FAST).fit(Z, y, progress=False)
    p.save(tmp_path / "model")
    q = PPA.load(tmp_path / "model")
    assert q.config == p.config
    np.testing.assert_array_equal(q.prototypes_, p.prototypes_)
    np.testing.assert_array_equal(q.proxies_m_, p.proxies_m_)
    np.testing.assert_array_equal(q.proxies_q_, p.proxies_q_)
    np.testing.assert_array_equal(q.transform(Z), p.transform(Z))
    assert q.history_ == p.history_
    assert q.missing_classes_ == p.missing_classes_


def test_same_seed_same_prototypes(small) -> None:
    Z, y = small
    a = PPA(seed=7, **FAST).fit(Z, y, progress=False)
    b = PPA(seed=7, **FAST).fit(Z, y, progress=False)
    c = PPA(seed=8, **FAST).fit(Z, y, progress=False)
    np.testing.assert_array_equal(a.prototypes_, b.prototypes_)
    np.testing.assert_array_equal(a.proxies_m_, b.proxies_m_)
    assert [r["loss_total"] for r in a.history_] == [r["loss_total"] for r in b.history_]
    assert not np.array_equal(a.proxies_m_, c.proxies_m_)


def test_patch_summary(small) -> None:
    Z, y = small
    p = PPA(**FAST).fit(Z, y, progress=False)
    s = p.patch_summary(Z, n_anchors=10, seed=1)
    assert s["anchor_idx"].shape == (10,)
    assert s["members"].shape == (10, 3 + 8)
    assert s["centers"].shape == (10, 50) and s["bases"].shape == (10, 50, 3)
    assert np.all(s["members"][:, 0] == s["anchor_idx"])  # anchor first
    np.testing.assert_array_equal(s["anchor_idx"], p.patch_summary(Z, 10, seed=1)["anchor_idx"])
    emb = p.transform(Z)
    for a in range(10):
        mem = s["members"][a][s["members"][a] >= 0]
        np.testing.assert_allclose(s["centers"][a], emb[mem].mean(0), atol=1e-5)


def test_overrides_and_params() -> None:
    p = PPA(DiscoveryConfig(epochs=5), seed=2)
    assert p.config.epochs == 5 and p.config.seed == 2
    assert p.get_params()["seed"] == 2
    assert p.set_params(m=2).config.m == 2
    assert "m=2" in repr(p)
    with pytest.raises(ValueError, match=r"unknown hyper-parameter\(s\) \['epoch'\]"):
        PPA(epoch=3)


def test_clone_gives_an_unfitted_copy() -> None:
    """scikit-learn's ``clone``: ``PPA(**get_params())`` with the same parameters, nothing fitted."""
    from sklearn.base import clone

    p = PPA(epochs=2, seed=3)
    p.fit(np.random.default_rng(0).normal(size=(20, 3)), np.arange(20) % 2, progress=False)
    copy = clone(p)
    assert copy.get_params() == p.get_params() and not hasattr(copy, "net_")


def test_transform_before_fit() -> None:
    with pytest.raises(RuntimeError, match="not fitted"):
        PPA().transform(np.zeros((2, 3)))


# -- validation: one test per invalid argument, each asserting the message ---------------------
Z0 = np.random.default_rng(0).normal(size=(20, 4)).astype(np.float32)
Y0 = np.arange(20) % 2


@pytest.mark.parametrize("name,value,message", [
    ("m", 0, "m must be an integer >= 1, got 0"),
    ("m", 2.5, "m must be an integer >= 1, got 2.5"),
    ("k", -1, "k must be an integer >= 0, got -1"),
    ("n_anchors", 0, "n_anchors must be an integer >= 1, got 0"),
    ("epochs", 0, "epochs must be an integer >= 1, got 0"),
    ("batch_size", 1, "batch_size must be an integer >= 2, got 1"),
    ("embed_dim", 0, "embed_dim must be an integer >= 1, got 0"),
    ("prototypes_per_class", 0, "prototypes_per_class must be an integer >= 1, got 0"),
    ("T", 0.0, r"T must be a number in \(0, 1\], got 0.0"),
    ("T", 1.5, r"T must be a number in \(0, 1\], got 1.5"),
    ("delta", -2.0, "delta must be a number > 0, got -2.0"),
    ("n_alpha", -1.0, "n_alpha must be a number >= 0, got -1.0"),
    ("n_beta", float("nan"), "n_beta must be a number >= 0, got nan"),
    ("alpha", 0.0, "alpha must be a number > 0, got 0.0"),
    ("eps", -0.1, "eps must be a number >= 0, got -0.1"),
    ("gamma", 1.1, r"gamma must be a number in \[0, 1\], got 1.1"),
    ("lr", 0.0, "lr must be a number > 0, got 0.0"),
    ("lr_decay", 0.0, r"lr_decay must be a number in \(0, 1\], got 0.0"),
    ("seed", "a", "seed must be an integer, got 'a'"),
    ("device", "gpu0", "device must be 'auto', 'cpu' or 'cuda\\[:i\\]', got 'gpu0'"),
    pytest.param("device", "cuda", "CUDA is not available", marks=pytest.mark.skipif(
        torch.cuda.is_available(), reason="CUDA present")),
])
def test_invalid_hyper_parameter(name: str, value, message: str) -> None:
    with pytest.raises(ValueError, match=message):
        PPA(**{name: value}).fit(Z0, Y0, progress=False)


@pytest.mark.parametrize("X,y,n_classes,message", [
    (Z0[0], Y0, None, r"X must be 2-D \[n, d\], got shape \(4,\)"),
    (Z0[:1], Y0[:1], None, r"X must have at least 2 rows and 1 column, got shape \(1, 4\)"),
    (np.full((20, 4), np.nan), Y0, None, "X must be finite, got 80 NaN/inf values"),
    (np.array([["a"]] * 20), Y0, None, "X must be a float array"),
    (Z0, None, None, r"y must be given \(int labels \[n\]\) when X is an array, got None"),
    (Z0, Y0[:5], None, r"y must have shape \(20,\) to match X, got \(5,\)"),
    (Z0, Y0 + 0.5, None, "y must hold integer class labels, got dtype float64"),
    (Z0, Y0 - 1, None, "y must be >= 0, got minimum -1"),
    (Z0, Y0, 0, "n_classes must be a positive integer, got 0"),
    (Z0, Y0 * 3, 2, "y must be < n_classes=2, got maximum 3"),
])
def test_invalid_fit_input(X, y, n_classes, message: str) -> None:
    with pytest.raises(ValueError, match=message):
        PPA(epochs=1).fit(X, y, n_classes=n_classes, progress=False)


def test_dataset_with_y_is_refused() -> None:
    ds = SimpleNamespace(latents=Z0, labels=Y0, n_classes=2)
    with pytest.raises(ValueError, match="y must be None when X is a dataset"):
        PPA(epochs=1).fit(ds, Y0, progress=False)


def test_transform_wrong_width(small) -> None:
    Z, y = small
    p = PPA(**FAST).fit(Z, y, progress=False)
    with pytest.raises(ValueError, match=r"X must have shape \[n, 16\], got \(3, 5\)"):
        p.transform(np.zeros((3, 5)))


def _naive_grounding(emb, labels, proxies, proxy_labels):
    """Straight from the docstring: repeatedly match the closest free (proxy, sample) pair."""
    out = [-1] * len(proxies)
    for c in sorted(set(proxy_labels.tolist())):
        free_p = [p for p in range(len(proxies)) if proxy_labels[p] == c]
        free_s = [i for i in range(len(emb)) if labels[i] == c]
        if not free_s:
            continue
        q = {p: proxies[p] / np.linalg.norm(proxies[p]) for p in free_p}
        if len(free_s) < len(free_p):
            for p in free_p:
                out[p] = min(free_s, key=lambda i: float(np.sum((emb[i] - q[p]) ** 2)))
            continue
        while free_p:
            best = None
            for p in free_p:
                for i in free_s:
                    d = float(np.sum((emb[i] - q[p]) ** 2))
                    if best is None or d < best[0]:
                        best = (d, p, i)
            _, p, i = best
            out[p] = i
            free_p.remove(p)
            free_s.remove(i)
    return np.array(out, dtype=np.int64)


@pytest.mark.parametrize("case", ["random", "shared_nearest", "few_samples", "empty_class",
                                  "duplicate_samples"])
def test_grounding_matches_naive_and_gives_distinct_prototypes(case) -> None:
    from core.discovery import ground_proxies

    rng = np.random.default_rng(3)
    emb = rng.normal(size=(40, 5))
    emb /= np.linalg.norm(emb, axis=1, keepdims=True)
    labels = rng.integers(0, 3, size=40)
    proxy_labels = np.repeat(np.arange(3), 4)  # K = 4 per class
    proxies = rng.normal(size=(12, 5))
    if case == "shared_nearest":  # all of a class's proxies point at the same sample
        i0 = int(np.flatnonzero(labels == 1)[0])
        proxies[4:8] = emb[i0] + 1e-3 * rng.normal(size=(4, 5))
    elif case == "few_samples":  # class 2 has 2 samples for 4 proxies
        labels[labels == 2] = 0
        labels[[5, 9]] = 2
    elif case == "empty_class":
        labels[labels == 2] = 1
    elif case == "duplicate_samples":  # identical embeddings: ties broken by index
        emb[10:20] = emb[10]
    got = ground_proxies(emb, labels, proxies, proxy_labels)
    np.testing.assert_array_equal(got, _naive_grounding(emb, labels, proxies, proxy_labels))
    for c in range(3):
        mine = got[proxy_labels == c]
        n_c = int(np.sum(labels == c))
        if n_c == 0:
            assert (mine == -1).all()
        elif n_c >= 4:
            assert len(set(mine.tolist())) == 4  # distinct prototypes
            assert (labels[mine] == c).all()
    if case == "shared_nearest":
        assert i0 in got[4:8]


def test_grounding_with_one_proxy_per_class_is_the_nearest_sample() -> None:
    from core.discovery import ground_proxies

    rng = np.random.default_rng(0)
    emb = rng.normal(size=(30, 4))
    labels = rng.integers(0, 3, size=30)
    proxies = rng.normal(size=(3, 4))
    got = ground_proxies(emb, labels, proxies, np.arange(3))
    q = proxies / np.linalg.norm(proxies, axis=1, keepdims=True)
    for c in range(3):
        idx = np.flatnonzero(labels == c)
        assert got[c] == idx[np.argmin(((emb[idx] - q[c]) ** 2).sum(1))]
