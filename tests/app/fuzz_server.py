"""The app's server for the fuzz test, in its own process, recording every file it opens or changes.

    python tests/app/fuzz_server.py SESSIONS_ROOT NAME INFO_JSON ACCESS_LOG

Opens session NAME, starts the app on a free port of 127.0.0.1, writes INFO_JSON ({"port", "controls": {uuid:
{"type", "options" | "min"/"max"}}}) and then logs one line per file event (Python's audit hooks: open, rename,
remove, mkdir, link, chmod, copy) as ``EVENT<TAB>MODE<TAB>PATH`` until SIGTERM, when it stops the app cleanly.
"""

from __future__ import annotations

import json
import mimetypes
import os
import signal
import sys
import threading
from pathlib import Path

EVENTS = {"open", "os.rename", "os.remove", "os.mkdir", "os.link", "os.symlink", "os.chmod", "os.truncate",
          "shutil.copyfile", "shutil.rmtree", "os.rmdir"}
_WRITE_FLAGS = os.O_WRONLY | os.O_RDWR | os.O_CREAT | os.O_TRUNC | os.O_APPEND


def _mode(event: str, args: tuple) -> str:
    if event != "open":
        return "w"
    mode, flags = (args[1] if len(args) > 1 else None), (args[2] if len(args) > 2 else 0)
    if isinstance(mode, str):
        return "w" if any(c in mode for c in "wax+") else "r"
    return "w" if isinstance(flags, int) and flags & _WRITE_FLAGS else "r"


def install_recorder(log_path: str) -> None:
    log = open(log_path, "w", buffering=1)
    lock = threading.Lock()

    def hook(event: str, args: tuple) -> None:
        if event not in EVENTS or not args or isinstance(args[0], int):
            return
        paths = [a for a in args[:2] if isinstance(a, (str, bytes, os.PathLike))]
        with lock:
            for p in paths[: 2 if event in ("os.rename", "os.link", "shutil.copyfile") else 1]:
                log.write(f"{event}\t{_mode(event, args)}\t{os.fsdecode(p)}\n")

    sys.addaudithook(hook)


def controls_info(app) -> dict:
    out = {}
    for uuid, h in app.server.gui._gui_input_handle_from_uuid.items():
        entry = {"type": type(h).__name__}
        if hasattr(h, "options"):
            entry["options"] = list(h.options)
        for key in ("min", "max"):
            if hasattr(h, key):
                entry[key] = getattr(h, key)
        out[uuid] = entry
    return out


def main(root: str, name: str, info_path: str, log_path: str) -> int:
    from calib_app.app.controller import SessionController
    from calib_app.app.launch import limit_blas_threads
    from calib_app.app.server import CalibApp
    from calib_app.sessions import Session

    limit_blas_threads(1)
    session = Session.open(name, root)
    session.claim()
    app = CalibApp(SessionController.open(session), host="127.0.0.1", port=0, sessions_root=root)
    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    mimetypes.init()  # the standard library reads /etc/mime.types once, for a file download's type
    tmp = Path(info_path).with_suffix(".tmp")
    tmp.write_text(json.dumps({"port": app.port, "controls": controls_info(app)}))
    install_recorder(log_path)
    os.replace(tmp, info_path)
    while not stop.wait(0.2):
        pass
    app.stop()
    return 0


if __name__ == "__main__":
    sys.exit(main(*sys.argv[1:5]))
