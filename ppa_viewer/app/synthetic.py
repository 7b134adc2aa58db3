"""Synthetic runs and discovery artifacts in the real on-disk formats (tests, benchmark, demos).

``write_synthetic_dataset`` writes a ``core.data.dataset`` directory with clustered latents and
one distinct frame per class; ``write_standin_discovery`` writes ``RUN/discovery/*`` for any
dataset from simple stand-ins (a random ReLU embedding, class means as proxies, nearest-
neighbour patches with local PCA bases) so the viewer can be exercised before real
discovery output exists. Neither is the paper's method.
"""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np

from core.data.dataset import encode_jpeg, load_dataset, write_dataset
from core.discovery.arrays import ProxyArrays, save_patches

CLASS_RGB = [(31, 119, 180), (255, 127, 14), (44, 160, 44), (214, 39, 40)]


def class_frame(c: int, i: int | None = None, size: int = 96) -> np.ndarray:
    img = np.full((size, size, 3), CLASS_RGB[c % len(CLASS_RGB)], dtype=np.uint8)
    cv2.rectangle(img, (8, 8), (size - 9, size - 9), (255, 255, 255), 3)
    if i is not None:
        cv2.putText(img, str(i), (12, size // 2 + 8), cv2.FONT_HERSHEY_SIMPLEX, 0.8, (0, 0, 0), 2)
    return img


def write_synthetic_dataset(out: Path, n: int = 600, d: int = 16, n_classes: int = 2, seed: int = 0,
                            episode_len: int = 100, numbered_frames: bool = True,
                            box_dim: int = 0) -> Path:
    """A dataset with two clusters per class in latent space.

    Discrete actions by default; ``box_dim > 0`` gives continuous actions in ``[-1, 1]^box_dim``
    (``2 * box_dim`` classes, discretised as in ``core.data.discretize``).
    """
    if box_dim:
        return _write_box(out, n, d, box_dim, seed, episode_len)
    rng = np.random.default_rng(seed)
    centres = rng.normal(0, 3.0, (n_classes * 2, d)).astype(np.float32)
    labels = (np.arange(n) // 7 % n_classes).astype(np.int64)
    sub = rng.integers(0, 2, n)
    latents = centres[labels * 2 + sub] + rng.normal(0, 0.5, (n, d)).astype(np.float32)
    outputs = np.eye(n_classes, dtype=np.float32)[labels] * 2 - 1 + rng.normal(0, 0.1, (n, n_classes)).astype(np.float32)
    episode = (np.arange(n) // episode_len).astype(np.int32)
    step = (np.arange(n) % episode_len).astype(np.int32)
    arrays = {"latents": latents, "outputs": outputs, "actions": labels[:, None].astype(np.float32),
              "labels": labels, "rewards": np.ones(n, np.float32), "dones": step == episode_len - 1,
              "episode": episode, "step": step}
    if numbered_frames:
        jpegs = [encode_jpeg(class_frame(int(labels[i]), i), 96, 80) for i in range(n)]
    else:
        pool = [encode_jpeg(class_frame(c), 96, 80) for c in range(n_classes)]
        jpegs = [pool[int(c)] for c in labels]
    names = [f"action {c}" for c in range(n_classes)]
    counts = np.bincount(labels, minlength=n_classes)
    meta = {"env_id": "Synthetic-v0",
            "policy": {"source": "synthetic", "algo": "none", "wrappers": {}, "normalized_obs": False},
            "seed": seed, "n_envs": 1, "latent_dim": d, "n_outputs": n_classes,
            "action_space": f"Discrete({n_classes})",
            "discretizer": {"kind": "discrete", "n_classes": n_classes, "class_names": names,
                            "control": [], "sign": []},
            "class_counts": [int(c) for c in counts], "missing_classes": [], "frame_size": 96}
    target = Path(out) / "dataset"
    write_dataset(target, arrays, jpegs, meta, overwrite=True)
    return target


def write_standin_discovery(run_dir: Path, dim: int = 50, n_patches: int = 40, patch_k: int = 10,
                            m: int = 3, seed: int = 0, kmeans_set: bool = True) -> Path:
    """Write ``RUN/discovery/`` (and ``RUN/pwnet/kmeans/prototypes.json``) stand-ins."""
    run_dir = Path(run_dir)
    ds = load_dataset(run_dir)
    rng = np.random.default_rng(seed)
    z = ds.latents.astype(np.float64)
    W = rng.normal(0, 1 / np.sqrt(z.shape[1]), (z.shape[1], dim))
    h = (z - z.mean(0)) @ W
    h = (h - h.mean(1, keepdims=True)) / (h.std(1, keepdims=True) + 1e-5)
    h = np.maximum(h, 0)
    emb = (h / np.maximum(np.linalg.norm(h, axis=1, keepdims=True), 1e-12)).astype(np.float32)
    out = run_dir / "discovery"
    out.mkdir(parents=True, exist_ok=True)
    np.save(out / "embedding.npy", emb)
    C = ds.n_classes
    present = [c for c in range(C) if (ds.labels == c).any()]
    theta_q = np.stack([emb[ds.labels == c].mean(0) for c in present]).astype(np.float32)
    theta_m = (theta_q + rng.normal(0, 0.02, theta_q.shape)).astype(np.float32)
    ProxyArrays(theta_q, theta_m, np.array(present, np.int64)).save(out / "proxies.npz")
    protos = []
    for p, c in enumerate(present):
        rows = np.flatnonzero(ds.labels == c)
        q = theta_m[p] / np.linalg.norm(theta_m[p])
        i = int(rows[np.argmin(((emb[rows] - q) ** 2).sum(1))])
        protos.append({"class": int(c), "class_name": ds.class_names[c], "k": 0, "index": i,
                       "episode": int(ds.episode[i]), "step": int(ds.step[i])})
    (out / "prototypes.json").write_text(json.dumps(protos, indent=2))
    A = min(n_patches, len(ds))
    anchors = rng.choice(len(ds), A, replace=False)
    members = -np.ones((A, patch_k + 1), np.int64)
    centers = np.zeros((A, dim), np.float32)
    bases = np.zeros((A, dim, m), np.float32)  # core's layout: columns are the directions
    for a, i in enumerate(anchors):
        nb = np.argsort(((emb - emb[i]) ** 2).sum(1))[: patch_k + 1]
        members[a, : len(nb)] = nb
        X = emb[nb].astype(np.float64)
        centers[a] = X.mean(0)
        _, _, Vt = np.linalg.svd(X - X.mean(0), full_matrices=False)
        bases[a, :, : min(m, len(Vt))] = Vt[:m].T
    save_patches(out / "patches.npz", {"anchor_idx": anchors.astype(np.int64), "members": members,
                                       "centers": centers, "bases": bases})
    if kmeans_set:
        km = []
        for c in present:
            rows = np.flatnonzero(ds.labels == c)
            mu = z[rows].mean(0)
            i = int(rows[np.argmin(((z[rows] - mu) ** 2).sum(1))])
            km.append({"class": int(c), "class_name": ds.class_names[c], "k": 0, "index": i,
                       "episode": int(ds.episode[i]), "step": int(ds.step[i])})
        (run_dir / "pwnet" / "kmeans").mkdir(parents=True, exist_ok=True)
        (run_dir / "pwnet" / "kmeans" / "prototypes.json").write_text(json.dumps(km, indent=2))
    return out


def _write_box(out: Path, n: int, d: int, A: int, seed: int, episode_len: int) -> Path:
    import gymnasium as gym

    from core.data.discretize import Discretizer

    rng = np.random.default_rng(seed)
    disc = Discretizer.for_space(gym.spaces.Box(-1.0, 1.0, (A,), np.float32))
    C = disc.n_classes
    want = (np.arange(n) // 7 % C).astype(np.int64)
    canon = disc.canonical_actions(A)
    actions = np.clip(canon[want] * 0.8 + rng.normal(0, 0.05, (n, A)), -1, 1).astype(np.float32)
    labels = disc.labels(actions)
    centres = rng.normal(0, 3.0, (C, d)).astype(np.float32)
    latents = centres[labels] + rng.normal(0, 0.5, (n, d)).astype(np.float32)
    episode = (np.arange(n) // episode_len).astype(np.int32)
    step = (np.arange(n) % episode_len).astype(np.int32)
    arrays = {"latents": latents, "outputs": actions.copy(), "actions": actions, "labels": labels,
              "rewards": np.ones(n, np.float32), "dones": step == episode_len - 1, "episode": episode,
              "step": step}
    jpegs = [encode_jpeg(class_frame(int(labels[i]), i), 96, 80) for i in range(n)]
    counts = np.bincount(labels, minlength=C)
    meta = {"env_id": "SyntheticBox-v0",
            "policy": {"source": "synthetic", "algo": "none", "wrappers": {}, "normalized_obs": False},
            "seed": seed, "n_envs": 1, "latent_dim": d, "n_outputs": A, "action_space": f"Box(-1, 1, ({A},))",
            "discretizer": {"kind": "box", "n_classes": C, "class_names": list(disc.class_names),
                            "control": list(disc.control), "sign": list(disc.sign)},
            "class_counts": [int(c) for c in counts],
            "missing_classes": [disc.class_names[c] for c in np.flatnonzero(counts == 0)], "frame_size": 96}
    target = Path(out) / "dataset"
    write_dataset(target, arrays, jpegs, meta, overwrite=True)
    return target


def write_pwnet(run_dir: Path, source: str = "ppa", epochs: int = 1, labels: np.ndarray | None = None):
    """Train a real :class:`core.pwnet.PWNet` on the run's ``source`` prototypes (W' fixed,
    one-hot per class) and save it where the viewer loads it (``RUN/pwnet/<source>/``).

    ``labels`` replaces the black box's classes as the training target (a PW-Net taught
    otherwise disagrees with the black box). Returns the trained net.
    """
    from core.pwnet import PWNet, PWNetConfig
    from core.pwnet.model import OutputSpec
    from ppa_viewer.app.data import load_run

    data = load_run(run_dir)
    protos, ds = data.prototype_sets[source], data.ds
    W = np.eye(ds.n_classes, dtype=np.float32)[protos.label]
    net = PWNet(PWNetConfig(epochs=epochs)).fit(ds.latents, ds.labels if labels is None else labels,
                                                ds.latents[protos.index], OutputSpec("discrete", W))
    recs = [{"class": int(c), "index": int(i)} for c, i in zip(protos.label, protos.index, strict=True)]
    net.save(Path(run_dir) / "pwnet" / source, {"prototypes": recs})
    return net
