"""Policy factories: ``--policy path/to/file.py:make`` or ``--policy pkg.module:make``.

A factory is a function of no arguments that returns a :class:`core.types.AgentSpec` (or a
dict with its fields): the module, the env id, the observation preprocessing, the head's
name, optionally the post-head transform, the wrappers and train-mode BatchNorm. The spec
string is what the dataset's manifest records as its policy, so every later command
(``ppa pwnet``, ``ppa evaluate``, ``ppa info``) runs the same factory again.

Loading a factory runs its code: load agents only from sources you trust.
"""

from __future__ import annotations

import hashlib
import importlib
import importlib.util
import re
import sys
from pathlib import Path

from core.errors import PolicyError
from core.types import AgentSpec

_SPEC = re.compile(r"^(?P<target>.+):(?P<name>[A-Za-z_][A-Za-z0-9_]*)$")
_DOTTED = re.compile(r"^[A-Za-z_][A-Za-z0-9_]*(\.[A-Za-z_][A-Za-z0-9_]*)*$")


def is_factory_spec(spec: str | Path) -> bool:
    """Whether ``spec`` names a factory (``file.py:make`` or ``pkg.module:make``), not a file."""
    s = str(spec)
    m = _SPEC.match(s)
    if m is None or Path(s).exists():
        return False
    target = m.group("target")
    return target.endswith(".py") or bool(_DOTTED.match(target))


def _load_module(target: str, spec: str):
    if target.endswith(".py"):
        path = Path(target)
        if not path.exists():
            raise PolicyError(f"factory file {path} (from --policy {spec}) does not exist")
        digest = hashlib.sha1(str(path.resolve()).encode()).hexdigest()[:10]
        name = f"ppa_factory_{re.sub(r'[^A-Za-z0-9_]', '_', path.stem)}_{digest}"
        if name in sys.modules:
            return sys.modules[name]
        mspec = importlib.util.spec_from_file_location(name, path)
        if mspec is None or mspec.loader is None:  # pragma: no cover - a .py always has one
            raise PolicyError(f"cannot import factory file {path}")
        module = importlib.util.module_from_spec(mspec)
        sys.modules[name] = module  # pickles and dataclasses of the file resolve through it
        try:
            mspec.loader.exec_module(module)
        except Exception as e:
            del sys.modules[name]
            raise PolicyError(f"factory file {path} failed to import: {type(e).__name__}: {e}") from e
        return module
    try:
        return importlib.import_module(target)
    except ImportError as e:
        raise PolicyError(f"cannot import factory module {target!r} (from --policy {spec}): {e}") from e


def load_factory(spec: str | Path) -> AgentSpec:
    """Import and call the factory named by ``spec``; return its :class:`AgentSpec`."""
    s = str(spec)
    m = _SPEC.match(s)
    if m is None:
        raise PolicyError(f"--policy {s} is not a factory spec (file.py:function or "
                          "package.module:function)")
    module = _load_module(m.group("target"), s)
    fn = getattr(module, m.group("name"), None)
    if not callable(fn):
        raise PolicyError(f"factory {s}: {m.group('target')} has no function {m.group('name')!r}")
    try:
        agent = fn()
    except Exception as e:
        raise PolicyError(f"factory {s} failed: {type(e).__name__}: {e}") from e
    if isinstance(agent, dict):
        try:
            agent = AgentSpec(**agent)
        except TypeError as e:
            raise PolicyError(f"factory {s} returned a dict that is not an AgentSpec: {e}") from e
    if not isinstance(agent, AgentSpec):
        raise PolicyError(f"factory {s} returned a {type(agent).__name__}; it must return a "
                          "core.types.AgentSpec(module, env_id, preprocess, head, ...)")
    return agent
