"""``frames.zip``'s index as two arrays: where each frame's JPEG starts, and its size.

:class:`zipfile.ZipFile` keeps one ``ZipInfo`` object per member: about 550 bytes a frame
(55 MB and a second of parsing at 100k frames, ten times that at a million), held as long as
the dataset is open. A dataset's frames are stored (not compressed) members named
``0000000.jpg``, ``0000001.jpg``, ... (:func:`core.data.dataset.write_dataset`), so
:class:`FrameIndex` reads the central directory once into int64 arrays (16 bytes a frame)
and reads a frame with ``os.pread`` (no shared file position: safe from several threads).
A zip this does not understand (compressed members, other names, data before the archive)
is read through :class:`zipfile.ZipFile` as before.
"""

from __future__ import annotations

import os
import struct
import threading
import zipfile
from pathlib import Path

import numpy as np

_CD = struct.Struct("<4s6H3L5H2L")  # central directory file header (46 bytes)
_LOCAL = struct.Struct("<4s5H3L2H")  # local file header (30 bytes)
_NAME_LEN = 11  # "0000000.jpg"


class FrameIndex:
    """Frame ``i``'s JPEG bytes from ``frames.zip`` at ``path`` (see the module docstring)."""

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        self._zip: zipfile.ZipFile | None = None
        self._fd: int | None = None
        self._lock = threading.Lock()
        self._rows: np.ndarray | None = None  # frame j is the archive's frame _rows[j] (a subset)
        try:
            parsed = _parse(self.path)
        except (struct.error, ValueError):  # truncated: let zipfile say what is wrong
            parsed = None
        if parsed is None:  # not a layout we index: the zipfile module reads it
            self._zip = zipfile.ZipFile(self.path)
            self.header_offset = self.size = None
            self.n = len(self._zip.infolist())
        else:
            self.header_offset, self.size = parsed
            self.n = int((self.header_offset >= 0).sum())

    def __len__(self) -> int:
        return self.n

    def take(self, rows: np.ndarray) -> FrameIndex:
        """An index of these frames only: its frame ``j`` is this one's frame ``rows[j]``."""
        out = object.__new__(FrameIndex)
        out.__setstate__(self.__getstate__())
        rows = np.asarray(rows, np.int64)
        out._rows = rows if self._rows is None else self._rows[rows]
        out.n = len(rows)
        return out

    def read(self, i: int) -> bytes:
        """The JPEG bytes of frame ``i`` (``KeyError`` if the archive has no such member)."""
        i = int(i)
        if self._rows is not None:
            if not 0 <= i < len(self._rows):
                raise KeyError(f"frame {i} is outside this subset of {len(self._rows)} frames")
            i = int(self._rows[i])
        if self._zip is not None:
            with self._lock:
                return self._zip.read(f"{i:07d}.jpg")
        assert self.header_offset is not None and self.size is not None
        if not 0 <= i < len(self.header_offset) or self.header_offset[i] < 0:
            raise KeyError(f"there is no item named '{i:07d}.jpg' in the archive")
        if self._fd is None:
            with self._lock:
                if self._fd is None:
                    self._fd = os.open(self.path, os.O_RDONLY)
        at = int(self.header_offset[i])
        head = os.pread(self._fd, _LOCAL.size, at)
        sig, *_, name_len, extra_len = _LOCAL.unpack(head)
        if sig != b"PK\x03\x04":
            raise zipfile.BadZipFile(f"{self.path}: bad local header for frame {i}")
        return os.pread(self._fd, int(self.size[i]), at + _LOCAL.size + name_len + extra_len)

    def __getstate__(self) -> dict:  # a Dataset travels to worker processes: no fd, no lock
        return {"path": self.path, "header_offset": self.header_offset, "size": self.size,
                "n": self.n, "_rows": self._rows, "zipped": self._zip is not None}

    def __setstate__(self, state: dict) -> None:
        zipped = state.pop("zipped")
        self.__dict__.update(state)
        self._fd, self._lock = None, threading.Lock()
        self._zip = zipfile.ZipFile(self.path) if zipped else None

    def close(self) -> None:
        if self._fd is not None:
            os.close(self._fd)
            self._fd = None
        if self._zip is not None:
            self._zip.close()

    def __del__(self) -> None:
        try:
            self.close()
        except Exception:  # noqa: BLE001 - interpreter shutdown
            pass


