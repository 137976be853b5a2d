"""The format of a session's ``session.json``: a field-by-field check, and its rebuild from ``history.jsonl``.

``check_state(state, file)`` raises ``InputError`` naming the file and the field (``session.json: runs[2].trace:
expected a path inside the session folder``) for anything a reader of the state would trip on. ``rebuild_state``
makes a state from the history alone (every event is a line there: the create with its inputs, the runs, the
nudges with the resulting T_cam_lidar, accept, save), for a session.json that was lost or damaged; what the
history does not hold (the undo / redo stacks, the viewed iteration) starts afresh, and the intrinsics and the
initial guess / ground truth are read again from the input files by whoever opens the session.
"""

from __future__ import annotations

import copy
import math
import re
from pathlib import PurePosixPath
from typing import Any, Callable

from calib_app.errors import InputError
from calib_app.session_rig import BadRig, apply_view, check_picks, check_rig, make_rig

FORMAT_VERSION = 1
INPUT_KINDS = ("cloud", "image", "intrinsics", "init", "gt")
RUN_ID_RE = re.compile(r"run_\d+")
MATRICES = ("T_init", "T_gt", "T_estimate", "T_current")
EDIT_EVENTS = ("nudge", "set", "undo", "redo", "reset", "estimate")


class _Bad(Exception):
    def __init__(self, where: str, problem: str):
        super().__init__(f"{where}: {problem}")


def _matrix(value: Any, where: str, optional: bool = True) -> None:
    if value is None and optional:
        return
    ok = (isinstance(value, list) and len(value) == 4
          and all(isinstance(r, list) and len(r) == 4 and all(_finite(x) for x in r) for r in value))
    if not ok:
        raise _Bad(where, "expected a finite 4x4 matrix (a list of 4 lists of 4 numbers)")


def _finite(x: Any) -> bool:
    return isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x)


def _typed(value: Any, kind: type | tuple[type, ...], where: str, what: str, optional: bool = False) -> None:
    if value is None and optional:
        return
    if not isinstance(value, kind) or isinstance(value, bool) and kind is not bool:
        raise _Bad(where, f"expected {what}, got {type(value).__name__}")


def _inside(path: Any, where: str) -> None:
    """A path stored relative to the session folder that stays inside it."""
    _typed(path, str, where, "a path")
    p = PurePosixPath(path)
    if p.is_absolute() or ".." in p.parts or not p.parts:
        raise _Bad(where, "expected a path inside the session folder")


def _check_run(run: Any, where: str) -> None:
    _typed(run, dict, where, "an object")
    _typed(run.get("id"), str, f"{where}.id", "a run id")
    if RUN_ID_RE.fullmatch(run["id"]) is None:
        raise _Bad(f"{where}.id", f"expected run_NNN, got {run['id']!r}")
    _inside(run.get("trace"), f"{where}.trace")
    for key in ("method", "schedule"):
        _typed(run.get(key), str, f"{where}.{key}", "a name")
    _matrix(run.get("T_cam_lidar"), f"{where}.T_cam_lidar", optional=False)


def _check_camera(cam: Any, where: str) -> None:
    if cam is None:
        return
    _typed(cam, dict, where, "an object")
    for key in ("width", "height"):
        _typed(cam.get(key), int, f"{where}.{key}", "a whole number")
    K = cam.get("K")
    if not (isinstance(K, list) and len(K) == 3 and all(isinstance(r, list) and len(r) == 3
                                                        and all(_finite(x) for x in r) for r in K)):
        raise _Bad(f"{where}.K", "expected a finite 3x3 matrix")


