"""PW-Net: a policy that decides through fixed prototypes (docs/method.md, "PW-Net").

For a latent ``z`` and prototype latents ``z_1 .. z_P``::

    h_j = Linear(d_z, 50) -> InstanceNorm1d -> ReLU -> Linear(50, 50)     (one per prototype)
    d_j = ||h_j(z) - h_j(z_j)||^2
    sim_j = log((d_j + 1) / (d_j + 1e-5))
    a' = W' sim                                                          (W' fixed: a buffer)

``W'`` has one row per prototype: for discrete actions the one-hot row of the prototype's
class (it votes for its class; the output is a vector of logits); for continuous actions its
class's canonical action (one control at +1 or -1). Continuous outputs are then squashed per
control: a signed control (``low < 0 < high``) by tanh, rescaled to ``[low, high]``; an
unsigned one (CarRacing's gas and brake) by ReLU, clipped to ``high``. On CarRacing that is
exactly "tanh on steering, ReLU on gas/brake".

Two variants share the module: ``projection="shared"`` (one h for all prototypes, PW-Net*)
and ``projection="identity"`` (``d_j = ||z - z_j||^2``: the k-means baseline, which has no
trainable parameter on discrete actions and, with ``train_head=True``, a trainable output
layer on continuous ones).
"""

from __future__ import annotations

import json
import math
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import Tensor, nn

from core.errors import PPAError
from core.io import atomic_dir
from core.ops import row_norm
from core.params import with_fields
from core.pwnet.config import PROJECTIONS, PWNetConfig
from core.pwnet.primitives import pwnet_similarity

SCHEMA = "ppa-pwnet"
SCHEMA_VERSION = 1


@dataclass
class OutputSpec:
    """How similarities become an action: the fixed ``W'`` and the per-control squashing."""

    kind: str
    """``discrete`` (W' sim are logits) or ``box`` (W' sim are squashed to the action bounds)."""
    rows: np.ndarray
    """W' as float32 ``[P, A]``: row j is what prototype j votes for."""
    low: np.ndarray | None = None
    """Box action lower bounds ``[A]``."""
    high: np.ndarray | None = None
    """Box action upper bounds ``[A]``."""

    def to_dict(self) -> dict[str, Any]:
        """JSON-able form."""
        return {"kind": self.kind, "rows": np.asarray(self.rows).tolist(),
                "low": None if self.low is None else np.asarray(self.low).tolist(),
                "high": None if self.high is None else np.asarray(self.high).tolist()}

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> OutputSpec:
        """Inverse of :meth:`to_dict`."""
        arr = (lambda v: None if v is None else np.asarray(v, np.float32))  # noqa: E731
        return cls(d["kind"], np.asarray(d["rows"], np.float32), arr(d["low"]), arr(d["high"]))