def _parse(path: Path) -> tuple[np.ndarray, np.ndarray] | None:
    """``(local header offset [n], size [n])`` by frame number, or ``None`` if irregular."""
    with open(path, "rb") as fp:
        endrec = zipfile._EndRecData(fp)  # noqa: SLF001 - CPython's own EOCD/zip64 reader
        if not endrec:
            raise zipfile.BadZipFile(f"{path}: not a zip file")
        size_cd, offset_cd = endrec[zipfile._ECD_SIZE], endrec[zipfile._ECD_OFFSET]  # noqa: SLF001
        n = endrec[zipfile._ECD_ENTRIES_TOTAL]  # noqa: SLF001
        concat = endrec[zipfile._ECD_LOCATION] - size_cd - offset_cd  # noqa: SLF001
        if endrec[zipfile._ECD_SIGNATURE] == zipfile.stringEndArchive64:  # noqa: SLF001
            concat -= zipfile.sizeEndCentDir64 + zipfile.sizeEndCentDir64Locator
        if concat != 0:
            return None
        fp.seek(offset_cd)
        cd = fp.read(size_cd)
    if n == 0:
        return np.zeros(0, np.int64), np.zeros(0, np.int64)
    stride = _CD.size + _NAME_LEN
    if len(cd) == n * stride:  # every entry plain: no extra field, no comment (vectorised)
        rec = np.frombuffer(cd, np.uint8).reshape(n, stride)
        u16 = lambda o: rec[:, o:o + 2].copy().view("<u2")[:, 0].astype(np.int64)  # noqa: E731
        u32 = lambda o: rec[:, o:o + 4].copy().view("<u4")[:, 0].astype(np.int64)  # noqa: E731
        ok = ((rec[:, :4] == np.frombuffer(b"PK\x01\x02", np.uint8)).all()
              and (u16(10) == 0).all() and (u16(28) == _NAME_LEN).all()
              and (u16(30) == 0).all() and (u16(32) == 0).all())
        if not ok:
            return None
        size, comp, offset = u32(24), u32(20), u32(42)
        if (size != comp).any():
            return None
        names = rec[:, _CD.size:]
        return _by_number(names, offset, size, n)
    return _parse_loop(cd, n)


def _parse_loop(cd: bytes, n: int) -> tuple[np.ndarray, np.ndarray] | None:
    """The general central directory, one entry at a time (zip64 extra fields, comments)."""
    names = np.empty((n, _NAME_LEN), np.uint8)
    offset, size = np.empty(n, np.int64), np.empty(n, np.int64)
    at = 0
    for k in range(n):
        (sig, _, _, _, method, _, _, _, comp, usize, name_len, extra_len, comment_len, _, _, _,
         off) = _CD.unpack_from(cd, at)
        if sig != b"PK\x01\x02" or method != 0 or name_len != _NAME_LEN:
            return None
        names[k] = np.frombuffer(cd, np.uint8, _NAME_LEN, at + _CD.size)
        extra = cd[at + _CD.size + name_len: at + _CD.size + name_len + extra_len]
        e = 0
        while e + 4 <= len(extra):  # zip64: the 0xFFFFFFFF fields follow in this order
            tag, ln = struct.unpack_from("<2H", extra, e)
            if tag == 1:
                vals = list(struct.unpack_from(f"<{ln // 8}Q", extra, e + 4))
                if usize == 0xFFFFFFFF:
                    usize = vals.pop(0)
                if comp == 0xFFFFFFFF:
                    comp = vals.pop(0)
                if off == 0xFFFFFFFF:
                    off = vals.pop(0)
            e += 4 + ln
        if comp != usize:
            return None
        offset[k], size[k] = off, usize
        at += _CD.size + name_len + extra_len + comment_len
    return _by_number(names, offset, size, n)


def _by_number(names: np.ndarray, offset: np.ndarray, size: np.ndarray,
               n: int) -> tuple[np.ndarray, np.ndarray] | None:
    """Reorder entries by the frame number in their names ``NNNNNNN.jpg``."""
    digits = names[:, :7].astype(np.int64) - ord("0")
    if (digits < 0).any() or (digits > 9).any() or (names[:, 7:] != np.frombuffer(b".jpg", np.uint8)).any():
        return None
    num = digits @ (10 ** np.arange(6, -1, -1, dtype=np.int64))
    if num.max() >= 10 * max(n, 1) or len(np.unique(num)) != n:
        return None
    m = int(num.max()) + 1
    off_by, size_by = np.full(m, -1, np.int64), np.zeros(m, np.int64)
    off_by[num], size_by[num] = offset, size
    return off_by, size_by
