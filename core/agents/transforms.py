"""What follows the head: how a policy's head output ``pi(s) = W z + b`` becomes its action.

PPA explains the head output, and the dataset stores it as ``outputs``; the env action is the
head output mapped by the policy's own post-head transform ``g``, recorded in the manifest
(``policy.transform``) and applied by :meth:`core.agents.policy.PolicyAdapter.output_to_action`:

===============  ========================================================  ==============================
kind             module output ``y = g(pi)``                               env action
===============  ========================================================  ==============================
identity         ``y = pi``                                                ``clip(y, lo, hi)``
clamp            ``y = clip(pi, l, u)`` (``Hardtanh``, ``torch.clamp``)    ``clip(y, lo, hi)``
tanh             ``y = c + a * tanh(pi)`` (``a``, ``c`` per dimension)     ``clip(y, lo, hi)``
sigmoid          ``y = c + a * sigmoid(pi)``                               ``clip(y, lo, hi)``
sb3_squash       ``y = lo + (tanh(pi) + 1) (hi - lo) / 2`` (SAC, TD3)      ``y``
sb3_clip_squash  ``sb3_squash`` of ``clip(pi, -c, c)`` (gSDE SAC/TQC)      ``y``
quantile_mean    ``y_a = mean_q pi[q, a]`` (QR-DQN: ``pi`` is ``[Q, A]``)  ``argmax y``
beta             ``(a, b) = softplus(pi) + 1`` (two heads, ``2A`` wide)    ``lo + (hi - lo) a / (a + b)``
softmax          ``y = exp(pi) / sum exp(pi)``                             ``argmax y``
log_softmax      ``y = pi - log sum exp(pi)`` (SB3 PPO/A2C logits)         ``argmax y``
shift            ``y = pi + c(s)``, one ``c`` per state (dueling DQN)      ``argmax y``
argmax           any map with ``argmax y = argmax pi``                     ``argmax y``
callable         a function named by a factory (``AgentSpec.transform``)   as its kind
===============  ========================================================  ==============================

``lo``, ``hi`` are the env's Box bounds. For discrete actions every kind but
``quantile_mean`` and ``callable`` keeps the order of the outputs, so the action is
``argmax pi``; those two give ``argmax g(pi)``, and ``quantile_mean``'s head is wider than
the action space (``Q`` quantiles of each of the ``A`` actions, SB3's ``view(-1, Q, A)``).
:func:`identify` finds the kind of a plain module numerically from probe states (head output
captured by a hook, module output from the module itself) and checks it to ``1e-6``.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from typing import Any

import gymnasium as gym
import numpy as np

from core.errors import PolicyError

TOL = 1e-6
BOX_KINDS = ("identity", "clamp", "tanh", "sigmoid", "sb3_squash", "sb3_clip_squash", "beta")
KINDS = (*BOX_KINDS, "softmax", "log_softmax", "shift", "argmax", "quantile_mean", "callable")
BOUNDED = ("sb3_squash", "sb3_clip_squash")  # g(pi) lies within the bounds: no clip after it
REORDERING = ("quantile_mean", "callable")  # discrete kinds whose argmax is not argmax pi
MULTI_HEAD_KINDS = ("beta",)  # Box kinds that make one action of 2A outputs (two heads)


def _sigmoid(x: np.ndarray) -> np.ndarray:
    return 0.5 * (np.tanh(0.5 * x) + 1.0)


def _log_softmax(x: np.ndarray) -> np.ndarray:
    m = x.max(axis=-1, keepdims=True)
    return x - m - np.log(np.exp(x - m).sum(axis=-1, keepdims=True))


def _vec(v: Any) -> np.ndarray | None:
    return None if v is None else np.asarray(v, np.float32)


@dataclasses.dataclass(frozen=True)
class PostHead:
    """One post-head transform ``y = g(pi)`` (see the module docstring for the kinds).

    Attributes
    ----------
    kind : str
        One of :data:`KINDS`.
    scale, offset : tuple of float, optional
        ``a`` and ``c`` of ``tanh`` / ``sigmoid`` (one per action dimension).
    low, high : tuple of float, optional
        Bounds of ``clamp``, or the action bounds of ``sb3_squash`` / ``sb3_clip_squash`` /
        ``beta``.
    clip : float, optional
        ``c`` of ``sb3_clip_squash`` (SB3's ``clip_mean``).
    quantiles : int, optional
        ``Q`` of ``quantile_mean``.
    fn : callable, optional
        ``callable`` only: ``pi [B, a] -> y [B, a]`` in numpy (not written to the manifest; the
        factory that named it is re-run when the run is reloaded).
    name : str
        ``callable`` only: a label for the manifest.
    """

    kind: str = "identity"
    scale: tuple[float, ...] | None = None
    offset: tuple[float, ...] | None = None
    low: tuple[float, ...] | None = None
    high: tuple[float, ...] | None = None
    clip: float | None = None
    quantiles: int | None = None
    fn: Callable[[np.ndarray], np.ndarray] | None = dataclasses.field(default=None, compare=False)
    name: str = ""

    def __post_init__(self) -> None:
        if self.kind not in KINDS:
            raise PolicyError(f"unknown post-head transform {self.kind!r}; choose one of "
                              f"{', '.join(KINDS)}")

    def apply(self, out: np.ndarray) -> np.ndarray:
        """The module output ``y = g(pi)`` for head outputs ``pi [B, a]`` (float32; ``[B, A]``
        for ``quantile_mean``).

        ``shift`` and ``argmax`` are known only up to an order-preserving map; they return
        ``pi`` itself, which has the same argmax.
        """
        out = np.asarray(out, np.float32)
        k = self.kind
        if k in ("identity", "shift", "argmax"):
            return out
        if k == "clamp":
            return np.clip(out, _vec(self.low), _vec(self.high))
        if k in ("tanh", "sigmoid"):
            a = _vec(self.scale) if self.scale is not None else np.float32(1)
            c = _vec(self.offset) if self.offset is not None else np.float32(0)
            return (c + a * (np.tanh(out) if k == "tanh" else _sigmoid(out))).astype(np.float32)
        if k in BOUNDED:  # SB3's unscale_action(tanh(pi)), in its own float order
            if k == "sb3_clip_squash":
                out = np.clip(out, np.float32(-self.clip), np.float32(self.clip))
            low, high = _vec(self.low), _vec(self.high)
            return (low + 0.5 * (np.tanh(out) + 1.0) * (high - low)).astype(np.float32)
        if k == "quantile_mean":
            q = int(self.quantiles or 0)
            if q < 1 or out.shape[-1] % q:
                raise PolicyError(f"quantile_mean of {q} quantiles does not divide the head's "
                                  f"{out.shape[-1]} outputs")
            return out.reshape(len(out), q, -1).mean(axis=1, dtype=np.float64).astype(np.float32)
        if k == "beta":  # softplus(pi) + 1, in a form that does not overflow
            return (np.logaddexp(np.float32(0), out) + np.float32(1)).astype(np.float32)
        if k == "softmax":
            return np.exp(_log_softmax(out)).astype(np.float32)
        if k == "log_softmax":
            return _log_softmax(out).astype(np.float32)
        if self.fn is None:
            raise PolicyError("a 'callable' post-head transform needs its function: reload the "
                              "policy through the factory that named it")
        y = np.asarray(self.fn(out), np.float32)
        return y.reshape(len(out), -1)

    def per_action(self, out: np.ndarray) -> np.ndarray:
        """Head outputs as one value per discrete action: QR-DQN's quantile means, else ``pi``."""
        return self.apply(out) if self.kind == "quantile_mean" else np.asarray(out)

    def action(self, out: np.ndarray, space: gym.Space) -> np.ndarray:
        """Env actions for head outputs ``pi [B, a]``: ``argmax`` (discrete) or bounded ``g(pi)``."""
        if isinstance(space, gym.spaces.Discrete) and self.kind not in REORDERING:
            return np.asarray(out).argmax(axis=1)
        return self.act_on(self.apply(out), space)

    def act_on(self, y: np.ndarray, space: gym.Space) -> np.ndarray:
        """Env actions for module outputs ``y = g(pi)``: ``argmax y`` (discrete); ``y`` clipped
        to the bounds (Box; ``beta``: the Beta mean ``alpha / (alpha + beta)`` on the bounds)."""
        if isinstance(space, gym.spaces.Discrete):
            return np.asarray(y).argmax(axis=1)
        if isinstance(space, gym.spaces.Box):
            y = np.asarray(y, np.float32)
            if self.kind in BOUNDED:
                return y  # already within the bounds, as SB3's predict leaves it
            if self.kind == "beta":
                a, b = np.split(y.reshape(len(y), -1), 2, axis=1)
                y = space.low.reshape(-1) + (space.high - space.low).reshape(-1) * (a / (a + b))
            return np.clip(y.reshape(len(y), *space.shape), space.low, space.high).astype(
                np.float32)
        raise PolicyError(f"unsupported action space {space}")

    def to_dict(self) -> dict[str, Any]:
        """The manifest's ``policy.transform`` record (no function)."""
        d: dict[str, Any] = {"kind": self.kind}
        for key in ("scale", "offset", "low", "high"):
            v = getattr(self, key)
            if v is not None:
                d[key] = [float(x) for x in v]
        if self.clip is not None:
            d["clip"] = float(self.clip)
        if self.quantiles is not None:
            d["quantiles"] = int(self.quantiles)
        if self.name:
            d["name"] = self.name
        return d

    @classmethod
    def from_dict(cls, d: dict[str, Any] | str | None) -> PostHead:
        """Inverse of :meth:`to_dict` (a bare kind string is accepted too)."""
        if d is None:
            return cls()
        if isinstance(d, str):
            return cls(d)
        vals = {k: (tuple(float(x) for x in np.ravel(d[k])) if d.get(k) is not None else None)
                for k in ("scale", "offset", "low", "high")}
        return cls(str(d.get("kind", "identity")), name=str(d.get("name", "")),
                   clip=None if d.get("clip") is None else float(d["clip"]),
                   quantiles=None if d.get("quantiles") is None else int(d["quantiles"]), **vals)

    def describe(self) -> str:
        """One line for ``ppa info``: ``tanh (scale [2.0], offset [0.0])``."""
        extra = ", ".join(f"{k} {np.round(getattr(self, k), 4).tolist()}"
                          for k in ("scale", "offset", "low", "high", "clip", "quantiles")
                          if getattr(self, k) is not None)
        label = f"{self.kind} {self.name}".strip()
        return f"{label} ({extra})" if extra else label


def _close(a: np.ndarray, b: np.ndarray, tol: float) -> bool:
    """``max |a - b| <= tol * max(1, |b|)`` elementwise (float32 rounding of larger values)."""
    if a.shape != b.shape or not np.isfinite(a).all():
        return False
    return bool((np.abs(a - b) <= tol * np.maximum(1.0, np.abs(b))).all())


def _affine_fit(f: np.ndarray, y: np.ndarray, space: gym.Space) -> tuple[np.ndarray, np.ndarray]:
    """``(a, c)`` with ``y ~ c + a f`` per column: the action bounds, unit scale, or least squares."""
    cands: list[tuple[np.ndarray, np.ndarray]] = []
    dim = y.shape[1]
    if isinstance(space, gym.spaces.Box):
        lo = np.asarray(space.low, np.float64).reshape(-1)
        hi = np.asarray(space.high, np.float64).reshape(-1)
        if lo.size == dim and np.isfinite(lo).all() and np.isfinite(hi).all():
            cands.append(((hi - lo) / 2, (hi + lo) / 2))  # a tanh onto the bounds
            cands.append((hi - lo, lo))  # a sigmoid onto the bounds
    cands.append((np.ones(dim), np.zeros(dim)))
    a, c = np.ones(dim), np.zeros(dim)
    for j in range(dim):
        X = np.stack([f[:, j], np.ones(len(f))], 1).astype(np.float64)
        sol = np.linalg.lstsq(X, y[:, j].astype(np.float64), rcond=None)[0]
        a[j], c[j] = sol
    cands.append((a, c))
    for a, c in cands:
        if _close((c + a * f).astype(np.float32), y, TOL):
            return a, c
    return cands[-1]


def identify(out: np.ndarray, y: np.ndarray, space: gym.Space) -> PostHead | None:
    """The post-head transform that maps head outputs ``out [B, a]`` to module outputs ``y``.

    Tried in order (first fit wins, to ``1e-6``): for Box actions identity, clamp, ``c + a
    tanh``, ``c + a sigmoid``; for discrete ones identity, softmax, log-softmax, a per-state
    shift (``y - pi`` constant along each row) and finally any map that keeps the argmax (on
    rows whose top two outputs differ by more than ``1e-5``). ``None`` when nothing fits.
    """
    out = np.asarray(out, np.float64).reshape(len(out), -1)
    y = np.asarray(y, np.float64).reshape(len(y), -1)
    if out.shape != y.shape:
        return None
    y32 = y.astype(np.float32)

    def fits(t: PostHead) -> bool:
        return _close(t.apply(out.astype(np.float32)).astype(np.float64), y32.astype(np.float64), TOL)

    if isinstance(space, gym.spaces.Discrete):
        for kind in ("identity", "softmax", "log_softmax"):
            if fits(PostHead(kind)):
                return PostHead(kind)
        d = y - out
        if np.abs(d - d.mean(axis=1, keepdims=True)).max() <= TOL * max(1.0, np.abs(y).max()):
            return PostHead("shift")
        top = np.sort(out, axis=1)
        clear = (top[:, -1] - top[:, -2]) > 1e-5 if out.shape[1] > 1 else np.ones(len(out), bool)
        if clear.any() and (out[clear].argmax(1) == y[clear].argmax(1)).all():
            return PostHead("argmax")
        return None
    if fits(PostHead("identity")):
        return PostHead("identity")
    if isinstance(space, gym.spaces.Box) and y.shape[1] == 2 * space.low.size:
        t = PostHead("beta")  # two heads (alpha, beta) of a Beta policy, softplus + 1
        return t if fits(t) else None
    for lo, hi in _clamp_candidates(space, y.shape[1], y.min(0), y.max(0)):
        t = PostHead("clamp", low=lo, high=hi)
        if fits(t):
            return t
    for kind, f in (("tanh", np.tanh(out)), ("sigmoid", _sigmoid(out))):
        a, c = _affine_fit(f, y32, space)
        t = PostHead(kind, scale=tuple(float(v) for v in a), offset=tuple(float(v) for v in c))
        if fits(t):
            return t
    return None


def _clamp_candidates(space: gym.Space, dim: int, low: np.ndarray, high: np.ndarray):
    """Bounds to try for a clamp: the action bounds, [-1, 1], the outputs' own extremes."""
    if isinstance(space, gym.spaces.Box) and space.low.size == dim:
        yield tuple(map(float, space.low.ravel())), tuple(map(float, space.high.ravel()))
    yield (-1.0,) * dim, (1.0,) * dim
    yield tuple(map(float, low)), tuple(map(float, high))


def complete(t: PostHead, out: np.ndarray, y: np.ndarray, space: gym.Space) -> PostHead:
    """A named ``tanh``/``sigmoid`` without ``scale``/``offset`` gets them fitted to ``y``."""
    if t.kind not in ("tanh", "sigmoid") or t.scale is not None:
        return t
    out = np.asarray(out, np.float64).reshape(len(out), -1)
    f = np.tanh(out) if t.kind == "tanh" else _sigmoid(out)
    a, c = _affine_fit(f, np.asarray(y, np.float32).reshape(len(y), -1), space)
    return dataclasses.replace(t, scale=tuple(map(float, a)), offset=tuple(map(float, c)))


def verify(t: PostHead, out: np.ndarray, y: np.ndarray, space: gym.Space) -> bool:
    """Whether ``t`` maps head outputs ``out`` to module outputs ``y`` (to ``1e-6``).

    Order-only kinds (``shift``, ``argmax``) are checked through the argmax of clear rows.
    """
    out32 = np.asarray(out, np.float32).reshape(len(out), -1)
    y = np.asarray(y, np.float32).reshape(len(y), -1)
    if t.kind in ("shift", "argmax"):
        if not isinstance(space, gym.spaces.Discrete):
            return False
        top = np.sort(out32, axis=1)
        clear = (top[:, -1] - top[:, -2]) > 1e-5 if out32.shape[1] > 1 else np.ones(len(y), bool)
        return bool((out32[clear].argmax(1) == y[clear].argmax(1)).all())
    return _close(t.apply(out32).astype(np.float64), y.astype(np.float64), TOL)
