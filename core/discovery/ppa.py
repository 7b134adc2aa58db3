"""``PPA``: the prototype-discovery estimator (scikit-learn style, like ``umap.UMAP``).

Training, per mini-batch of N latents z with classes y::

    e = h_theta(z) / ||h_theta(z)||                      # [N, D] unit embeddings
    patches = build_patches(e.detach(), anchors)         # n random anchors of the batch
    s = manifold_similarity(e.detach(), patches)         # [N, N] targets, no gradient
    L = L_PA(e, y, theta_q) + L_manifold(e, s)
    Adam(h_theta).step(); Adam(theta_q).step(); theta_m <- gamma theta_m + (1-gamma) theta_q

ExponentialLR(lr_decay) on both optimisers after every epoch. After training, every
normalised ``theta_m`` is grounded to the nearest training sample of its own class in
embedding space (:mod:`~core.discovery.grounding`).
"""

from __future__ import annotations

import json
import math
import time
import warnings
from pathlib import Path
from typing import Any

import numpy as np
import torch
from tqdm.auto import tqdm

from core.csvsafe import csv_text
from core.data.classes import missing_classes
from core.discovery.config import DiscoveryConfig
from core.discovery.embedding import Embedding
from core.discovery.grounding import ground_proxies
from core.discovery.losses import manifold_loss, proxy_anchor_loss
from core.discovery.patches import build_patches
from core.discovery.proxies import Proxies, ProxyArrays
from core.discovery.similarity import manifold_similarity
from core.io import atomic_dir
from core.params import with_fields

FORMAT_VERSION = 1
_HISTORY_KEYS = ("epoch", "loss_pa", "loss_manifold", "loss_total", "seconds")


def resolve_device(device: str) -> torch.device:
    """``"auto"`` -> CUDA when available, else CPU; anything else as ``torch.device``."""
    if device == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    try:
        dev = torch.device(device)
    except (RuntimeError, TypeError) as exc:
        raise ValueError(f"device must be 'auto', 'cpu' or 'cuda[:i]', got {device!r}") from exc
    if dev.type == "cuda" and not torch.cuda.is_available():
        raise ValueError(f"device must be available, got {device!r} but CUDA is not available")
    return dev


def validate_config(cfg: DiscoveryConfig) -> None:
    """Raise ``ValueError`` naming the first hyper-parameter out of its range."""
    def bad(name: str, expected: str) -> ValueError:
        return ValueError(f"{name} must be {expected}, got {getattr(cfg, name)!r}")

    ints = {"m": 1, "k": 0, "n_anchors": 1, "epochs": 1, "batch_size": 2, "embed_dim": 1,
            "prototypes_per_class": 1}
    for name, low in ints.items():
        v = getattr(cfg, name)
        if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < low:
            raise bad(name, f"an integer >= {low}")
    if not isinstance(cfg.seed, (int, np.integer)) or isinstance(cfg.seed, bool):
        raise bad("seed", "an integer")
    checks = [("T", lambda v: 0.0 < v <= 1.0, "a number in (0, 1]"),
              ("delta", lambda v: v > 0, "a number > 0"),
              ("n_alpha", lambda v: v >= 0, "a number >= 0"),
              ("n_beta", lambda v: v >= 0, "a number >= 0"),
              ("alpha", lambda v: v > 0, "a number > 0"),
              ("eps", lambda v: v >= 0, "a number >= 0"),
              ("gamma", lambda v: 0.0 <= v <= 1.0, "a number in [0, 1]"),
              ("lr", lambda v: v > 0, "a number > 0"),
              ("lr_decay", lambda v: 0.0 < v <= 1.0, "a number in (0, 1]")]
    for name, ok, expected in checks:
        v = getattr(cfg, name)
        if isinstance(v, bool) or not isinstance(v, (int, float, np.number)) \
                or not math.isfinite(float(v)) or not ok(float(v)):
            raise bad(name, expected)
    if not isinstance(cfg.device, str):
        raise bad("device", "a string ('auto', 'cpu', 'cuda')")
    resolve_device(cfg.device)


