"""Atomic writes: the target holds the old or the whole new content, and no temp file survives."""

from __future__ import annotations

import pytest

from calib_app.io.atomic import atomic_path, atomic_write_bytes, atomic_write_text


def test_write_replaces_and_leaves_no_temp(tmp_path):
    target = tmp_path / "sub" / "a.txt"
    atomic_write_text(target, "one")
    atomic_write_bytes(target, b"two")
    assert target.read_bytes() == b"two"
    assert [p.name for p in target.parent.iterdir()] == ["a.txt"]


def test_error_keeps_old_content_and_removes_temp(tmp_path):
    target = tmp_path / "a.png"
    target.write_bytes(b"old")
    with pytest.raises(RuntimeError):
        with atomic_path(target) as tmp:
            assert tmp.parent == tmp_path and tmp.suffix == ".png"  # writers that pick a format by suffix work
            tmp.write_bytes(b"half")
            raise RuntimeError("killed half way")
    assert target.read_bytes() == b"old"
    assert [p.name for p in tmp_path.iterdir()] == ["a.png"]


def test_error_on_new_file_creates_nothing(tmp_path):
    with pytest.raises(ValueError):
        with atomic_path(tmp_path / "new.yaml"):
            raise ValueError
    assert list(tmp_path.iterdir()) == []


def test_overwrite_keeps_the_mode(tmp_path):
    import os

    p = tmp_path / "secret.yaml"
    p.write_text("old")
    p.chmod(0o600)
    atomic_write_text(p, "new")
    assert p.read_text() == "new" and os.stat(p).st_mode & 0o777 == 0o600


def test_a_symlink_has_its_target_replaced(tmp_path):
    target = tmp_path / "real" / "calib.yaml"
    target.parent.mkdir()
    target.write_text("old")
    link = tmp_path / "calib.yaml"
    link.symlink_to(target)
    atomic_write_text(link, "new")
    assert link.is_symlink() and target.read_text() == "new" and link.read_text() == "new"
    assert not [p for p in target.parent.iterdir() if p.name.startswith(".")]
