"""A numpy twin of a small MLP policy's forward pass, for fast rollouts.

For the 64x64 MLPs of the classic-control and Box2D black boxes, torch's per-call overhead
(~10 us per module call) costs more than the arithmetic on a batch of 8 observations, and a
rollout spent most of its time there (CartPole collection at 0.39 of the raw env step rate).
:class:`NumpyMLP` runs the same layers as float32 numpy matmuls:

    h_0 = flatten(x)                                  [B, d_in]
    h_l = act_l(h_{l-1} W_l^T + b_l)                  [B, d_l]   (act: tanh, relu or identity)
    z = h_L,   pi(s) = z W^T + b                      [B, a]

It is compiled from an ``nn.Sequential`` of ``Linear``/``Tanh``/``ReLU``/``Identity``/
``Flatten`` only (anything else: :func:`compile_mlp` returns ``None`` and torch is used), and it
recompiles itself when the torch parameters change in place (an optimiser step bumps their
version counters), so it never runs stale weights. Agreement with the torch path is tested in
``tests/agents/test_numpy_mlp.py``.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from operator import attrgetter

import numpy as np
import torch
from torch import nn

_VERSION = attrgetter("_version")
_ACTIVATIONS: dict[type, str] = {nn.Tanh: "tanh", nn.ReLU: "relu", nn.Identity: "identity",
                                 nn.Flatten: "identity"}


@dataclass
class NumpyMLP:
    """Float32 numpy layers ``(W^T [d_in, d_out] | None, b [d_out] | None, activation)``."""

    layers: list[tuple[np.ndarray | None, np.ndarray | None, str]]
    head: tuple[np.ndarray, np.ndarray]  # (W^T [d, a], b [a])
    source: list[nn.Parameter] = field(default_factory=list, repr=False)
    versions: tuple[int, ...] = ()

    def stale(self) -> bool:
        """Whether any torch parameter was modified since compilation."""
        return tuple(map(_VERSION, self.source)) != self.versions

    def __call__(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``(z [B, d], pi(s) [B, a])`` for float inputs ``x [B, ...]``."""
        h = x.reshape(len(x), -1) if isinstance(x, np.ndarray) else np.asarray(x).reshape(len(x), -1)
        if h.dtype != np.float32:
            h = h.astype(np.float32)  # [B, d_in]
        for Wt, b, act in self.layers:
            if Wt is not None:
                h = h @ Wt  # [B, d_out]
                h += b
            if act == "tanh":
                np.tanh(h, out=h)
            elif act == "relu":
                np.maximum(h, 0.0, out=h)
        Wt, b = self.head
        out = h @ Wt  # [B, a]
        out += b
        return h, out


def _f32(t: torch.Tensor) -> np.ndarray:
    return t.detach().cpu().numpy().astype(np.float32)


def compile_mlp(body: nn.Module, head: nn.Linear) -> NumpyMLP | None:
    """The numpy twin of ``head(body(x))``, or ``None`` when ``body`` is not a plain MLP."""
    mods = list(body) if isinstance(body, nn.Sequential) else [body]
    if not isinstance(head, nn.Linear):
        return None
    layers: list[tuple[np.ndarray | None, np.ndarray | None, str]] = []
    params: list[nn.Parameter] = []
    for m in mods:
        if isinstance(m, nn.Linear):
            b = m.bias if m.bias is not None else torch.zeros(m.out_features)
            layers.append((_f32(m.weight).T.copy(), _f32(b), "identity"))
            params += [p for p in (m.weight, m.bias) if p is not None]
        elif type(m) in _ACTIVATIONS:
            name = _ACTIVATIONS[type(m)]
            if name != "identity":
                if layers and layers[-1][0] is not None and layers[-1][2] == "identity":
                    Wt, b, _ = layers[-1]
                    layers[-1] = (Wt, b, name)  # fuse the activation into its Linear
                else:
                    layers.append((None, None, name))
        else:
            return None
    hb = head.bias if head.bias is not None else torch.zeros(head.out_features)
    params += [p for p in (head.weight, head.bias) if p is not None]
    return NumpyMLP(layers, (_f32(head.weight).T.copy(), _f32(hb)), params,
                    tuple(p._version for p in params))