_SECTIONS: dict[str, Callable[[Any, str], None]] = {
    "name": lambda v, w: _typed(v, str, w, "a name"),
    "inputs": lambda v, w: _check_inputs(v, w),
    "camera": _check_camera,
    "method": lambda v, w: _typed(v, str, w, "a method name"),
    "schedule": lambda v, w: _typed(v, str, w, "a schedule name"),
    "runs": lambda v, w: _check_list(v, w, _check_run),
    "view": lambda v, w: _check_view(v, w),
    "undo": lambda v, w: _check_list(v, w, lambda m, where: _matrix(m, where, optional=False)),
    "redo": lambda v, w: _check_list(v, w, lambda m, where: _matrix(m, where, optional=False)),
    "accepted": lambda v, w: _check_stamped(v, w),
    "saved": lambda v, w: _check_stamped(v, w, "path"),
    "repeatability": lambda v, w: _check_stamped(v, w),
    "extra": lambda v, w: _typed(v, dict, w, "an object"),
    "rig": lambda v, w: _check_rig(v, w),
}


def _check_rig(rig: Any, where: str) -> None:
    """A session of many frames and cameras (calib_app.session_rig); None for a one-image session."""
    if rig is None:
        return
    try:
        check_rig(rig, where)
    except BadRig as e:
        raise _Bad(where, str(e).removeprefix(f"{where}: ")) from None


def _check_inputs(inputs: Any, where: str) -> None:
    _typed(inputs, dict, where, "an object")
    for kind, path in inputs.items():
        if kind not in INPUT_KINDS:
            raise _Bad(f"{where}.{kind}", f"unknown input; expected one of {', '.join(INPUT_KINDS)}")
        _typed(path, str, f"{where}.{kind}", "a file path")


def _check_list(value: Any, where: str, each: Callable[[Any, str], None]) -> None:
    _typed(value, list, where, "a list")
    for i, item in enumerate(value):
        each(item, f"{where}[{i}]")


def _check_view(view: Any, where: str) -> None:
    _typed(view, dict, where, "an object")
    _typed(view.get("run"), str, f"{where}.run", "a run id or null", optional=True)
    it = view.get("iteration", 0)
    if not isinstance(it, int) or isinstance(it, bool) or it < 0:
        raise _Bad(f"{where}.iteration", f"expected a whole number >= 0, got {it!r}")


def _check_stamped(value: Any, where: str, *keys: str) -> None:
    if value is None:
        return
    _typed(value, dict, where, "an object or null")
    _matrix(value.get("T_cam_lidar"), f"{where}.T_cam_lidar", optional=where == "saved")
    for key in ("time", *keys):
        _typed(value.get(key), str, f"{where}.{key}", "text")


def check_state(state: Any, file: Any) -> dict[str, Any]:
    """``state`` when it is a session state of this format, field by field; else InputError naming ``file``."""
    if not isinstance(state, dict):
        raise InputError(file, f"not a calib_app session (expected an object, got {type(state).__name__})")
    if state.get("format") != FORMAT_VERSION:
        raise InputError(file, f"not a calib_app session (format {state.get('format')!r}, expected {FORMAT_VERSION})")
    try:
        for key in MATRICES:
            _matrix(state.get(key), key)
        for key, check in _SECTIONS.items():
            if key in state:
                check(state[key], key)
    except _Bad as e:
        raise InputError(file, str(e)) from None
    return state


def rebuild_state(name: str, history: list[dict[str, Any]], default: dict[str, Any]) -> dict[str, Any]:
    """A state for session ``name`` from its history events (oldest first), on top of ``default`` (a fresh state);
    ValueError when the history has no ``create`` event to start from. A session of several frames and cameras
    comes back whole from its ``rig`` event (every view's files, intrinsics and motion): each camera with its own
    events and picks, showing the last view shown. (An older rig event without the views brings back the first
    view with its first camera's events only.)"""
    creates = [e for e in history if e.get("event") == "create" and isinstance(e.get("inputs"), dict)]
    if not creates:
        raise ValueError("its history has no create event")
    state = default
    first = creates[0]
    state["inputs"] = {k: v for k, v in first["inputs"].items() if k in INPUT_KINDS and isinstance(v, str)}
    for key in ("method", "schedule"):
        if isinstance(first.get(key), str):
            state[key] = first[key]
    state["created"] = str(first.get("time", state["created"]))
    rig = next((e for e in history if e.get("event") == "rig" and isinstance(e.get("cameras"), list)), None)
    if rig is not None and _rebuild_rig(state, rig, history):
        state["extra"]["rebuilt_from_history"] = True
        return state
    camera = rig["cameras"][0] if rig and rig["cameras"] else None  # a rig session comes back as its first view
    for e in history:
        if camera is None or e.get("camera") in (None, camera):
            _replay(state, e)
    state["extra"]["rebuilt_from_history"] = True
    return state


