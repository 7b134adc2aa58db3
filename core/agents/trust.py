"""Which policy files a run folder may make us load: a run never runs code it brings along.

Loading a black box runs code: SB3 zips and ``vecnormalize.pkl`` are pickles, a ``.pt`` module
goes through ``torch.load(weights_only=False)``, a factory is imported. A run folder's
``dataset/manifest.json`` names the policy it was collected with, and commands that reload a
run (``ppa pwnet RUN``, ``evaluate``, ``quality``, ``ablate``, the viewer's live mode) would
load whatever it names — so a downloaded or tampered run folder could run anything.

So a policy named by a manifest is loaded only when it is *trusted*:

* it is shipped: every file of it that the loader reads is listed, with its sha256, in the
  committed ``assets/SHA256SUMS`` (:func:`write_shipped_sums` makes it; a file's place under
  ``assets/`` earns nothing: a run copied into ``assets/runs/`` is refused like any other), or
* ``ppa collect`` on this machine loaded exactly these bytes: collect, where the user names the
  policy, records its fingerprint in a per-user trust store,
  ``$PPA_TRUST_FILE`` or ``$XDG_CACHE_HOME/ppa-viewer/trusted_policies.json``
  (``~/.cache/...``), which a run folder cannot write. The fingerprint covers every file the
  loader will read, present or absent (:func:`policy_files`): an SB3 zip with its
  ``model_card.json``, ``vecnormalize.pkl`` and zoo ``config.yml``, so a side file that changed
  or appeared since collect untrusts the policy.

Anything else is refused, before any byte of it is unpickled, with the way out: name the
policy yourself (``--policy``), which is trusting it. Deciding trust reads bytes only: it never
imports (a factory ``pkg.module:make`` is found on ``sys.path`` without running a line of it,
:func:`module_files`; one that cannot be found so is not trusted).
"""

from __future__ import annotations

import hashlib
import json
import os
from pathlib import Path

from core.errors import PPAError
from core.io import atomic_write_json

ASSETS = Path(__file__).resolve().parents[2] / "assets"


def trust_file() -> Path:
    """Where this user's trusted fingerprints are kept (a file, or nothing yet)."""
    if os.environ.get("PPA_TRUST_FILE"):
        path, where = Path(os.environ["PPA_TRUST_FILE"]), "PPA_TRUST_FILE"
    else:
        base = Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache")
        path, where = base / "ppa-viewer" / "trusted_policies.json", "the trust store"
    if path.exists() and not path.is_file():
        raise PPAError(f"{where} {path} is not a file: point it at a JSON file (or a path to create)")
    return path


def module_files(target: str) -> list[Path] | None:
    """The files importing the dotted module ``target`` executes (every package's
    ``__init__`` on the way, then the module), found on ``sys.path`` without importing or
    running anything (``PathFinder``, not ``sys.meta_path``'s finders, which are arbitrary
    code); None when they cannot be found so (then the module is not trusted)."""
    from importlib.machinery import PathFinder

    files: list[Path] = []
    path = None
    parts = target.split(".")
    for i in range(len(parts)):
        try:
            spec = PathFinder.find_spec(".".join(parts[:i + 1]), path)
        except (ImportError, ValueError, OSError):
            return None
        if spec is None:
            return None
        if spec.origin and spec.has_location:
            files.append(Path(spec.origin))
        elif spec.submodule_search_locations is None:  # builtin or frozen: not a file we can read
            return None
        if i < len(parts) - 1:
            path = spec.submodule_search_locations
            if path is None:  # a module, not a package: it has no submodules
                return None
            path = list(path)
    return files


def policy_files(spec: str) -> list[Path]:
    """Every file loading ``spec`` may read, present or not (a file that appears later is a
    change too): an SB3 agent's zip, model card, VecNormalize statistics and zoo config
    (:func:`core.agents.sb3_files.sb3_files`), a ``.pt`` file, a factory's source. Empty when
    ``spec`` names nothing loadable."""
    from core.agents.factory import is_factory_spec

    if is_factory_spec(spec):
        target = spec.rsplit(":", 1)[0]
        if target.endswith(".py"):
            return [Path(target)]
        return module_files(target) or []
    path = Path(spec)
    if not path.exists():
        return []
    if path.is_file() and path.suffix in (".pt", ".pth", ".ts", ".jit"):
        return [path]
    from core.agents.sb3_files import sb3_files
    from core.errors import PolicyError

    try:
        return sb3_files(path)
    except PolicyError:
        return []


