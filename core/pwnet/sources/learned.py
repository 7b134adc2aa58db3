"""PW-Net*: prototypes learned with the policy, then snapped to real states (docs/method.md, "Baselines").

One shared projection ``h = Linear(d_z, 50) -> InstanceNorm1d -> ReLU -> Linear(50, 50)``,
``P = n_classes * per_class`` trainable prototypes in that 50-d space, the same fixed W' as
PW-Net. Losses (ProtoPNet style, on the squared distances ``d`` of the similarity):

* discrete: cross-entropy + 0.8 * cluster (each sample's distance to the nearest prototype
  of its own class) + 0.08 * separation (minus the distance to the nearest prototype of
  another class);
* continuous: MSE + 0.08 * cluster (distance to the nearest prototype) + 0.008 * separation
  (minus the mean pairwise distance between prototypes).

Adam lr 0.01, weight decay 1e-8, ExponentialLR 0.95, the PW-Net's epochs. Then every
prototype is replaced by the nearest training embedding ``h(z_i)`` of its own class, and that
state's latent becomes its (fixed) prototype; the network is not retrained afterwards.
Prototypes are initialised uniformly in [0, 1), as in ProtoPNet. Classes with no sample get
no prototype here; when the missing-class rule fills them (``--fill-missing heuristic``) the
filled states join as further fixed prototypes of the trained shared projection
(:func:`with_prototypes`): like the snapped prototypes, they are latents compared through
the same ``h``, and the network is not retrained for them.
"""

from __future__ import annotations

import dataclasses
import time

import numpy as np
import torch
from torch import nn

from core.errors import PPAError
from core.pwnet.config import PWNetConfig
from core.pwnet.model import PWNet, PWNetModule, train_module
from core.pwnet.prototypes import Prototypes, class_rows, nearest
from core.pwnet.task import Task

CLUSTER = {"discrete": 0.8, "box": 0.08}
SEPARATION = {"discrete": 0.08, "box": 0.008}


def _extra_loss(kind: str, proto_labels: torch.Tensor):
    def extra(out, y, module: PWNetModule, z):
        d = module.distances(z)  # [B, P]
        if kind == "box":
            cluster = d.min(dim=1).values.mean()
            protos = module.prototype_vectors()
            P = protos.shape[0]
            if P < 2:
                return CLUSTER[kind] * cluster
            pd = ((protos[:, None] - protos[None]) ** 2).sum(-1)
            sep = pd[~torch.eye(P, dtype=torch.bool)].mean()
            return CLUSTER[kind] * cluster - SEPARATION[kind] * sep
        own = proto_labels[None, :] == y[:, None]  # [B, P]
        inf = torch.full_like(d, float("inf"))
        cluster = torch.where(own, d, inf).min(dim=1).values
        loss = CLUSTER[kind] * cluster[torch.isfinite(cluster)].mean()
        if (~own).any():
            sep = torch.where(~own, d, inf).min(dim=1).values
            loss = loss - SEPARATION[kind] * sep[torch.isfinite(sep)].mean()
        return loss

    return extra


def fit_learned(task: Task, per_class: int = 1, seed: int = 0,
                pwnet: PWNetConfig | None = None) -> tuple[PWNet, Prototypes]:
    """Train a PW-Net*, snap its prototypes; return the fitted net and its prototypes."""
    base = pwnet or PWNetConfig()
    cfg = dataclasses.replace(base, projection="shared", train_head=False, lr=1e-2,
                              weight_decay=1e-8, lr_decay=0.95, seed=seed)
    ds = task.ds
    rows = task.train_rows
    present = class_rows(task)
    classes = sorted(present)
    labels = np.repeat(np.asarray(classes, np.int64), per_class)
    spec = task.output_spec(labels)
    Z = ds.latents[rows]
    target = task.targets(rows)
    t0 = time.time()
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(seed)
        module = PWNetModule(torch.as_tensor(Z[: len(labels)] * 0), spec, cfg.hidden, "shared")
        module.proto_h = nn.Parameter(torch.rand(len(labels), cfg.hidden))
    lab_t = torch.as_tensor(labels)
    if task.kind == "discrete":
        extra = _extra_loss("discrete", lab_t)
    else:
        extra = _extra_loss("box", lab_t)
    curve = train_module(module, Z, target, task.kind, cfg, extra, decay=cfg.lr_decay)
    with torch.no_grad():
        H = module.project(torch.as_tensor(ds.latents))[:, 0].numpy()
        protos = module.proto_h.detach().numpy()
    idx = []
    for j, c in enumerate(labels):
        crow = present[int(c)]
        idx.append(int(crow[nearest(H[crow], protos[j], 1)[0]]))
    idx_arr = np.asarray(idx, np.int64)
    module.proto_h = None
    module.proto_z.copy_(torch.as_tensor(ds.latents[idx_arr]))
    est = PWNet(cfg)
    est.loss_curve_ = curve
    est.fit_time_s_ = time.time() - t0
    est._set(module, ds.latents[idx_arr], spec)
    protos_out = Prototypes(idx_arr, labels, "learned", projection="shared", model=est,
                            meta={"seed": seed})
    return est, protos_out


def with_prototypes(est: PWNet, task: Task, indices: np.ndarray, labels: np.ndarray) -> PWNet:
    """A trained shared-projection PW-Net with the prototypes ``indices`` (classes ``labels``).

    The projection ``h`` (``w1, b1, w2, b2``) is copied unchanged; the prototype latents and
    the fixed ``W'`` rows (``task.output_spec(labels)``) are replaced. Used by the missing-class
    rule to add filled prototypes to a PW-Net* after its training.
    """
    old = est.module_
    if old.projection != "shared":
        raise PPAError(f"only a shared-projection PW-Net can take new prototypes, not {old.projection!r}")
    idx = np.asarray(indices, np.int64)
    spec = task.output_spec(np.asarray(labels, np.int64))
    cfg = est.config
    module = PWNetModule(torch.as_tensor(task.ds.latents[idx]), spec, cfg.hidden, "shared")
    with torch.no_grad():
        for name in ("w1", "b1", "w2", "b2"):
            getattr(module, name).copy_(getattr(old, name))
    out = PWNet(cfg)
    out.loss_curve_ = list(getattr(est, "loss_curve_", []))
    out.fit_time_s_ = getattr(est, "fit_time_s_", 0.0)
    out._set(module, task.ds.latents[idx], spec)
    return out


def select(task: Task, per_class: int = 1, seed: int = 0,
           pwnet: PWNetConfig | None = None) -> Prototypes:
    """PW-Net* prototypes (the trained PW-Net* travels along as ``Prototypes.model``).

    Parameters
    ----------
    task : Task
    per_class : int
    seed : int
        Seed of the PW-Net* training.
    pwnet : PWNetConfig, optional
        Width and epochs (lr, decay and weight decay are PW-Net*'s own).
    """
    return fit_learned(task, per_class, seed, pwnet)[1]
