"""frames.zip's compact index reads what zipfile reads, for each layout it meets."""

from __future__ import annotations

import pickle
import zipfile
from pathlib import Path

import pytest

from core.data.frames import FrameIndex


def _write(path: Path, n: int, **member) -> dict[int, bytes]:
    frames = {i: bytes([i % 251]) * (10 + 7 * i) for i in range(n)}
    with zipfile.ZipFile(path, "w", compression=member.pop("compression", zipfile.ZIP_STORED)) as zf:
        for i in (reversed(range(n)) if member.pop("reverse", False) else range(n)):
            info = zipfile.ZipInfo(f"{i:07d}.jpg", date_time=(1980, 1, 1, 0, 0, 0))
            for k, v in member.items():
                setattr(info, k, v)
            zf.writestr(info, frames[i])
    return frames


@pytest.mark.parametrize("layout, indexed", [
    ({}, True),  # what write_dataset writes: the vectorised path
    ({"reverse": True}, True),  # members in another order
    ({"comment": b"c"}, True),  # an entry comment: the one-at-a-time path
    ({"compress_type": zipfile.ZIP_DEFLATED}, False),  # compressed: read by zipfile
])
def test_frame_index_reads_what_zipfile_reads(tmp_path: Path, layout: dict, indexed: bool) -> None:
    frames = _write(tmp_path / "frames.zip", 40, **layout)
    fi = FrameIndex(tmp_path / "frames.zip")
    assert len(fi) == 40 and (fi._zip is None) == indexed
    for i, data in frames.items():
        assert fi.read(i) == data
    assert pickle.loads(pickle.dumps(fi)).read(7) == frames[7]
    with pytest.raises(KeyError):
        fi.read(40)


def test_other_names_go_through_zipfile(tmp_path: Path) -> None:
    with zipfile.ZipFile(tmp_path / "frames.zip", "w") as zf:
        zf.writestr("0000000.jpg", b"a")
        zf.writestr("readme.txt", b"b")
    fi = FrameIndex(tmp_path / "frames.zip")
    assert fi._zip is not None and fi.read(0) == b"a" and len(fi) == 2


def test_a_truncated_archive_is_refused(tmp_path: Path) -> None:
    _write(tmp_path / "frames.zip", 5)
    (tmp_path / "bad.zip").write_bytes((tmp_path / "frames.zip").read_bytes()[:-30])
    with pytest.raises(zipfile.BadZipFile):
        FrameIndex(tmp_path / "bad.zip")


@pytest.mark.parametrize("layout", [{}, {"compress_type": zipfile.ZIP_DEFLATED}])
def test_a_subset_reads_its_rows_frames(tmp_path: Path, layout: dict) -> None:
    frames = _write(tmp_path / "frames.zip", 30, **layout)
    part = FrameIndex(tmp_path / "frames.zip").take([3, 9, 20, 29]).take([1, 3])  # rows 9 and 29
    assert len(part) == 2 and part.read(0) == frames[9] and part.read(1) == frames[29]
    assert pickle.loads(pickle.dumps(part)).read(1) == frames[29]
    with pytest.raises(KeyError):
        part.read(2)