def fingerprint(spec: str | Path) -> str | None:
    """sha256 over the policy's loadable files (paths, presence and bytes), or None if it
    names nothing loadable."""
    files = policy_files(str(spec))
    if not files or not files[0].is_file():
        return None
    h = hashlib.sha256()
    for f in files:
        h.update(str(f.resolve()).encode() + b"\0")
        if f.is_file():
            h.update(b"file\0" + hashlib.sha256(f.read_bytes()).digest())
        elif f.exists() or f.is_symlink():
            h.update(b"other\0")  # a folder or dangling link where a file is read: a change too
        else:
            h.update(b"absent\0")
    return h.hexdigest()


def _key(spec: str | Path) -> str:
    s = str(spec)
    from core.agents.factory import is_factory_spec

    if is_factory_spec(s) and not s.rsplit(":", 1)[0].endswith(".py"):
        return s
    if is_factory_spec(s):
        target, name = s.rsplit(":", 1)
        return f"{Path(target).resolve()}:{name}"
    return str(Path(s).resolve())


def _read_store() -> dict[str, str]:
    path = trust_file()
    try:
        doc = json.loads(path.read_text())
    except FileNotFoundError:
        return {}
    except (OSError, UnicodeDecodeError, ValueError) as e:
        raise PPAError(f"cannot read the trust store {path} ({e}); fix or remove it") from e
    if not isinstance(doc, dict) or not all(isinstance(v, str) for v in doc.values()):
        raise PPAError(f"the trust store {path} is not a JSON object of fingerprints; fix or "
                       "remove it")
    return doc


def trust(spec: str | Path) -> None:
    """Record that the user named this policy (``ppa collect``): its runs may reload it."""
    fp = fingerprint(spec)
    if fp is None or is_shipped(spec):
        return
    store = _read_store()
    if store.get(_key(spec)) == fp:
        return
    store[_key(spec)] = fp
    path = trust_file()
    path.parent.mkdir(parents=True, exist_ok=True)
    atomic_write_json(path, store)
    try:
        os.chmod(path, 0o600)
    except OSError:  # pragma: no cover
        pass


#: The committed list of the shipped files' sha256 (``sha256sum -c`` reads it, from assets/).
SUMS = ASSETS / "SHA256SUMS"
#: The folders of ``assets/`` whose files are listed in :data:`SUMS`.
SHIPPED_DIRS = ("policies", "runs")


def _sha256(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def shipped_sums_text(root: Path = ASSETS) -> str:
    """The text of ``SHA256SUMS`` for the files now under ``root``'s :data:`SHIPPED_DIRS`."""
    files = sorted(f for d in SHIPPED_DIRS for f in (root / d).rglob("*")
                   if f.is_file() and "__pycache__" not in f.parts)
    return "".join(f"{_sha256(f)}  {f.relative_to(root).as_posix()}\n" for f in files)


def write_shipped_sums() -> Path:
    """Rewrite ``assets/SHA256SUMS`` (after changing a shipped policy or run, then commit it)."""
    SUMS.write_text(shipped_sums_text())
    return SUMS


def _shipped_sums() -> dict[str, str]:
    try:
        lines = SUMS.read_text().splitlines()
    except OSError:
        return {}
    return {name: digest for digest, _, name in (ln.partition("  ") for ln in lines) if name}


def is_shipped(spec: str | Path) -> bool:
    """Whether every file loading ``spec`` reads is a shipped one: listed in the committed
    ``assets/SHA256SUMS`` with these bytes. A file's place under ``assets/`` earns nothing."""
    files = [f for f in policy_files(str(spec)) if f.exists() or f.is_symlink()]
    if not files:
        return False
    sums = _shipped_sums()
    for f in files:
        try:
            name = f.resolve().relative_to(ASSETS).as_posix()
        except ValueError:
            return False
        if not f.is_file() or sums.get(name) != _sha256(f):
            return False
    return True


def check_trusted(spec: str, where: str | Path) -> None:
    """Refuse to load a manifest-named policy that this user never named (or that changed)."""
    if is_shipped(spec):
        return
    fp = fingerprint(spec)
    if fp is not None and _read_store().get(_key(spec)) == fp:
        return
    raise PPAError(f"{where} names the policy {spec}, which was not collected with on this machine "
                   f"(or has changed since): loading it would run its code. If you trust it, name "
                   f"it yourself with --policy {spec}")


if __name__ == "__main__":  # python -m core.agents.trust: rewrite assets/SHA256SUMS
    print(f"wrote {write_shipped_sums()}")
