"""atomic_io: the target is replaced whole or left as it was."""

import os

import pytest

from clutter_search.atomic_io import atomic_path, atomic_write


def test_atomic_write_replaces_and_keeps_mode(tmp_path):
    target = tmp_path / "a.xml"
    target.write_text("old")
    os.chmod(target, 0o600)
    atomic_write(target, "néw")
    assert target.read_text(encoding="utf-8") == "néw"
    assert target.stat().st_mode & 0o777 == 0o600
    assert [p.name for p in tmp_path.iterdir()] == ["a.xml"]


def test_failed_write_leaves_target_and_no_temporary(tmp_path):
    target = tmp_path / "a.bin"
    target.write_bytes(b"old")
    with pytest.raises(RuntimeError, match="disk full"), atomic_path(target) as tmp:
        tmp.write_bytes(b"half")
        raise RuntimeError("disk full")
    assert target.read_bytes() == b"old"
    assert [p.name for p in tmp_path.iterdir()] == ["a.bin"]


def test_temporary_keeps_the_extension_writers_read(tmp_path):
    with atomic_path(tmp_path / "t.png") as tmp:
        assert tmp.suffix == ".png" and tmp.parent == tmp_path
        tmp.write_bytes(b"x")
    assert (tmp_path / "t.png").read_bytes() == b"x"
