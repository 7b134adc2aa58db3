"""Plain torch modules as black boxes: ``.pt`` files, TorchScript and factory records.

A module is split at its head ``nn.Linear`` (``--head LAYER``, a factory's ``head``, or the
last Linear in registration order):

    z = f_enc(s)       what the head receives (a forward hook; TorchScript: the layers before
                       it in its flattened ``Sequential``)
    pi(s) = W z + b    the head output, what PPA explains and the dataset stores as ``outputs``
    y = module(s)      the module's own output; its action is ``argmax y`` (discrete) or
                       ``clip(y, low, high)`` (Box), and is what ppa plays and records; of a
                       forward that returns a tuple, its first element, or the one
                       ``--output-index I`` names (:func:`pick_output`)

``y = g(pi)`` for a post-head transform ``g`` found by probing
(:func:`core.agents.transforms.identify`) or named by the agent, checked to ``1e-6`` on probe
states before anything is played. Everything that can be wrong with a module (its head size,
its input shape, an unknown transform) is reported then, as one :class:`PolicyError` line.
"""

from __future__ import annotations

import zipfile
from collections.abc import Callable
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import torch
from torch import nn

from core.agents.envs import make_lean_vec_env, resolve_env_id
from core.agents.gym_compat import GymAlias
from core.agents.transforms import MULTI_HEAD_KINDS, PostHead, complete, identify, verify
from core.errors import PolicyError
from core.types import AgentSpec, WrapperSpec

N_PROBE = 256


def _is_linear(m: nn.Module) -> bool:
    return isinstance(m, nn.Linear) or getattr(m, "original_name", None) == "Linear"


def _is_batchnorm(m: nn.Module) -> bool:
    return isinstance(m, nn.modules.batchnorm._BatchNorm) or str(
        getattr(m, "original_name", "")).startswith("BatchNorm")


def named_linears(module: nn.Module) -> list[tuple[str, nn.Module]]:
    """``(name, layer)`` of every Linear, in registration order (as ``named_modules``)."""
    return [(n, m) for n, m in module.named_modules() if _is_linear(m)]


def _linear_list(module: nn.Module) -> str:
    return ", ".join(f"{n or '<root>'} ({int(m.weight.shape[0])})" for n, m in named_linears(module))


def find_head(module: nn.Module, name: str | None, source: str) -> tuple[str, nn.Module]:
    """The head Linear: the one called ``name``, or the last Linear in registration order."""
    linears = named_linears(module)
    if not linears:
        raise PolicyError(f"{source}: {type(module).__name__} has no nn.Linear layer to use as "
                          "its head")
    if name is None:
        return linears[-1]
    found = dict(linears)
    if name not in found:
        others = dict(module.named_modules())
        what = (f"is a {type(others[name]).__name__}, not an nn.Linear" if name in others
                else "is not a layer of the module")
        raise PolicyError(f"{source}: --head {name} {what}; Linear layers: {_linear_list(module)}")
    return name, found[name]


def find_heads(module: nn.Module, name: str | list | tuple | None, source: str
               ) -> tuple[str, nn.Module, int]:
    """``(name, layer, n)``: the head (:func:`find_head`), or of several comma-separated names
    (``alpha,beta``) their Linears stacked into one (``W = [W_1; W_2]``), and their number."""
    names = ",".join(name) if isinstance(name, list | tuple) else name
    if names is None or "," not in names:
        return (*find_head(module, names, source), 1)
    layers = [find_head(module, n.strip(), source) for n in names.split(",")]
    ins = {int(m.weight.shape[1]) for _, m in layers}
    if len(ins) > 1:
        raise PolicyError(f"{source}: heads {names} take inputs of different sizes "
                          f"({sorted(ins)}), so they are not one head W z + b")
    with torch.no_grad():
        W = torch.cat([m.weight for _, m in layers])
        b = torch.cat([m.bias if m.bias is not None else torch.zeros(len(m.weight))
                       for _, m in layers])
        stacked = nn.Linear(W.shape[1], W.shape[0])
        stacked.weight.copy_(W)
        stacked.bias.copy_(b)
    return ",".join(n for n, _ in layers), stacked, len(layers)


def _flat_chain(module: nn.Module) -> list[tuple[str, nn.Module]] | None:
    """A TorchScript module as its leaf layers in call order, if it is nested Sequentials."""
    if getattr(module, "original_name", type(module).__name__) != "Sequential":
        return None
    out: list[tuple[str, nn.Module]] = []

    def walk(m: nn.Module, prefix: str) -> bool:
        for n, c in m.named_children():
            full = f"{prefix}{n}"
            if getattr(c, "original_name", "") == "Sequential":
                if not walk(c, full + "."):
                    return False
            else:
                out.append((full, c))
        return True

    return out if walk(module, "") else None


