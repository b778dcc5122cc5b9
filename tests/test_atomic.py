"""The one atomic-write helper."""

from __future__ import annotations

import os

import pytest

from fdm.atomic import atomic_write, atomic_write_text
from uav_errors import UsageError


def test_replaces_whole_file_with_the_usual_mode(tmp_path):
    target = tmp_path / "a.txt"
    target.write_text("old")
    assert atomic_write_text(target, "new\n") == target
    assert target.read_text() == "new\n"
    umask = os.umask(0)
    os.umask(umask)
    assert target.stat().st_mode & 0o777 == 0o666 & ~umask
    assert [p.name for p in tmp_path.iterdir()] == ["a.txt"]


def test_a_failing_writer_leaves_the_old_file_and_no_temp(tmp_path):
    target = tmp_path / "b.bin"
    target.write_bytes(b"keep")

    def boom(fh):
        fh.write(b"half")
        raise RuntimeError("disk on fire")

    with pytest.raises(RuntimeError, match="disk on fire"):
        atomic_write(target, boom)
    assert target.read_bytes() == b"keep"
    assert [p.name for p in tmp_path.iterdir()] == ["b.bin"]


def test_missing_folder_is_a_usage_error_unless_asked_to_create_it(tmp_path):
    with pytest.raises(UsageError, match="does not exist"):
        atomic_write_text(tmp_path / "no" / "c.txt", "x")
    atomic_write_text(tmp_path / "yes" / "c.txt", "x", make_parents=True)
    assert (tmp_path / "yes" / "c.txt").read_text() == "x"
