"""Sessions of many frames and several cameras: which (frame, camera) view a session shows, and each camera's own
state, in plain dicts (no viser).

A rig session's ``session.json`` has a ``rig`` section::

    rig: {"cameras": [NAME, ...], "frames": [{"name", "cloud", "views": {CAMERA: VIEW}}, ...],
          "frame": 0, "camera": NAME,               # the view being shown
          "per_camera": {CAMERA: {T_init, T_estimate, T_current, undo, redo, runs, view, accepted, saved,
                                  repeatability, method, schedule, picks}}}
    VIEW: {"image": path, "intrinsics": path, "camera": PinholeCamera.to_dict(), "T_gt": 4x4 or null,
           "motion": 4x4 or null}                   # motion: LiDAR at scan time -> LiDAR at image time

The top-level fields of the state always describe the shown view: ``inputs`` (its cloud, image and intrinsics),
``camera``, ``T_gt`` and the shown camera's own fields (``CAMERA_KEYS``), so everything written for a one-image
session (the controller, Save, the history) works unchanged on the shown camera. ``show(state, frame, camera)``
moves the shown camera's fields into ``per_camera`` and the new camera's out of it. Each camera has one extrinsic
for all frames (the rig's static T_cam_lidar): the points of each view are moved to its image time by ``motion``.
``picks`` are the camera's picked 2D-3D pairs: [{"frame": name, "uv": [u, v], "xyz": [x, y, z]}].
"""

from __future__ import annotations

import copy
import math
import re
from typing import Any

CAMERA_KEYS = ("T_init", "T_estimate", "T_current", "undo", "redo", "runs", "view", "accepted", "saved",
               "repeatability", "method", "schedule", "picks", "pnp")
NAME_RE = re.compile(r"[A-Za-z0-9_.-]{1,64}")


def is_rig(state: dict[str, Any]) -> bool:
    return isinstance(state.get("rig"), dict)


def shown(state: dict[str, Any]) -> tuple[int, str]:
    """(frame index, camera name) of the shown view."""
    rig = state["rig"]
    return int(rig["frame"]), str(rig["camera"])


def frame_names(state: dict[str, Any]) -> list[str]:
    return [f["name"] for f in state["rig"]["frames"]]


def frames_of(state: dict[str, Any], camera: str) -> list[int]:
    """Indices of the frames that have an image of ``camera``."""
    return [i for i, f in enumerate(state["rig"]["frames"]) if camera in f["views"]]


def view(state: dict[str, Any], frame: int, camera: str) -> dict[str, Any]:
    return state["rig"]["frames"][frame]["views"][camera]


def camera_fields(state: dict[str, Any], T_init: Any, method: str, schedule: str) -> dict[str, Any]:
    """A fresh camera's own fields: its initial guess, no runs, no edits."""
    return {"T_init": T_init, "T_estimate": None, "T_current": T_init, "undo": [], "redo": [], "runs": [],
            "view": {"run": None, "iteration": 0}, "accepted": None, "saved": None, "repeatability": None,
            "method": method, "schedule": schedule, "picks": [], "pnp": None}


def make_rig(frames: list[dict[str, Any]], cameras: list[str], T_inits: dict[str, Any], method: str,
             schedule: str) -> dict[str, Any]:
    """The ``rig`` section for these frames (module docstring), showing the first frame of the first camera."""
    for cam in cameras:
        if NAME_RE.fullmatch(cam) is None:
            raise ValueError(f"camera name {cam!r} is not allowed (1-64 characters of A-Z a-z 0-9 _ . -)")
    rig = {"cameras": list(cameras), "frames": frames, "frame": 0, "camera": cameras[0], "per_camera": {}}
    for cam in cameras:
        rig["per_camera"][cam] = camera_fields({}, T_inits.get(cam), method, schedule)
    first = next(i for i, f in enumerate(frames) if cameras[0] in f["views"])
    rig["frame"] = first
    return rig


def show(state: dict[str, Any], frame: int, camera: str) -> bool:
    """Make (frame, camera) the shown view (ValueError when the rig has no such view); False when it already
    is. The caller saves the state."""
    rig = state["rig"]
    if camera not in rig["cameras"]:
        raise ValueError(f"no camera {camera!r} among the rig's cameras ({', '.join(rig['cameras'])})")
    if not isinstance(frame, int) or not 0 <= frame < len(rig["frames"]):
        raise ValueError(f"frame {frame!r} is not one of 0..{len(rig['frames']) - 1}")
    if camera not in rig["frames"][frame]["views"]:
        raise ValueError(f"frame {rig['frames'][frame]['name']!r} has no image of camera {camera!r}")
    old_frame, old_camera = shown(state)
    if (old_frame, old_camera) == (frame, camera):
        return False
    if camera != old_camera:
        rig["per_camera"][old_camera] = {k: copy.deepcopy(state.get(k)) for k in CAMERA_KEYS}
        for k, v in rig["per_camera"][camera].items():
            if k in CAMERA_KEYS:
                state[k] = copy.deepcopy(v)
    rig["frame"], rig["camera"] = frame, camera
    apply_view(state)
    return True


