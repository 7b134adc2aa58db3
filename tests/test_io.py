"""core.io: atomic writes leave whole files with the modes a plain open()/mkdir() gives."""

from __future__ import annotations

import os
import stat

import pytest

from core.io import atomic_dir, atomic_write_bytes, atomic_write_json, atomic_write_text


@pytest.fixture(params=[0o022, 0o077])
def umask(request):
    old = os.umask(request.param)
    try:
        yield request.param
    finally:
        os.umask(old)


def _mode(p) -> int:
    return stat.S_IMODE(os.stat(p).st_mode)


def test_written_files_have_the_mode_open_would_give(tmp_path, umask) -> None:
    plain = tmp_path / "plain.txt"
    with open(plain, "w") as f:
        f.write("x")
    for name, write in [("b.bin", lambda p: atomic_write_bytes(p, b"\x00\x01")),
                        ("t.txt", lambda p: atomic_write_text(p, "é")),
                        ("j.json", lambda p: atomic_write_json(p, {"b": 1, "a": [2]}))]:
        write(tmp_path / name)
        assert _mode(tmp_path / name) == _mode(plain) == 0o666 & ~umask, name
    assert (tmp_path / "t.txt").read_bytes() == "é".encode()
    assert (tmp_path / "j.json").read_text() == '{\n  "a": [\n    2\n  ],\n  "b": 1\n}\n'
    assert sorted(p.name for p in tmp_path.iterdir()) == ["b.bin", "j.json", "plain.txt", "t.txt"]


def test_atomic_dir_has_the_mode_mkdir_would_give(tmp_path, umask) -> None:
    (tmp_path / "plain").mkdir()
    with atomic_dir(tmp_path / "run") as d:
        (d / "f").write_text("1")
    assert _mode(tmp_path / "run") == _mode(tmp_path / "plain") == 0o777 & ~umask
    assert (tmp_path / "run" / "f").read_text() == "1"


def test_failed_write_leaves_the_old_file_and_no_temporary(tmp_path, monkeypatch) -> None:
    p = tmp_path / "card.json"
    atomic_write_text(p, "old")

    def boom(_fd: int) -> None:
        raise RuntimeError("boom")

    monkeypatch.setattr(os, "fsync", boom)  # fails after the bytes went to the temporary file
    with pytest.raises(RuntimeError, match="boom"):
        atomic_write_text(p, "new")
    with pytest.raises(RuntimeError, match="boom"), atomic_dir(tmp_path / "d"):
        raise RuntimeError("boom")
    assert p.read_text() == "old" and [q.name for q in tmp_path.iterdir()] == ["card.json"]
