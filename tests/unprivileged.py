"""Running the ``calib-app`` command as an unprivileged user, so that permission checks bite even when the tests
run as root (as in CI containers): a forked child drops to ``nobody`` (uid/gid 65534) with ``os.setuid`` and runs
``calib_app.cli.main`` in-process. The interpreter and every module the command needs are already loaded in the
parent (a root-owned Python installation may not be readable by ``nobody``), so the caller runs the command once
as itself first (``warm``). Without root the child keeps the user, whom the same 0600 / 0555 modes lock out.
"""

from __future__ import annotations

import importlib
import os
import pkgutil
import shutil
import sys
import tempfile
from contextlib import contextmanager
from pathlib import Path
from typing import Iterator

NOBODY = 65534


def as_root() -> bool:
    return os.geteuid() == 0


@contextmanager
def shared_dir() -> Iterator[Path]:
    """A temporary folder that ``nobody`` can enter (pytest's tmp_path lies under a 0700 folder)."""
    d = Path(tempfile.mkdtemp(prefix="calib-app-unpriv-"))
    os.chmod(d, 0o755)
    try:
        yield d
    finally:
        for p in d.rglob("*"):
            if p.is_dir() and not p.is_symlink():
                os.chmod(p, 0o755)
        shutil.rmtree(d, ignore_errors=True)


def preload_package() -> int:
    """Import every module of calib_app (but ``__main__``) in this process, so a forked child that has dropped to
    ``nobody`` never needs to read one (the commands import theirs lazily, and a checkout in an owner-only folder is
    unreadable to ``nobody``). Returns how many were loaded."""
    import calib_app

    names = [m.name for m in pkgutil.walk_packages(calib_app.__path__, "calib_app.")
             if not m.name.endswith("__main__")]
    for name in names:
        importlib.import_module(name)
    return len(names)


def world_readable(*paths: Path) -> None:
    for p in paths:
        os.chmod(p, 0o755 if p.is_dir() else 0o644)


def run_cli(argv: list[str], cwd: Path | None = None) -> tuple[int, str, str]:
    """(exit code, stdout, stderr) of ``calib-app argv`` in a forked child running as ``nobody`` (when root)."""
    with tempfile.TemporaryFile() as out, tempfile.TemporaryFile() as err:
        pid = os.fork()
        if pid == 0:  # the child: never returns into pytest
            _child(argv, cwd, out.fileno(), err.fileno())
        _, status = os.waitpid(pid, 0)
        out.seek(0)
        err.seek(0)
        return (os.waitstatus_to_exitcode(status), out.read().decode(errors="replace"),
                err.read().decode(errors="replace"))


def _child(argv: list[str], cwd: Path | None, out: int, err: int) -> None:
    code = 70
    try:
        os.dup2(out, 1)
        os.dup2(err, 2)
        sys.stdout = open(1, "w", closefd=False)  # pytest replaced the Python-level streams with its captures
        sys.stderr = open(2, "w", closefd=False)
        if as_root():
            os.setgroups([])
            os.setgid(NOBODY)
            os.setuid(NOBODY)
        os.environ["HOME"] = str(cwd or tempfile.gettempdir())
        if cwd is not None:
            os.chdir(cwd)
        from calib_app.cli import main

        code = main(argv)
        sys.stdout.flush()
        sys.stderr.flush()
    except BaseException as e:  # report anything, exit anyway
        os.write(2, f"child failed: {type(e).__name__}: {e}\n".encode())
    finally:
        os._exit(code)


def locked(path: Path) -> Path:
    """``path`` made unreadable (a file: 0000) or unwritable (a folder: 0555) for ``nobody`` (and for its owner
    when not root)."""
    os.chmod(path, 0o555 if path.is_dir() else 0o000)
    return path
