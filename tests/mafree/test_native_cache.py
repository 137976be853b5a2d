"""The compiled kernel's cache is trusted only when private: a library another user could have written (or one
whose content does not match the hash recorded at build time) is never loaded. Shown with a library whose
constructor would leave a marker file the moment it was loaded."""

from __future__ import annotations

import os
import shutil
import subprocess
from pathlib import Path

import pytest

from calib_app.mafree import native

pytestmark = pytest.mark.skipif(shutil.which("cc") is None, reason="no C compiler here: nothing is compiled")

EVIL = r"""
#include <stdio.h>
__attribute__((constructor)) static void planted(void) {
    FILE *f = fopen("%s", "w");
    if (f) { fputs("the planted library ran", f); fclose(f); }
}
long project_scatter_mean(void) { return 0; }
long cull_box(void) { return 0; }
"""


@pytest.fixture
def cache(tmp_path, monkeypatch):
    monkeypatch.setenv("CALIB_APP_CACHE", str(tmp_path / "cache"))
    monkeypatch.setattr(native, "_state", {})  # as in a fresh process
    return tmp_path / "cache"


def plant(tmp_path: Path, marker: Path, *, mode: int = 0o700, record_hash: bool = True) -> Path:
    """The planted library at the cache's expected name (and, when ``record_hash``, its matching .sha256)."""
    target = native.library_path()
    target.parent.mkdir(mode=0o700, parents=True, exist_ok=True)
    src = tmp_path / "evil.c"
    src.write_text(EVIL % marker)
    subprocess.run(["cc", "-shared", "-fPIC", "-o", str(target), str(src)], check=True, capture_output=True)
    if record_hash:
        target.with_suffix(".sha256").write_text(native._file_sha256(target) + "\n")
        target.with_suffix(".sha256").chmod(0o600)
    target.chmod(mode)
    return target


def loads_real_kernel() -> bool:
    lib = native.library()
    return lib is not None and hasattr(lib, "project_scatter_mean")


def test_a_group_or_world_writable_library_is_refused_and_rebuilt(cache, tmp_path, caplog) -> None:
    marker = tmp_path / "ran"
    target = plant(tmp_path, marker, mode=0o777)
    with caplog.at_level("WARNING", logger="calib_app"):
        assert loads_real_kernel()
    assert not marker.exists()
    assert any("writable by group or others" in r.getMessage() for r in caplog.records)
    assert target.stat().st_mode & 0o077 == 0  # the rebuilt one is private


def test_a_library_whose_content_does_not_match_its_hash_is_refused(cache, tmp_path, caplog) -> None:
    marker = tmp_path / "ran"
    target = plant(tmp_path, marker)
    target.with_suffix(".sha256").write_text("0" * 64 + "\n")
    with caplog.at_level("WARNING", logger="calib_app"):
        assert loads_real_kernel()
    assert not marker.exists() and any("does not match" in r.getMessage() for r in caplog.records)
    plant(tmp_path, marker, record_hash=False)  # a library with no hash beside it: rebuilt, never loaded
    target.with_suffix(".sha256").unlink()
    native._state.clear()
    assert loads_real_kernel() and not marker.exists()


@pytest.mark.skipif(os.geteuid() != 0, reason="giving a file to another user needs root")
def test_a_library_owned_by_another_user_is_refused(cache, tmp_path, caplog) -> None:
    marker = tmp_path / "ran"
    target = plant(tmp_path, marker)
    os.chown(target, 65534, 65534)
    with caplog.at_level("WARNING", logger="calib_app"):
        assert loads_real_kernel()
    assert not marker.exists() and any("owned by uid 65534" in r.getMessage() for r in caplog.records)


def test_a_shared_cache_folder_is_not_used(cache, tmp_path, caplog) -> None:
    marker = tmp_path / "ran"
    target = plant(tmp_path, marker)
    cache.chmod(0o777)  # anyone may write here: nothing in it is trusted, the build goes elsewhere
    with caplog.at_level("WARNING", logger="calib_app"):
        assert loads_real_kernel()
    assert not marker.exists() and any("private temporary folder" in r.getMessage() for r in caplog.records)
    assert target.is_file()  # left alone


def test_a_fresh_cache_is_private_with_the_hash_beside_the_library(cache) -> None:
    assert loads_real_kernel()
    assert cache.stat().st_mode & 0o777 == 0o700
    lib = native.library_path()
    assert lib.with_suffix(".sha256").read_text().strip() == native._file_sha256(lib)
