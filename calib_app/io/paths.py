"""Checking the user's paths before any work, and OS errors as the one-line ``InputError`` (exit code 2).

``require_file`` for an input (missing, a folder, or unreadable: each said so), ``check_output`` for a file to be
written (the extension, not a folder, a parent folder that exists or can be made, and that this user may write
in), ``os_error`` for an ``OSError`` that still happens (a disk that filled up, a permission changed meanwhile).
"""

from __future__ import annotations

import errno
import os
from pathlib import Path

from calib_app.errors import InputError

_WHAT = {errno.EACCES: "permission denied", errno.EPERM: "not permitted", errno.ENOENT: "no such file or folder",
         errno.EISDIR: "is a folder, not a file", errno.ENOTDIR: "a part of the path is a file, not a folder",
         errno.ENOSPC: "no space left on the device", errno.EROFS: "the file system is read-only",
         errno.EEXIST: "already exists", errno.EADDRINUSE: "the address is in use"}


def os_error(e: OSError, path: str | Path | None = None, doing: str | None = None) -> InputError:
    """``e`` as an InputError naming the file (``path`` or the error's own filename) and the cause."""
    what = _WHAT.get(e.errno or -1) or (e.strerror or type(e).__name__).lower()
    where = path if path is not None else e.filename
    return InputError(where, what if doing is None else f"{doing}: {what}")


def require_file(path: str | Path, what: str | None = None) -> Path:
    """``path`` when it is a file this process can read; else InputError saying which of missing / folder /
    unreadable it is (``what`` names the option, e.g. ``--cloud``)."""
    path = Path(path)
    tail = "" if what is None else f" (given as {what})"
    if path.is_dir():
        raise InputError(path, f"is a folder, not a file{tail}")
    if not path.is_file():
        raise InputError(path, f"no such file{tail}")
    try:
        os.close(os.open(path, os.O_RDONLY))
    except OSError as e:
        raise os_error(e, path, f"cannot read it{tail}") from None
    return path


def _nearest_existing(path: Path) -> Path:
    for parent in path.parents:
        if parent.exists():
            return parent
    return Path(".")


def check_output(path: str | Path, suffixes: tuple[str, ...], what: str) -> Path:
    """An output path we may write: the right extension, not a folder, a parent that is (or can be made) a folder
    this user may write in. Missing parent folders are created when writing."""
    path = Path(path)
    if path.suffix.lower() not in suffixes:
        raise InputError(path, f"{what} must end in {' or '.join(suffixes)}")
    if path.is_dir():
        raise InputError(path, f"{what} is a folder; give a file name")
    parent = _nearest_existing(Path(os.path.realpath(path)) if path.is_symlink() else path)
    if not parent.is_dir():
        raise InputError(path, f"cannot create it: {parent} is a file, not a folder")
    if not os.access(parent, os.W_OK | os.X_OK):
        raise InputError(path, f"cannot write it: the folder {parent} is not writable")
    return path
