"""The calibration web app (the only part of calib_app that imports viser).

    from calib_app.app import start_app, create_session_from_files
    app = start_app(Session.open("demo"), port=8080)   # serves at app.url until app.stop()

Modules: ``state`` (nudges, undo / redo), ``render`` (pictures and scene geometry, numpy / cv2), ``engine`` (the one
door to calib_app.retrieval), ``controller`` (a session's state and operations, no viser), ``server`` (``CalibApp``:
the threads and callbacks), ``gui`` (building the panels), ``views`` (drawing them), ``commands`` (what each action
does), ``redraw`` (the ``Redraw`` flags a command returns), ``controls`` (what each control may carry), ``guard``
(connection checks and the message screen; docs/security.md), ``launch`` (sessions from files, serving), ``demo``
(the simulator scene), ``bench``.
Attributes are imported on first use, so ``import calib_app.app.state`` does not pull in viser.
"""

from __future__ import annotations

import importlib
from typing import Any

_EXPORTS = {
    "CalibApp": "calib_app.app.server",
    "SessionController": "calib_app.app.controller",
    "SceneData": "calib_app.app.controller",
    "PoseEditor": "calib_app.app.state",
    "apply_nudge": "calib_app.app.state",
    "start_app": "calib_app.app.launch",
    "serve_forever": "calib_app.app.launch",
    "create_session_from_files": "calib_app.app.launch",
    "create_demo_session": "calib_app.app.demo",
    "benchmark_app": "calib_app.app.bench",
}

__all__ = sorted(_EXPORTS)


def __getattr__(name: str) -> Any:
    if name in _EXPORTS:
        return getattr(importlib.import_module(_EXPORTS[name]), name)
    raise AttributeError(f"module 'calib_app.app' has no attribute {name!r}")