def apply_view(state: dict[str, Any]) -> None:
    """Set the top-level inputs, camera and T_gt from the shown view."""
    frame, camera = shown(state)
    f = state["rig"]["frames"][frame]
    v = f["views"][camera]
    state["inputs"] = {"cloud": f["cloud"], "image": v["image"], "intrinsics": v["intrinsics"]}
    state["camera"] = v["camera"]
    state["T_gt"] = v.get("T_gt")


def camera_state(state: dict[str, Any], camera: str) -> dict[str, Any]:
    """A camera's own fields, whether shown (the top level) or not (``per_camera``)."""
    if camera == shown(state)[1]:
        return {k: state.get(k) for k in CAMERA_KEYS}
    return state["rig"]["per_camera"][camera]


# ------------------------------------------------------------------------------------------------------ checks
class BadRig(Exception):
    """``where: problem`` of a malformed rig section."""


def _matrix(m: Any, where: str) -> None:
    if m is None:
        return
    if not (isinstance(m, list) and len(m) == 4 and all(isinstance(r, list) and len(r) == 4 and all(
            isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x) for x in r) for r in m)):
        raise BadRig(f"{where}: expected a finite 4x4 matrix or null")


def _text(v: Any, where: str) -> None:
    if not isinstance(v, str) or not v:
        raise BadRig(f"{where}: expected text")


def _number_list(v: Any, n: int, where: str) -> None:
    if not (isinstance(v, list) and len(v) == n and all(
            isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x) for x in v)):
        raise BadRig(f"{where}: expected {n} finite numbers")


def check_picks(picks: Any, where: str, frames: list[str]) -> None:
    if not isinstance(picks, list):
        raise BadRig(f"{where}: expected a list")
    for i, p in enumerate(picks):
        w = f"{where}[{i}]"
        if not isinstance(p, dict) or p.get("frame") not in frames:
            raise BadRig(f"{w}: expected {{frame, uv, xyz}} naming one of the session's frames")
        _number_list(p.get("uv"), 2, f"{w}.uv")
        _number_list(p.get("xyz"), 3, f"{w}.xyz")


def check_rig(rig: Any, where: str = "rig") -> None:
    """BadRig naming the field for anything a reader of the rig section would trip on."""
    if not isinstance(rig, dict):
        raise BadRig(f"{where}: expected an object")
    cams, frames = rig.get("cameras"), rig.get("frames")
    if not isinstance(cams, list) or not cams or not all(isinstance(c, str) and NAME_RE.fullmatch(c) for c in cams):
        raise BadRig(f"{where}.cameras: expected a list of camera names")
    if not isinstance(frames, list) or not frames:
        raise BadRig(f"{where}.frames: expected a non-empty list")
    names = []
    for i, f in enumerate(frames):
        w = f"{where}.frames[{i}]"
        if not isinstance(f, dict) or not isinstance(f.get("views"), dict) or not f["views"]:
            raise BadRig(f"{w}: expected {{name, cloud, views}}")
        _text(f.get("name"), f"{w}.name")
        _text(f.get("cloud"), f"{w}.cloud")
        names.append(f["name"])
        for cam, v in f["views"].items():
            wv = f"{w}.views.{cam}"
            if cam not in cams or not isinstance(v, dict):
                raise BadRig(f"{wv}: not one of the session's cameras")
            _text(v.get("image"), f"{wv}.image")
            _text(v.get("intrinsics"), f"{wv}.intrinsics")
            if not isinstance(v.get("camera"), dict):
                raise BadRig(f"{wv}.camera: expected the intrinsics as an object")
            _matrix(v.get("T_gt"), f"{wv}.T_gt")
            _matrix(v.get("motion"), f"{wv}.motion")
    frame, camera = rig.get("frame"), rig.get("camera")
    if not isinstance(frame, int) or isinstance(frame, bool) or not 0 <= frame < len(frames):
        raise BadRig(f"{where}.frame: expected a frame index 0..{len(frames) - 1}")
    if camera not in cams or camera not in frames[frame]["views"]:
        raise BadRig(f"{where}.camera: expected a camera of the shown frame")
    per = rig.get("per_camera")
    if not isinstance(per, dict) or set(per) != set(cams):
        raise BadRig(f"{where}.per_camera: expected one entry per camera")
    for cam, st in per.items():
        if not isinstance(st, dict):
            raise BadRig(f"{where}.per_camera.{cam}: expected an object")
        for key in ("T_init", "T_estimate", "T_current"):
            _matrix(st.get(key), f"{where}.per_camera.{cam}.{key}")
        check_picks(st.get("picks", []), f"{where}.per_camera.{cam}.picks", names)
