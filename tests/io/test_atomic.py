"""Tests of atomic file writing: nothing half-written, nothing left behind."""
import os
import sys

import numpy as np
import pytest

from piezohybrid.errors import PiezoTypeError, PiezoValueError
from piezohybrid.io.atomic import atomic_path, atomic_write_bytes, atomic_write_text


class Boom(RuntimeError):
    pass


def test_write_text_and_bytes_round_trip(tmp_path):
    text = "line 1\r\nline 2\n\u00b5m \u2713\n"
    p = atomic_write_text(tmp_path / "a.txt", text)
    assert p == tmp_path / "a.txt"
    with open(p, encoding="utf-8", newline="") as fh:
        assert fh.read() == text  # no newline translation
    data = bytes(range(256)) * 3
    atomic_write_bytes(tmp_path / "b.bin", data)
    assert (tmp_path / "b.bin").read_bytes() == data
    atomic_write_bytes(str(tmp_path / "c.bin"), memoryview(b"xyz"))
    assert (tmp_path / "c.bin").read_bytes() == b"xyz"
    assert sorted(os.listdir(tmp_path)) == ["a.txt", "b.bin", "c.bin"]


def test_parent_directories_are_created(tmp_path):
    target = tmp_path / "x" / "y" / "z.txt"
    atomic_write_text(target, "hello")
    assert target.read_text() == "hello"


def test_existing_target_is_replaced_on_success(tmp_path):
    target = tmp_path / "t.txt"
    target.write_text("old")
    atomic_write_text(target, "new")
    assert target.read_text() == "new"
    assert os.listdir(tmp_path) == ["t.txt"]


def test_exception_inside_atomic_path_leaves_neither_target_nor_temp(tmp_path):
    target = tmp_path / "out.dat"
    seen = {}
    with pytest.raises(Boom):
        with atomic_path(target) as tmp:
            seen["tmp"] = tmp
            assert tmp.parent == tmp_path and tmp != target
            tmp.write_bytes(b"half a file")
            raise Boom("interrupted")
    assert not target.exists()
    assert not seen["tmp"].exists()
    assert os.listdir(tmp_path) == []


def test_exception_keeps_the_old_target_intact(tmp_path):
    target = tmp_path / "keep.txt"
    target.write_text("precious")
    with pytest.raises(Boom):
        with atomic_path(target) as tmp:
            tmp.write_text("partial")
            raise Boom()
    assert target.read_text() == "precious"
    assert os.listdir(tmp_path) == ["keep.txt"]


def test_keyboard_interrupt_also_cleans_up(tmp_path):
    target = tmp_path / "k.txt"
    with pytest.raises(KeyboardInterrupt):
        with atomic_path(target) as tmp:
            tmp.write_text("x")
            raise KeyboardInterrupt
    assert os.listdir(tmp_path) == []


def test_target_is_not_created_until_the_block_ends(tmp_path):
    target = tmp_path / "late.txt"
    with atomic_path(target) as tmp:
        tmp.write_text("content")
        assert not target.exists()
    assert target.read_text() == "content"
    assert os.listdir(tmp_path) == ["late.txt"]


def test_default_suffix_follows_the_target_so_numpy_does_not_append(tmp_path):
    target = tmp_path / "arr.npy"
    values = np.arange(5.0)
    with atomic_path(target) as tmp:
        assert tmp.name.endswith(".npy")
        np.save(tmp, values)
    np.testing.assert_array_equal(np.load(target, allow_pickle=False), values)
    assert os.listdir(tmp_path) == ["arr.npy"]


def test_explicit_suffix(tmp_path):
    with atomic_path(tmp_path / "f", suffix=".part") as tmp:
        assert tmp.name.endswith(".part")
        tmp.write_text("1")
    assert (tmp_path / "f").read_text() == "1"


def test_library_that_removes_the_temp_file_is_an_error(tmp_path):
    with pytest.raises(FileNotFoundError):
        with atomic_path(tmp_path / "gone.txt") as tmp:
            os.unlink(tmp)
    assert os.listdir(tmp_path) == []


@pytest.mark.skipif(sys.platform == "win32", reason="POSIX permission bits")
def test_new_file_permissions_follow_the_umask_and_replacement_keeps_the_mode(tmp_path):
    old = os.umask(0o022)
    try:
        target = tmp_path / "perm.txt"
        atomic_write_text(target, "a")
        assert target.stat().st_mode & 0o777 == 0o644
        os.chmod(target, 0o600)
        atomic_write_text(target, "b")
        assert target.stat().st_mode & 0o777 == 0o600
    finally:
        os.umask(old)


def test_argument_validation(tmp_path):
    with pytest.raises(PiezoTypeError, match="text"):
        atomic_write_text(tmp_path / "a", b"bytes")
    with pytest.raises(PiezoTypeError, match="data"):
        atomic_write_bytes(tmp_path / "a", "text")
    with pytest.raises(PiezoTypeError, match="path"):
        atomic_write_text(123, "x")
    with pytest.raises(PiezoValueError, match="path"):
        atomic_write_text(tmp_path, "x")  # an existing directory
    with pytest.raises(PiezoValueError, match="suffix"):
        with atomic_path(tmp_path / "a", suffix="/evil"):
            pass
    assert os.listdir(tmp_path) == []