def _rebuild_rig(state: dict[str, Any], event: dict[str, Any], history: list[dict[str, Any]]) -> bool:
    """The rig section from a ``rig`` event that holds the views, each camera's events replayed on its own
    fields; False (state untouched) when the event lacks them or they do not check."""
    cameras, views, T_inits = event.get("cameras"), event.get("views"), event.get("T_inits") or {}
    if not isinstance(views, list) or not isinstance(T_inits, dict):
        return False
    method, schedule = str(event.get("method", state["method"])), str(event.get("schedule", state["schedule"]))
    try:
        rig = make_rig(views, cameras, {c: T_inits.get(c) for c in cameras}, method, schedule)
        names = [f["name"] for f in views]
        for e in history:
            cam = e.get("camera")
            if cam not in rig["per_camera"]:
                continue
            _replay(rig["per_camera"][cam], e)
            _replay_pick(rig["per_camera"][cam]["picks"], e, names)
            if e.get("event") == "show" and e.get("frame") in names and cam in views[names.index(e["frame"])]["views"]:
                rig["frame"], rig["camera"] = names.index(e["frame"]), cam
        check_rig(rig)
    except (BadRig, ValueError, TypeError, KeyError, AttributeError, StopIteration):
        return False
    state["rig"] = rig
    state.update(copy.deepcopy(rig["per_camera"][rig["camera"]]))
    apply_view(state)
    return True


def _replay_pick(picks: list[dict[str, Any]], e: dict[str, Any], frames: list[str]) -> None:
    pick = {"frame": e.get("frame"), "uv": e.get("uv"), "xyz": e.get("xyz")}
    try:
        check_picks([pick], "pick", frames)
    except BadRig:
        return
    if e.get("event") == "pick":
        picks.append(pick)
    elif e.get("event") == "unpick" and pick in picks:
        picks.remove(pick)


def _replay(state: dict[str, Any], e: dict[str, Any]) -> None:
    event, T = e.get("event"), e.get("T_cam_lidar")
    try:
        _matrix(T, "T_cam_lidar")
    except _Bad:
        T = None
    if event == "run" and isinstance(e.get("run"), str) and RUN_ID_RE.fullmatch(e["run"]) and T is not None:
        run = {"id": e["run"], "trace": f"traces/{e['run']}.npz", "method": str(e.get("method", "?")),
               "schedule": str(e.get("schedule", "?")), "T_cam_lidar": T, "time": str(e.get("time", "")),
               "seconds": float(e.get("seconds", 0.0)) if _finite(e.get("seconds", 0.0)) else 0.0,
               "n_iterations": int(e["n_iterations"]) if isinstance(e.get("n_iterations"), int) else 0}
        state["runs"] = [r for r in state["runs"] if r["id"] != run["id"]] + [run]
        state["T_estimate"] = T
        state["method"], state["schedule"] = run["method"], run["schedule"]
        state["view"] = {"run": run["id"], "iteration": 0}
    elif event in EDIT_EVENTS and T is not None:
        state["T_current"] = T
    elif event == "accept" and T is not None:
        state["accepted"] = {"T_cam_lidar": T, "time": str(e.get("time", ""))}
    elif event == "save" and isinstance(e.get("path"), str):
        state["saved"] = {"path": e["path"], "time": str(e.get("time", "")), "T_cam_lidar": T}
