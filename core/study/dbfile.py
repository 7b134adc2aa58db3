"""A new SQLite study database is made whole or not at all (issue #29: a full disk at
``ppa study serve`` start used to leave an empty ``responses.sqlite`` behind)."""

from __future__ import annotations

import os
from collections.abc import Callable
from contextlib import suppress


def new_sqlite_path(url: str) -> str | None:
    """The SQLite file that opening ``url`` would create (``None``: in memory, a ``file:``
    URI, or a file that exists)."""
    path = url.removeprefix("sqlite:///")
    if path in ("", ":memory:") or path.startswith("file:") or os.path.exists(path):
        return None
    return path


def create_whole(path: str, make: Callable[[str], None]) -> None:
    """Create ``path`` atomically: ``make(tmp)`` writes the database into ``PATH.new-PID``
    (and closes it), which is fsynced and then linked to ``path``.

    Any failure of ``make`` (a full disk, ``EFBIG`` under a file-size limit) removes the temp
    file and raises :class:`core.study.storage.StorageError` naming ``path``: nothing half-made
    is left for the next start to take as a study database. Two servers creating it at once:
    the first link wins (``os.link`` never replaces a file) and the other opens that one.
    """
    from core.study.storage import StorageError

    tmp = f"{path}.new-{os.getpid()}"
    try:
        for stale in (tmp, tmp + "-wal", tmp + "-shm", tmp + "-journal"):
            with suppress(FileNotFoundError):
                os.unlink(stale)  # a crashed start of this very pid, long ago
        make(tmp)
        with open(tmp, "rb+") as f:
            os.fsync(f.fileno())
        with suppress(FileExistsError):
            os.link(tmp, path)
    except Exception as e:
        cause = e.__cause__ if isinstance(e, StorageError) and e.__cause__ else e
        reason = cause.strerror if isinstance(cause, OSError) and cause.strerror else cause
        raise StorageError(f"cannot create study database {path}: {reason} (is the disk full?); "
                           "nothing was written") from e
    finally:
        for f in (tmp, tmp + "-wal", tmp + "-shm", tmp + "-journal"):
            with suppress(FileNotFoundError):
                os.unlink(f)