def _as_data(X: Any, y: Any, n_classes: Any) -> tuple[np.ndarray, np.ndarray, int]:
    """Validate fit inputs; return latents float32 [n, d], labels int64 [n], n_classes."""
    if all(hasattr(X, a) for a in ("latents", "labels", "n_classes")):
        if y is not None:
            raise ValueError("y must be None when X is a dataset (it carries .labels), "
                             f"got an object of type {type(y).__name__}")
        if n_classes is None:
            n_classes = X.n_classes
        X, y = X.latents, X.labels
    try:
        Z = np.asarray(X)
    except Exception as exc:
        raise ValueError(f"X must be a float array [n, d] or a dataset, got {type(X).__name__}") \
            from exc
    if Z.dtype == object or not (np.issubdtype(Z.dtype, np.floating)
                                 or np.issubdtype(Z.dtype, np.integer)):
        raise ValueError(f"X must be a float array [n, d], got dtype {Z.dtype}")
    if Z.ndim != 2:
        raise ValueError(f"X must be 2-D [n, d], got shape {Z.shape}")
    if Z.shape[0] < 2 or Z.shape[1] < 1:
        raise ValueError(f"X must have at least 2 rows and 1 column, got shape {Z.shape}")
    if not np.all(np.isfinite(Z)):
        raise ValueError(f"X must be finite, got {int(np.sum(~np.isfinite(Z)))} NaN/inf values")
    if y is None:
        raise ValueError("y must be given (int labels [n]) when X is an array, got None")
    lab = np.asarray(y)
    if lab.ndim != 1 or lab.shape[0] != Z.shape[0]:
        raise ValueError(f"y must have shape ({Z.shape[0]},) to match X, got {lab.shape}")
    if not np.issubdtype(lab.dtype, np.integer):
        if np.issubdtype(lab.dtype, np.floating) and np.all(lab == np.round(lab)):
            lab = lab.astype(np.int64)
        else:
            raise ValueError(f"y must hold integer class labels, got dtype {lab.dtype}")
    if lab.min() < 0:
        raise ValueError(f"y must be >= 0, got minimum {int(lab.min())}")
    if n_classes is None:
        n_classes = int(lab.max()) + 1
    if isinstance(n_classes, bool) or not isinstance(n_classes, (int, np.integer)) \
            or n_classes < 1:
        raise ValueError(f"n_classes must be a positive integer, got {n_classes!r}")
    if lab.max() >= n_classes:
        raise ValueError(f"y must be < n_classes={int(n_classes)}, got maximum {int(lab.max())}")
    return Z.astype(np.float32, copy=False), lab.astype(np.int64, copy=False), int(n_classes)