class PWNetModule(nn.Module):
    """The torch network behind :class:`PWNet` (see the module docstring).

    Parameters
    ----------
    prototypes : Tensor [P, d_z]
        Prototype latents (stored as a buffer; they never move).
    spec : OutputSpec
        ``W'`` and the squashing.
    hidden : int
        Projection width H.
    projection : str
        ``per_prototype``, ``shared`` or ``identity``.
    train_head : bool
        Make ``W'`` a trainable parameter instead of a fixed buffer.
    """

    def __init__(self, prototypes: Tensor, spec: OutputSpec, hidden: int = 50,
                 projection: str = "per_prototype", train_head: bool = False) -> None:
        super().__init__()
        if projection not in PROJECTIONS:
            raise PPAError(f"unknown projection {projection!r}; choose one of {PROJECTIONS}")
        P, d = prototypes.shape
        self.projection = projection
        self.kind = spec.kind
        self.register_buffer("proto_z", prototypes.detach().clone().float())
        rows = torch.as_tensor(np.asarray(spec.rows, np.float32))
        if rows.shape[0] != P:
            raise PPAError(f"W' has {rows.shape[0]} rows for {P} prototypes")
        if train_head:
            self.W_prime = nn.Parameter(rows.clone())
        else:
            self.register_buffer("W_prime", rows.clone())
        G = {"per_prototype": P, "shared": 1, "identity": 0}[projection]
        if G:
            l1 = [nn.Linear(d, hidden) for _ in range(G)]
            l2 = [nn.Linear(hidden, hidden) for _ in range(G)]
            # einsum layout: weights [G, in, out]
            self.w1 = nn.Parameter(torch.stack([m.weight.detach().T for m in l1]))
            self.b1 = nn.Parameter(torch.stack([m.bias.detach() for m in l1]))
            self.w2 = nn.Parameter(torch.stack([m.weight.detach().T for m in l2]))
            self.b2 = nn.Parameter(torch.stack([m.bias.detach() for m in l2]))
        A = rows.shape[1]
        low = np.full(A, -1.0) if spec.low is None else np.asarray(spec.low, np.float64)
        high = np.full(A, 1.0) if spec.high is None else np.asarray(spec.high, np.float64)
        self.register_buffer("low", torch.as_tensor(low, dtype=torch.float32))
        self.register_buffer("high", torch.as_tensor(high, dtype=torch.float32))
        self.register_buffer("signed", torch.as_tensor((low < 0) & (high > 0)))
        # trainable prototype vectors in projection space (PW-Net* before snapping), or None
        self.proto_h: nn.Parameter | None = None

    # -- projections ----------------------------------------------------------------------
    def project(self, z: Tensor) -> Tensor:
        """``h_j(z)`` for every prototype: ``[B, d] -> [B, G, H]`` (G = P, or 1 when shared)."""
        h = torch.einsum("bd,gdh->bgh", z, self.w1) + self.b1
        h = torch.relu(row_norm(h))
        return torch.einsum("bgh,ghk->bgk", h, self.w2) + self.b2

    def prototype_vectors(self) -> Tensor:
        """The prototypes in projection space: ``[P, H]`` (``[P, d]`` for ``identity``)."""
        if self.proto_h is not None:
            return self.proto_h
        if self.projection == "identity":
            return self.proto_z
        hp = self.project(self.proto_z)  # [P, G, H]
        if self.projection == "shared":
            return hp[:, 0]
        return torch.diagonal(hp, dim1=0, dim2=1).T  # h_j(z_j): [P, H]

    def distances(self, z: Tensor) -> Tensor:
        """Squared distances ``d_j`` ``[B, P]``."""
        protos = self.prototype_vectors()
        if self.projection == "identity":
            return ((z[:, None, :] - protos[None]) ** 2).sum(-1)
        hz = self.project(z)  # [B, G, H]
        return ((hz - protos[None]) ** 2).sum(-1)

    def similarities(self, z: Tensor) -> Tensor:
        """``sim_j = log((d_j + 1) / (d_j + 1e-5))`` for every prototype, ``[B, P]``."""
        return pwnet_similarity(self.distances(z))

    def forward(self, z: Tensor) -> Tensor:
        """Logits (discrete) or actions in env units (box), ``[B, A]``."""
        return self.squash(self.similarities(z) @ self.W_prime)

    def squash(self, a: Tensor) -> Tensor:
        """Box: tanh rescaled to the bounds on signed controls, ReLU clipped on unsigned ones."""
        if self.kind == "discrete":
            return a
        tanh = self.low + 0.5 * (torch.tanh(a) + 1.0) * (self.high - self.low)
        relu = torch.minimum(torch.relu(a), self.high)
        return torch.where(self.signed, tanh, relu)