def _structure(y: Any) -> str:
    """``((tensor [B, 1], tensor [B, 1]), tensor [B, 1])``: what a forward returned."""
    if isinstance(y, torch.Tensor):
        return f"tensor {list(y.shape)}"
    if isinstance(y, tuple | list):
        inner = ", ".join(_structure(v) for v in y)
        return f"({inner},)" if len(y) == 1 else f"({inner})"
    return type(y).__name__


def pick_output(y: Any, index: int | None, source: str = "", joined: bool = False
                ) -> torch.Tensor:
    """The module's own output ``y`` among what its forward returned.

    A tensor is it; of a tuple (or list), element ``index``, or without one the first element
    (``(output, extras...)``), which must be a tensor, or with ``joined`` (a head of several
    Linears) a tuple of tensors, concatenated (a Beta policy's ``(alpha, beta)``). Anything
    else is one :class:`PolicyError` that shows the structure and how to pick the action part.
    """
    if isinstance(y, torch.Tensor):
        if index is not None:
            raise PolicyError(f"{source}: --output-index {index} given, but the module's forward "
                              f"returns one {_structure(y)}")
        return y
    what = f"{source}: the module's forward returns a {type(y).__name__} {_structure(y)}"
    if isinstance(y, tuple | list):
        if index is not None and not -len(y) <= index < len(y):
            raise PolicyError(f"{what}: --output-index {index} is not one of its "
                              f"{len(y)} elements")
        part = y[0 if index is None else index]
        if isinstance(part, torch.Tensor):
            return part
        if joined and isinstance(part, tuple | list) and part and all(
                isinstance(t, torch.Tensor) for t in part):
            return torch.cat([t.reshape(len(t), -1) for t in part], dim=1)
        raise PolicyError(
            f"{what}, and its element {0 if index is None else index} is not a tensor: pick the "
            "element that is the action (logits, Q-values or the action itself) with "
            "--output-index I (a factory's AgentSpec(output_index=I)); for an action computed "
            "from several heads (a Beta policy's alpha / (alpha + beta)) name them all, --head "
            "alpha,beta, and the element that holds their outputs")
    raise PolicyError(f"{what}, not a tensor")