class PPA:
    """Principal Prototype Analysis on manifold: discover one (or K) prototype(s) per class.

    Parameters
    ----------
    config : DiscoveryConfig, optional
        Hyper-parameters (paper defaults when omitted).
    **overrides
        Fields of :class:`DiscoveryConfig` to change, e.g. ``PPA(epochs=10, seed=1)``.

    Attributes (after ``fit``)
    --------------------------
    net_ : Embedding
        The trained h_theta (on CPU).
    proxies_q_, proxies_m_ : ndarray [C*K, D] float32
        Trained proxies theta_q and their momentum copy theta_m.
    proxy_labels_ : ndarray [C*K] int64
        Class of each proxy.
    prototypes_ : ndarray [C*K] int64
        Row of ``X`` (the array given to :meth:`fit`) of each grounded prototype, -1 for a
        class with no samples. After ``ppa discover`` X is the run's dataset, so these are
        dataset rows (``PPA.load(RUN/discovery).prototypes_`` indexes ``RUN/dataset``).
    prototype_labels_ : ndarray [C*K] int64
    missing_classes_ : list[int]
        Classes without samples (their prototypes are -1).
    history_ : list[dict]
        Per epoch: epoch, loss_pa, loss_manifold, loss_total (means over batches), seconds.
    """

    def __init__(self, config: DiscoveryConfig | None = None, **overrides: Any) -> None:
        self.config = with_fields(config or DiscoveryConfig(), overrides)

    # -- scikit-learn contract -------------------------------------------------------------
    def get_params(self, deep: bool = True) -> dict[str, Any]:
        """The constructor's parameters, the fields of :class:`DiscoveryConfig`, as a dict
        (``PPA(**ppa.get_params())`` is an unfitted copy; ``deep`` is accepted for
        scikit-learn compatibility)."""
        return self.config.to_dict()

    def set_params(self, **params: Any) -> PPA:
        """Change hyper-parameters (``ppa.set_params(epochs=3)``); returns self."""
        self.config = with_fields(self.config, params)
        return self

    def __repr__(self) -> str:
        diff = {k: v for k, v in self.config.to_dict().items()
                if v != getattr(DiscoveryConfig, k)}
        return "PPA(" + ", ".join(f"{k}={v!r}" for k, v in diff.items()) + ")"

    # -- training ----------------------------------------------------------------------------
    def fit(self, X: Any, y: Any = None, n_classes: int | None = None,
            progress: bool = True, rows: Any = None) -> PPA:
        """Train h_theta and the proxies, then ground the proxies to training samples.

        Parameters
        ----------
        X : ndarray [n, d] or dataset-like
            Latents, or an object with ``.latents`` [n, d], ``.labels`` [n], ``.n_classes``.
        y : ndarray [n] int, optional
            Class labels (required when X is an array).
        n_classes : int, optional
            Number of classes (default: the dataset's, or ``max(y) + 1``).
        progress : bool
            Show a tqdm bar with the epoch and both loss terms.
        rows : array of int, optional
            The rows of X to learn from and ground to (the training rows of a split; default:
            all). Fitting ``X`` with ``rows`` is fitting ``X[rows]``, except that
            ``prototypes_`` index ``X`` either way.

        Returns
        -------
        self
        """
        cfg = self.config
        validate_config(cfg)
        Z, lab, C = _as_data(X, y, n_classes)
        if rows is not None:
            rows = np.asarray(rows)
            if rows.ndim != 1 or rows.dtype.kind not in "iu" or (
                    len(rows) and (rows.min() < 0 or rows.max() >= len(Z))):
                raise ValueError(f"rows must be a 1-d array of row indices of X in [0, {len(Z)}), "
                                 f"got dtype {rows.dtype}, shape {rows.shape}")
            self._fit_rows(Z[rows], lab[rows], C, progress)
            self.prototypes_ = np.where(self.prototypes_ >= 0,
                                        rows[np.clip(self.prototypes_, 0, None)], -1)
            return self
        self._fit_rows(Z, lab, C, progress)
        return self

    def _fit_rows(self, Z: np.ndarray, lab: np.ndarray, C: int, progress: bool) -> None:
        """:meth:`fit` on validated arrays: ``prototypes_`` index ``Z``."""
        cfg = self.config
        device = resolve_device(cfg.device)
        n, d_z = Z.shape
        gen = torch.Generator().manual_seed(int(cfg.seed))  # shuffling, anchors, proxies
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(int(cfg.seed))
            net = Embedding(d_z, cfg.embed_dim)
        proxies = Proxies(C, cfg.embed_dim, cfg.prototypes_per_class, cfg.gamma, generator=gen)
        net.to(device)
        proxies.to(device)
        opt_net = torch.optim.Adam(net.parameters(), lr=cfg.lr)
        opt_px = torch.optim.Adam(proxies.parameters(), lr=cfg.lr)
        sch = [torch.optim.lr_scheduler.ExponentialLR(o, gamma=cfg.lr_decay)
               for o in (opt_net, opt_px)]
        Zt = torch.as_tensor(Z, device=device)
        Yt = torch.as_tensor(lab, device=device)
        self.history_ = []
        bar = tqdm(range(1, cfg.epochs + 1), desc="discovery", unit="epoch",
                   disable=not progress)
        for epoch in bar:
            t0 = time.perf_counter()
            perm = torch.randperm(n, generator=gen).to(device)
            sums = np.zeros(3)
            steps = 0
            for s in range(0, n, cfg.batch_size):
                idx = perm[s:s + cfg.batch_size]
                if idx.numel() < 2:
                    continue
                anchors = torch.randperm(idx.numel(), generator=gen)[: cfg.n_anchors]
                l_pa, l_m = self._step(net, proxies, Zt[idx], Yt[idx], anchors.to(device),
                                       (opt_net, opt_px))
                sums += (l_pa, l_m, l_pa + l_m)
                steps += 1
            for sc in sch:
                sc.step()
            means = sums / max(steps, 1)
            rec = {"epoch": epoch, "loss_pa": float(means[0]), "loss_manifold": float(means[1]),
                   "loss_total": float(means[2]), "seconds": time.perf_counter() - t0}
            self.history_.append(rec)
            bar.set_postfix(pa=f"{means[0]:.4f}", manifold=f"{means[1]:.4f}")
        bar.close()
        self.n_features_in_ = d_z
        self.n_classes_ = C
        self.net_ = net.cpu().eval()
        self.proxies_q_ = proxies.theta_q.detach().cpu().numpy().astype(np.float32)
        self.proxies_m_ = proxies.theta_m.detach().cpu().numpy().astype(np.float32)
        self.proxy_labels_ = proxies.labels.cpu().numpy().astype(np.int64)
        emb = self.transform(Z)
        self.prototypes_ = ground_proxies(emb, lab, self.proxies_m_, self.proxy_labels_)
        self.prototype_labels_ = self.proxy_labels_.copy()
        self.missing_classes_ = missing_classes(lab, C)
        if self.missing_classes_:
            warnings.warn(f"classes {self.missing_classes_} have no samples: they get no "
                          "prototype (index -1 in prototypes_)", stacklevel=3)

    def _step(self, net: Embedding, proxies: Proxies, z: torch.Tensor, y: torch.Tensor,
              anchors: torch.Tensor, opts: tuple[torch.optim.Optimizer, ...]) -> tuple[float, float]:
        """One optimisation step on a mini-batch; returns (L_PA, L_manifold)."""
        cfg = self.config
        e = net(z)  # [B, D]
        with torch.no_grad():
            ed = e.detach()
            patches = build_patches(ed, anchors, cfg.m, cfg.k, cfg.T)
            s = manifold_similarity(ed, patches, cfg.n_alpha, cfg.n_beta)  # [B, B]
        l_pa = proxy_anchor_loss(e, y, proxies.theta_q, proxies.labels, cfg.alpha, cfg.eps)
        l_m = manifold_loss(e, s, cfg.delta)
        for o in opts:
            o.zero_grad(set_to_none=True)
        (l_pa + l_m).backward()
        for o in opts:
            o.step()
        proxies.momentum_update()
        return float(l_pa.detach()), float(l_m.detach())

    # -- inference -------------------------------------------------------------------------
    def _check_fitted(self) -> None:
        if not hasattr(self, "net_"):
            raise RuntimeError("this PPA instance is not fitted yet: call fit() or PPA.load()")

    def transform(self, X: Any, batch_size: int = 8192) -> np.ndarray:
        """Unit embeddings ``e = h_theta(z) / ||h_theta(z)||`` as float32 [n, D].

        Parameters
        ----------
        X : ndarray [n, d] or dataset-like with ``.latents``
        """
        self._check_fitted()
        Z = np.asarray(X.latents if hasattr(X, "latents") else X)
        if Z.ndim != 2 or Z.shape[1] != self.n_features_in_:
            raise ValueError(f"X must have shape [n, {self.n_features_in_}], got {Z.shape}")
        out = np.empty((Z.shape[0], self.net_.embed_dim), dtype=np.float32)
        with torch.no_grad():
            for s in range(0, Z.shape[0], batch_size):
                zb = torch.as_tensor(np.asarray(Z[s:s + batch_size], dtype=np.float32))
                out[s:s + batch_size] = self.net_(zb).numpy()
        return out

    def fit_transform(self, X: Any, y: Any = None, **kw: Any) -> np.ndarray:
        """``fit(X, y, **kw).transform(X)``."""
        return self.fit(X, y, **kw).transform(X)

    def patch_summary(self, X: Any, n_anchors: int = 64, seed: int = 0) -> dict[str, np.ndarray]:
        """Local patches around random anchors of the whole dataset, in embedding space.

        Parameters
        ----------
        X : ndarray [n, d] or dataset-like
        n_anchors : int
            Number of anchors (capped at n), drawn without replacement with ``seed``.
        seed : int

        Returns
        -------
        dict with ``anchor_idx`` [a] int64, ``members`` [a, m+k] int64 (dataset indices, -1
        padded), ``centers`` [a, D] float32 and ``bases`` [a, D, m] float32.
        """
        emb = torch.as_tensor(self.transform(X))
        n = emb.shape[0]
        if isinstance(n_anchors, bool) or not isinstance(n_anchors, (int, np.integer)) \
                or n_anchors < 1:
            raise ValueError(f"n_anchors must be a positive integer, got {n_anchors!r}")
        rng = np.random.default_rng(seed)
        anchors = np.sort(rng.choice(n, size=min(int(n_anchors), n), replace=False))
        cfg = self.config
        p = build_patches(emb, torch.as_tensor(anchors), cfg.m, cfg.k, cfg.T)
        return {"anchor_idx": anchors.astype(np.int64), "members": p.members.numpy(),
                "centers": p.centers.numpy().astype(np.float32),
                "bases": p.bases.numpy().astype(np.float32)}

    # -- persistence -----------------------------------------------------------------------
    def write_files(self, directory: str | Path) -> None:
        """Write the fitted state into an existing directory (not atomic; see :meth:`save`).

        Files: ``config.json`` (hyper-parameters, sizes, prototypes), ``h_theta.pt``
        (state_dict), ``proxies.npz`` (theta_q, theta_m, proxy_labels), ``history.csv``.
        """
        self._check_fitted()
        d = Path(directory)
        meta = {"format": FORMAT_VERSION, "config": self.config.to_dict(),
                "n_features_in": int(self.n_features_in_), "n_classes": int(self.n_classes_),
                "prototypes": self.prototypes_.tolist(),
                "prototype_labels": self.prototype_labels_.tolist(),
                "missing_classes": list(self.missing_classes_)}
        (d / "config.json").write_text(json.dumps(meta, indent=2, sort_keys=True) + "\n")
        torch.save(self.net_.state_dict(), d / "h_theta.pt")
        ProxyArrays(self.proxies_q_, self.proxies_m_, self.proxy_labels_).save(d / "proxies.npz")
        rows = [list(_HISTORY_KEYS), *([repr(h[k]) for k in _HISTORY_KEYS] for h in self.history_)]
        (d / "history.csv").write_text(csv_text(rows))

    def save(self, directory: str | Path) -> None:
        """Save atomically to ``directory`` (replaced as a whole); see :meth:`load`."""
        with atomic_dir(directory) as tmp:
            self.write_files(tmp)

    @classmethod
    def load(cls, directory: str | Path) -> PPA:
        """Load an estimator written by :meth:`save` (or by ``ppa discover``)."""
        d = Path(directory)
        try:
            meta = json.loads((d / "config.json").read_text())
        except FileNotFoundError as exc:
            raise FileNotFoundError(f"no PPA model in {d}: config.json is missing") from exc
        if meta.get("format") != FORMAT_VERSION:
            raise ValueError(f"{d / 'config.json'}: format must be {FORMAT_VERSION}, "
                             f"got {meta.get('format')!r}")
        self = cls(DiscoveryConfig.from_dict(meta["config"]))
        self.n_features_in_ = int(meta["n_features_in"])
        self.n_classes_ = int(meta["n_classes"])
        net = Embedding(self.n_features_in_, self.config.embed_dim)
        net.load_state_dict(torch.load(d / "h_theta.pt", map_location="cpu", weights_only=True))
        self.net_ = net.eval()
        px = ProxyArrays.load(d / "proxies.npz")
        self.proxies_q_, self.proxies_m_, self.proxy_labels_ = px.theta_q, px.theta_m, px.labels
        self.prototypes_ = np.asarray(meta["prototypes"], dtype=np.int64)
        self.prototype_labels_ = np.asarray(meta["prototype_labels"], dtype=np.int64)
        self.missing_classes_ = [int(c) for c in meta["missing_classes"]]
        rows = (d / "history.csv").read_text().strip().splitlines()[1:]
        self.history_ = []
        for row in rows:
            vals = row.split(",")
            rec: dict[str, Any] = {k: float(v) for k, v in zip(_HISTORY_KEYS, vals, strict=True)}
            rec["epoch"] = int(rec["epoch"])
            self.history_.append(rec)
        return self
