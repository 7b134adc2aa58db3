"""Atomic file and directory writes: a reader never sees a half-written file."""

from __future__ import annotations

import contextlib
import json
import os
import shutil
import tempfile
from collections.abc import Iterator
from pathlib import Path
from typing import Any


def _umask() -> int:
    """The process umask, read without changing it where Linux shows it (thread-safe)."""
    with contextlib.suppress(OSError), open("/proc/self/status") as f:
        for line in f:
            if line.startswith("Umask:"):
                return int(line.split()[1], 8)
    mask = os.umask(0)  # elsewhere: set and restore (briefly affects other threads)
    os.umask(mask)
    return mask


def _as_if_created(path: str | os.PathLike[str], base: int) -> None:
    """Give a ``mkstemp``/``mkdtemp`` result (mode 0600/0700) the mode ``open``/``mkdir`` would."""
    os.chmod(path, base & ~_umask())


@contextlib.contextmanager
def atomic_dir(target: str | os.PathLike[str], overwrite: bool = True) -> Iterator[Path]:
    """Yield a temporary sibling directory that replaces ``target`` only on success.

    On an exception the temporary directory is removed and ``target`` is untouched.
    """
    target = Path(target)
    target.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{target.name}.tmp-", dir=target.parent))
    _as_if_created(tmp, 0o777)
    try:
        yield tmp
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    if target.exists():
        if not overwrite:
            shutil.rmtree(tmp, ignore_errors=True)
            raise FileExistsError(target)
        old = target.with_name(f".{target.name}.old-{os.getpid()}")
        os.replace(target, old)
        os.replace(tmp, target)
        shutil.rmtree(old, ignore_errors=True)
    else:
        os.replace(tmp, target)


def atomic_write_bytes(path: str | os.PathLike[str], data: bytes) -> None:
    """Write ``data`` to ``path`` through a temporary file and a rename."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", dir=path.parent)
    try:
        _as_if_created(tmp, 0o666)  # others may read what we publish, as with a plain open()
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        raise


def atomic_write_text(path: str | os.PathLike[str], text: str) -> None:
    """Write ``text`` (UTF-8) atomically."""
    atomic_write_bytes(path, text.encode("utf-8"))


def atomic_write_json(path: str | os.PathLike[str], obj: Any) -> None:
    """Write ``obj`` as indented, key-sorted JSON atomically."""
    atomic_write_text(path, json.dumps(obj, indent=2, sort_keys=True) + "\n")


# -- reading what a run folder holds: a bad file is a one-line PPAError, never a traceback ----

def read_json(path: str | os.PathLike[str], what: str = "", kind: type = dict) -> Any:
    """The JSON document at ``path``, which must be a ``kind`` (an object by default).

    Raises :class:`core.errors.PPAError` naming the file when it cannot be read, is not JSON
    or holds another type.
    """
    from core.errors import PPAError

    path = Path(path)
    label = f"{path}" + (f" ({what})" if what else "")
    try:
        doc = json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, ValueError) as e:
        raise PPAError(f"{label}: cannot read it as JSON ({_one_line(e)})") from e
    if not isinstance(doc, kind):
        raise PPAError(f"{label}: expected a JSON {_JSON_NAMES.get(kind, kind.__name__)}, found "
                       f"{_JSON_NAMES.get(type(doc), type(doc).__name__)}")
    return doc


_JSON_NAMES = {dict: "object", list: "array", str: "string", int: "number", float: "number",
               bool: "boolean", type(None): "null"}


def read_npy(path: str | os.PathLike[str], what: str = "", ndim: int | None = None,
             rows: int | None = None, kinds: str = "fiub", finite: bool = True):
    """The ``.npy`` array at ``path`` (never unpickled), checked: its dtype kind among
    ``kinds`` (numpy's ``dtype.kind`` letters), ``ndim`` dimensions, ``rows`` rows, finite.

    Raises :class:`core.errors.PPAError` naming the file when it is unreadable, truncated,
    an object array or not of that form.
    """
    import numpy as np

    from core.errors import PPAError

    path = Path(path)
    label = f"{path}" + (f" ({what})" if what else "")
    try:
        arr = np.load(path, allow_pickle=False)
    except (OSError, ValueError, EOFError) as e:
        raise PPAError(f"{label}: unreadable or truncated ({_one_line(e)})") from e
    if not isinstance(arr, np.ndarray):
        raise PPAError(f"{label}: not a single .npy array")
    check_array(arr, label, ndim, rows, kinds, finite)
    return arr


def check_array(arr, label: str, ndim: int | None = None, rows: int | None = None,
                kinds: str = "fiub", finite: bool = True) -> None:
    """Raise :class:`core.errors.PPAError` unless ``arr`` is of the form :func:`read_npy` says."""
    import numpy as np

    from core.errors import PPAError

    if arr.dtype.kind not in kinds:
        raise PPAError(f"{label}: has dtype {arr.dtype}, expected a numeric array")
    if ndim is not None and arr.ndim != ndim:
        raise PPAError(f"{label}: has shape {list(arr.shape)}, expected {ndim} dimensions")
    if rows is not None and (arr.ndim == 0 or arr.shape[0] != rows):
        raise PPAError(f"{label}: has {arr.shape[0] if arr.ndim else 0} rows, expected {rows}")
    if finite and arr.dtype.kind == "f" and not np.isfinite(arr).all():
        bad = int(np.size(arr) - np.isfinite(arr).sum())
        raise PPAError(f"{label}: holds {bad} NaN or infinite values")


def _one_line(e: BaseException) -> str:
    return " ".join(str(e).split())