class ModuleRunner:
    """Runs a module once per batch and returns ``(z, pi(s), y)`` (see the module docstring).

    Parameters
    ----------
    module : nn.Module
        The network (eager or TorchScript).
    head_name : str
        Its head Linear's name in ``named_modules()``, or several, comma-separated: their
        outputs concatenated are the head output (they must receive the same input).
    per_state : bool
        Run every state as a batch of its own (train-mode BatchNorm: batch statistics must
        not mix the states of a batch).
    output_index : int, optional
        The element of a tuple output that is the module's output (:func:`pick_output`).
    """

    def __init__(self, module: nn.Module, head_name: str, per_state: bool = False,
                 source: str = "", output_index: int | None = None):
        self.module = module
        self.source = source
        self.output_index = output_index
        self.head_name = head_name
        self.names = head_name.split(",")
        modules = dict(module.named_modules())
        self.per_state = per_state
        self._chain: list[tuple[str, nn.Module]] | None = None
        self._captured: dict[str, tuple[torch.Tensor, torch.Tensor]] = {}
        if isinstance(module, torch.jit.ScriptModule):
            chain = _flat_chain(module)
            if chain is None or len(self.names) > 1 or head_name not in [n for n, _ in chain]:
                raise PolicyError(
                    f"{source}: ppa reads the head of a TorchScript module only when it is a "
                    "(nested) nn.Sequential; script the Sequential, or hand the eager module "
                    "to a factory (--policy file.py:make)")
            self._chain = chain
        else:
            for name in self.names:
                modules[name].register_forward_hook(self._hook(name))

    def _hook(self, name: str):
        def capture(_m: nn.Module, inputs: tuple, out: torch.Tensor) -> None:
            self._captured[name] = inputs[0], out

        return capture

    def _once(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        if self._chain is not None:
            h = x
            for name, layer in self._chain:
                if name == self.head_name:
                    z = h
                h = layer(h)
                if name == self.head_name:
                    out = h
            y = h
        else:
            y = self.module(x)
            missing = [n for n in self.names if n not in self._captured]
            if missing:
                raise PolicyError(f"the module's forward never called its head {missing[0]}")
            parts = [self._captured.pop(n) for n in self.names]
            z = parts[0][0]
            if any(p[0] is not z and not torch.equal(p[0], z) for p in parts[1:]):
                raise PolicyError(f"{self.source}: heads {self.head_name} do not receive the same "
                                  "input, so they are not one head W z + b")
            out = torch.cat([p[1].reshape(len(x), -1) for p in parts], dim=1)
        y = pick_output(y, self.output_index, self.source, joined=len(self.names) > 1)
        return z.reshape(len(x), -1), out.reshape(len(x), -1), y.reshape(len(x), -1)

    def __call__(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """``(z [B, d], pi(s) [B, a], y [B, a])`` for a module input batch ``x``."""
        if self.per_state and len(x) > 1:
            parts = [self._once(x[i:i + 1]) for i in range(len(x))]
            return tuple(torch.cat(p) for p in zip(*parts))  # type: ignore[return-value]
        return self._once(x)


def load_torch_file(path: Path) -> tuple[nn.Module, dict[str, Any]]:
    """A ``.pt`` file as ``(module, meta)``: a pickled module, ``{"module": m, ...}`` or TorchScript.

    ``meta`` holds the dict's other keys (``env_id``, ``wrappers``, ``head``, ``transform``,
    ``preprocess``, ``batchnorm_train``, ``output_index``: :class:`core.types.AgentSpec`'s
    fields).
    """
    try:
        with zipfile.ZipFile(path) as zf:
            names = zf.namelist()
        scripted = any(n.endswith("constants.pkl") for n in names) and any("/code/" in n for n in names)
    except (zipfile.BadZipFile, OSError):
        scripted = False
    try:
        if scripted:
            return torch.jit.load(str(path), map_location="cpu"), {}
        with GymAlias():
            obj = torch.load(path, map_location="cpu", weights_only=False)
    except (ModuleNotFoundError, AttributeError) as e:
        raise PolicyError(f"cannot load torch module from {path}: {e} (a pickled module's class "
                          "must be importable: put its package on PYTHONPATH, save it with "
                          "torch.jit.script, or load it in a factory)") from e
    except Exception as e:
        raise PolicyError(f"cannot load torch module from {path}: {e}") from e
    meta: dict[str, Any] = {}
    if isinstance(obj, dict) and "module" in obj:
        meta = {k: v for k, v in obj.items() if k != "module"}
        obj = obj["module"]
    if not isinstance(obj, nn.Module):
        raise PolicyError(f"{path} holds a {type(obj).__name__}, expected a torch.nn.Module (or "
                          "a dict with 'module', 'env_id', 'wrappers')")
    return obj, meta


def probe_observations(env_id: str, wrappers: WrapperSpec, n: int = N_PROBE,
                       seed: int = 12345) -> tuple[np.ndarray, gym.Space, gym.Space]:
    """``n`` observations of random-action play (float ones also jittered), and the spaces."""
    venv = make_lean_vec_env(env_id, 4, wrappers, seed=seed)
    try:
        obs = [venv.reset()]
        rng = np.random.default_rng(seed)
        venv.action_space.seed(seed)
        while sum(len(o) for o in obs) < n // 2:
            acts = np.stack([venv.action_space.sample() for _ in range(venv.num_envs)])
            obs.append(venv.step(acts)[0])
        spaces = venv.observation_space, venv.action_space
    finally:
        venv.close()
    batch = np.concatenate(obs)
    if np.issubdtype(batch.dtype, np.floating):
        jitter = rng.normal(0, 1, batch.shape) * (0.1 + 0.5 * batch.std(0, keepdims=True))
        batch = np.concatenate([batch, (batch + jitter).astype(batch.dtype)])
    return batch[:n], spaces[0], spaces[1]


def _as_tensor_fn(preprocess: Callable | None) -> Callable[[np.ndarray], torch.Tensor]:
    if preprocess is None:
        return lambda obs: torch.as_tensor(np.asarray(obs, np.float32))

    def run(obs: np.ndarray) -> torch.Tensor:
        x = preprocess(obs)
        return x.float() if isinstance(x, torch.Tensor) else torch.as_tensor(np.asarray(x, np.float32))

    return run


def _transform_of(spec: Any, source: str) -> PostHead | None:
    if spec is None:
        return None
    if isinstance(spec, PostHead):
        return spec
    if callable(spec):
        return PostHead("callable", fn=spec, name=getattr(spec, "__name__", "function"))
    if isinstance(spec, str | dict):
        return PostHead.from_dict(spec)
    raise PolicyError(f"{source}: transform must be a kind, a dict or a function, got "
                      f"{type(spec).__name__}")


def adapter_from_agent(agent: AgentSpec, source: str, env_id: str | None = None,
                       head: str | None = None, batchnorm_train: bool | None = None,
                       fallback_env: str | None = None, output_index: int | None = None):
    """A :class:`core.agents.policy.PolicyAdapter` for a plain module, validated on its env.

    ``env_id``, ``head``, ``batchnorm_train`` and ``output_index`` (the command-line flags)
    override the agent's own; ``fallback_env`` is played when neither names an env. Checks, before any step is played: the head's size against the action space,
    the module against the env's observations, the post-head transform against the module's
    output on :data:`N_PROBE` probe states.
    """
    from core.agents.policy import PolicyAdapter, Split

    module = agent.module
    if not isinstance(module, nn.Module):
        raise PolicyError(f"{source}: module is a {type(module).__name__}, expected a "
                          "torch.nn.Module")
    env = env_id or agent.env_id or fallback_env
    if not env:
        raise PolicyError(f"{source} is a plain torch module: pass --env to say which env it plays")
    resolved = resolve_env_id(env)
    wrappers = agent.wrappers if isinstance(agent.wrappers, WrapperSpec) else WrapperSpec.from_dict(
        agent.wrappers)
    bn = agent.batchnorm_train if batchnorm_train is None else batchnorm_train
    module.eval()
    if bn:
        norms = [m for m in module.modules() if _is_batchnorm(m)]
        if not norms:
            raise PolicyError(f"{source}: --batchnorm-train given, but the module has no "
                              "BatchNorm layer")
        for m in norms:
            m.train()
            if isinstance(m, nn.modules.batchnorm._BatchNorm):
                m.momentum = 0.0  # batch statistics in use, the running ones left as they were
    head_name, head_layer, n_heads = find_heads(module, head or agent.head, source)
    obs, obs_space, act_space = probe_observations(resolved, wrappers)
    need = (int(act_space.n) if isinstance(act_space, gym.spaces.Discrete)
            else int(np.prod(act_space.shape)))
    got = int(head_layer.weight.shape[0])
    if n_heads > 1 and (got != n_heads * need or not isinstance(act_space, gym.spaces.Box)):
        raise PolicyError(
            f"{source}: heads {head_name} output {got} values, but a head of {n_heads} Linears "
            f"needs {n_heads} x {need} for {resolved}'s {act_space} (one value per action "
            "dimension each, as a Beta policy's alpha and beta)")
    if n_heads == 1 and got != need:
        raise PolicyError(
            f"{source}: head {head_name or '<root>'} outputs {got} value{'s' * (got != 1)}, but "
            f"{resolved} acts in {act_space}, which needs {need}; name the head with --head "
            f"LAYER (Linear layers: {_linear_list(module)})")
    index = agent.output_index if output_index is None else output_index
    runner = ModuleRunner(module, head_name, per_state=bn, source=source, output_index=index)
    to_tensor = _as_tensor_fn(agent.preprocess)
    try:
        with torch.inference_mode():
            x = to_tensor(obs)
            z, out, y = (t.float().numpy() for t in runner(x))
    except PolicyError:
        raise
    except Exception as e:  # noqa: BLE001 - any failure of a user's module is one line
        first = str(e).strip().splitlines()[0] if str(e).strip() else type(e).__name__
        shape = tuple(obs.shape[1:])
        raise PolicyError(f"{source} does not take {resolved}'s observations of shape {shape}"
                          f"{' (after its preprocessing)' if agent.preprocess else ''}: "
                          f"{type(e).__name__}: {first}") from e
    if y.shape[1] != (need if n_heads == 1 else got):
        raise PolicyError(f"{source}: the module outputs {y.shape[1]} values per state, but "
                          f"{resolved} acts in {act_space}, which needs {need}"
                          + (f" (heads {head_name}: {got}, their parameters)" if n_heads > 1
                             else ""))
    transform = _transform_of(agent.transform, source)
    if transform is not None:
        transform = complete(transform, out, y, act_space)
        if not verify(transform, out, y, act_space):
            err = float(np.abs(transform.apply(out) - y).max())
            raise PolicyError(f"{source}: the named post-head transform {transform.describe()} "
                              f"does not reproduce the module's output (max error {err:.3g})")
    else:
        transform = identify(out, y, act_space)
        if transform is None:
            raise PolicyError(
                f"{source}: cannot tell how the module maps its head {head_name} to its output "
                "(not identity, clamp, a*tanh+c, a*sigmoid+c, softmax, log-softmax or a "
                "per-state shift, to 1e-6); name it in a factory's transform, or name another "
                "head with --head")
    if n_heads > 1 and transform.kind not in MULTI_HEAD_KINDS:
        raise PolicyError(f"{source}: heads {head_name} map to the module's output by "
                          f"{transform.kind}, which does not make one action of their "
                          f"{got} outputs; supported: {', '.join(MULTI_HEAD_KINDS)}")
    split = Split(lambda t: runner(t)[0], head_layer, transform, full=runner)
    adapter = PolicyAdapter(split, resolved, wrappers, obs_space, act_space, None, "torch",
                            source, to_tensor)
    adapter.head_name = head_name
    adapter.batchnorm_train = bool(bn)
    adapter.output_index = index
    adapter.card = {}
    return adapter