class PWNet:
    """A PW-Net, scikit-learn style: ``PWNet(config).fit(Z, target, prototypes, spec)``.

    Parameters
    ----------
    config : PWNetConfig, optional
        Training knobs (defaults when omitted; validated by :meth:`fit`).
    **overrides
        Fields of :class:`PWNetConfig` to change, e.g. ``PWNet(epochs=20, seed=1)``.

    Attributes
    ----------
    module_ : PWNetModule
        The trained network.
    prototypes_ : ndarray [P, d_z]
        Prototype latents.
    spec_ : OutputSpec
        ``W'`` and the squashing.
    loss_curve_ : list of float
        Mean training loss per epoch.
    n_features_in_ : int
        Latent size d_z.
    fit_time_s_ : float
        Wall time of :meth:`fit`.
    """

    def __init__(self, config: PWNetConfig | None = None, **overrides: Any) -> None:
        self.config = with_fields(config or PWNetConfig(), overrides)

    # -- scikit-learn contract -------------------------------------------------------------
    def get_params(self, deep: bool = True) -> dict[str, Any]:
        """The constructor's parameters, the fields of :class:`PWNetConfig`, as a dict
        (``PWNet(**net.get_params())`` is an unfitted copy; ``deep`` is accepted for
        scikit-learn compatibility)."""
        return self.config.to_dict()

    def set_params(self, **params: Any) -> PWNet:
        """Change fields of the config (``net.set_params(epochs=3)``); returns self."""
        self.config = with_fields(self.config, params)
        return self

    # -- training -----------------------------------------------------------------------
    def _cfg(self) -> PWNetConfig:
        cfg = self.config
        if cfg.epochs < 0 or cfg.batch_size <= 0 or cfg.hidden <= 0:
            raise PPAError(f"PW-Net needs epochs >= 0, batch_size > 0 and hidden > 0; got {cfg}")
        if not (cfg.lr > 0 and 0 < cfg.lr_decay <= 1):
            raise PPAError(f"PW-Net needs lr > 0 and 0 < lr_decay <= 1; got {cfg.lr}, {cfg.lr_decay}")
        if cfg.projection not in PROJECTIONS:
            raise PPAError(f"unknown projection {cfg.projection!r}; choose one of {PROJECTIONS}")
        return cfg

    def fit(self, Z: np.ndarray, target: np.ndarray, prototypes: np.ndarray,
            spec: OutputSpec) -> PWNet:
        """Train the projections (and only them) to imitate the black box.

        Parameters
        ----------
        Z : ndarray [n, d_z]
            Training latents.
        target : ndarray
            Discrete: the black box's action indices ``[n]`` (cross-entropy). Box: its env
            actions ``[n, A]`` (mean squared error).
        prototypes : ndarray [P, d_z]
            Prototype latents (real states' latents).
        spec : OutputSpec
            ``W'`` (``[P, A]``) and the squashing.

        Returns
        -------
        PWNet
            ``self``.
        """
        cfg = self._cfg()
        Z, target, prototypes = self._validate(Z, target, prototypes, spec)
        torch.manual_seed(cfg.seed)
        module = PWNetModule(torch.as_tensor(prototypes), spec, cfg.hidden, cfg.projection,
                             cfg.train_head)
        t0 = time.time()
        self.loss_curve_ = train_module(module, Z, target, spec.kind, cfg, lambda out, y, _m, _z: None)
        self.fit_time_s_ = time.time() - t0
        self._set(module, prototypes, spec)
        return self

    def _validate(self, Z, target, prototypes, spec):
        Z = np.asarray(Z, np.float32)
        prototypes = np.asarray(prototypes, np.float32)
        if Z.ndim != 2 or len(Z) == 0:
            raise PPAError(f"PW-Net needs latents of shape [n, d] with n > 0, got {Z.shape}")
        if prototypes.ndim != 2 or prototypes.shape[1] != Z.shape[1] or len(prototypes) == 0:
            raise PPAError(f"prototype latents have shape {prototypes.shape}; expected [P, {Z.shape[1]}]")
        if len(spec.rows) != len(prototypes):
            raise PPAError(f"W' has {len(spec.rows)} rows for {len(prototypes)} prototypes")
        if len(target) != len(Z):
            raise PPAError(f"{len(target)} targets for {len(Z)} latents")
        if spec.kind == "discrete":
            target = np.asarray(target, np.int64).reshape(-1)
            if target.min() < 0 or target.max() >= spec.rows.shape[1]:
                raise PPAError(f"action targets must lie in 0..{spec.rows.shape[1] - 1}")
        else:
            target = np.asarray(target, np.float32).reshape(len(Z), -1)
            if target.shape[1] != spec.rows.shape[1]:
                raise PPAError(f"targets have {target.shape[1]} controls, W' has {spec.rows.shape[1]}")
        return Z, target, prototypes

    def _set(self, module: PWNetModule, prototypes: np.ndarray, spec: OutputSpec) -> None:
        module.eval()
        self.module_ = module
        self.prototypes_ = np.asarray(prototypes, np.float32)
        self.spec_ = spec
        self.n_features_in_ = int(prototypes.shape[1])

    # -- inference ----------------------------------------------------------------------
    def _check(self) -> None:
        if not hasattr(self, "module_"):
            raise PPAError("this PWNet is not fitted yet; call fit() or PWNet.load()")

    @torch.inference_mode()
    def output(self, Z: np.ndarray) -> np.ndarray:
        """Logits (discrete) or env actions (box), ``[n, A]``."""
        self._check()
        return self.module_(torch.as_tensor(np.asarray(Z, np.float32))).numpy()

    @torch.inference_mode()
    def similarities(self, Z: np.ndarray) -> np.ndarray:
        """``sim_j`` for every state and prototype, ``[n, P]``."""
        self._check()
        return self.module_.similarities(torch.as_tensor(np.asarray(Z, np.float32))).numpy()

    def predict(self, Z: np.ndarray) -> np.ndarray:
        """Env actions: class indices ``[n]`` (discrete) or action vectors ``[n, A]`` (box)."""
        out = self.output(Z)
        return out.argmax(axis=1) if self.spec_.kind == "discrete" else out

    # -- persistence --------------------------------------------------------------------
    def save(self, path: str | Path, meta: dict[str, Any] | None = None) -> Path:
        """Write ``model.pt`` (state dict) and ``pwnet.json`` (config, W', metadata) to ``path``."""
        self._check()
        path = Path(path)
        info = {"schema": SCHEMA, "schema_version": SCHEMA_VERSION,
                "config": self.config.to_dict(), "spec": self.spec_.to_dict(),
                "projection": self.module_.projection,
                "train_head": isinstance(self.module_.W_prime, nn.Parameter), "n_prototypes": int(len(self.prototypes_)),
                "n_features_in": self.n_features_in_, "loss_curve": list(getattr(self, "loss_curve_", [])),
                "meta": meta or {}}
        with atomic_dir(path) as tmp:
            torch.save(self.module_.state_dict(), tmp / "model.pt")
            (tmp / "pwnet.json").write_text(json.dumps(info, indent=2, sort_keys=True) + "\n")
        return path

    @classmethod
    def load(cls, path: str | Path) -> PWNet:
        """Load a PW-Net written by :meth:`save`."""
        path = Path(path)
        jpath = path / "pwnet.json"
        if not jpath.exists():
            raise PPAError(f"no PW-Net at {path}: {jpath} does not exist")
        info = json.loads(jpath.read_text())
        if info.get("schema") != SCHEMA or info.get("schema_version") != SCHEMA_VERSION:
            raise PPAError(f"{jpath}: not a PW-Net of schema {SCHEMA} v{SCHEMA_VERSION}")
        cfg = PWNetConfig.from_dict(info["config"])
        spec = OutputSpec.from_dict(info["spec"])
        state = torch.load(path / "model.pt", map_location="cpu", weights_only=True)
        module = PWNetModule(state["proto_z"], spec, cfg.hidden, info["projection"],
                             bool(info.get("train_head", False)))
        module.load_state_dict(state)
        est = cls(cfg)
        est.loss_curve_ = list(info.get("loss_curve", []))
        est.meta_ = info.get("meta", {})
        est._set(module, state["proto_z"].numpy(), spec)
        return est


@dataclass
class _Batches:
    n: int
    batch_size: int
    seed: int
    _gen: torch.Generator = field(init=False)

    def __post_init__(self) -> None:
        self._gen = torch.Generator().manual_seed(self.seed)

    def __iter__(self):
        perm = torch.randperm(self.n, generator=self._gen)
        for i in range(0, self.n, self.batch_size):
            yield perm[i:i + self.batch_size]

    def __len__(self) -> int:
        return math.ceil(self.n / self.batch_size)


def train_module(module: nn.Module, Z: np.ndarray, target: np.ndarray, kind: str, cfg: PWNetConfig,
                 extra_loss, decay: float | None = None) -> list[float]:
    """Adam + ExponentialLR over mini-batches; returns the mean loss per epoch.

    ``extra_loss(out, y, module, z)`` may add terms (PW-Net*'s cluster and separation costs);
    it returns a scalar tensor or ``None``. Only parameters with ``requires_grad`` are trained:
    a buffer such as the fixed ``W'`` is never touched.
    """
    params = [p for p in module.parameters() if p.requires_grad]
    Zt = torch.as_tensor(Z)
    yt = torch.as_tensor(target)
    curve: list[float] = []
    if not params or cfg.epochs == 0:
        return curve
    opt = torch.optim.Adam(params, lr=cfg.lr, weight_decay=cfg.weight_decay)
    sched = torch.optim.lr_scheduler.ExponentialLR(opt, gamma=cfg.lr_decay if decay is None else decay)
    loss_fn = nn.CrossEntropyLoss() if kind == "discrete" else nn.MSELoss()
    batches = _Batches(len(Zt), cfg.batch_size, cfg.seed)
    module.train()
    for _ in range(cfg.epochs):
        total = 0.0
        for idx in batches:
            z, y = Zt[idx], yt[idx]
            out = module(z)
            loss = loss_fn(out, y)
            more = extra_loss(out, y, module, z)
            if more is not None:
                loss = loss + more
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
            total += float(loss.detach()) * len(idx)
        sched.step()
        curve.append(total / len(Zt))
    module.eval()
    return curve
