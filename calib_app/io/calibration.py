"""The calibration YAML that calib_app exports: writer and reader with an exact round trip.

``T_cam_lidar`` (4x4 list of rows) is the source of truth; translation, quaternion, roll/pitch/yaw, ``T_lidar_cam``,
the KITTI ``Tr_velo_to_cam`` line and the ROS 2 ``static_transform_publisher`` command are derived from it for the
tools people paste them into, and are ignored on reading. Floats are written with ``repr`` precision (17 significant
digits), so write -> read gives back the same T bit for bit. Every field is documented in
docs/calibration-yaml.md.
"""

from __future__ import annotations

import datetime as _dt
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from calib_app import __version__
from calib_app.errors import InputError
from calib_app.geometry.camera import PinholeCamera
from calib_app.geometry.se3 import invert, matrix_to_euler, matrix_to_quat
from calib_app.io.atomic import atomic_write_text
from calib_app.io.extrinsics import rigid_or_error
from calib_app.io.intrinsics import camera_info_from_mapping
from calib_app.io.kitti import format_kitti_line

FORMAT = "calib_app/calibration/v1"


@dataclass(eq=False)
class Calibration:
    """A LiDAR -> camera calibration.

    T_cam_lidar: (4, 4) with p_cam = T_cam_lidar @ p_lidar (camera frame OpenCV: x right, y down, z forward).
    camera: the intrinsics it was computed with.
    method: how T_cam_lidar was obtained (e.g. "mafreei2p-learned", "manual", "kitti-calib").
    score: the method's score of the final T (higher is better), or None.
    provenance: {"inputs": {role: path}, "time": ISO-8601 UTC, "calib_app_version": str, ...}.
    """

    T_cam_lidar: np.ndarray
    camera: PinholeCamera
    lidar_frame: str = "lidar"
    camera_frame: str = "camera"
    method: str = "manual"
    score: float | None = None
    provenance: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        try:
            self.T_cam_lidar = rigid_or_error(None, self.T_cam_lidar)
        except InputError as e:
            raise ValueError(e.problem) from None
        if not isinstance(self.camera, PinholeCamera):
            raise ValueError(f"camera must be a PinholeCamera, got {type(self.camera).__name__}")

    @property
    def T_lidar_cam(self) -> np.ndarray:
        return invert(self.T_cam_lidar)


def path_text(v: Any) -> str | list[str]:
    """A path as text, or a list / tuple of paths as a list of texts (several --cloud / --image)."""
    return [str(x) for x in v] if isinstance(v, (list, tuple)) else str(v)


def make_provenance(inputs: dict[str, Any] | None = None, **extra: Any) -> dict[str, Any]:
    """{"inputs": {role: path or [paths]}, "time": now (UTC, ISO-8601), "calib_app_version": ...} plus ``extra``."""
    return {"inputs": {k: path_text(v) for k, v in (inputs or {}).items()},
            "time": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds").replace("+00:00", "Z"),
            "calib_app_version": __version__, **extra}


# ------------------------------------------------------------------------------------------------------------ writing
class _Dumper(yaml.SafeDumper):
    """Lists of scalars in flow style ([a, b, c]); mappings keep insertion order."""


def _represent_list(dumper: yaml.SafeDumper, data: list) -> yaml.Node:
    flow = all(not isinstance(x, (list, dict)) for x in data)
    return dumper.represent_sequence("tag:yaml.org,2002:seq", data, flow_style=flow)


_Dumper.add_representer(list, _represent_list)


def _floats(a: np.ndarray) -> list:
    return np.asarray(a, dtype=np.float64).tolist()  # Python floats: yaml writes repr (round-trip exact)


def ros2_static_transform_command(T_cam_lidar: np.ndarray, camera_frame: str = "camera",
                                  lidar_frame: str = "lidar") -> str:
    """The ``ros2 run tf2_ros static_transform_publisher`` line that publishes T_cam_lidar (parent camera frame)."""
    t = np.asarray(T_cam_lidar, dtype=np.float64)[:3, 3].tolist()  # Python floats: repr is the shortest exact
    q = matrix_to_quat(np.asarray(T_cam_lidar, dtype=np.float64)[:3, :3]).tolist()
    return ("ros2 run tf2_ros static_transform_publisher "
            f"--x {t[0]!r} --y {t[1]!r} --z {t[2]!r} --qx {q[0]!r} --qy {q[1]!r} --qz {q[2]!r} --qw {q[3]!r} "
            f"--frame-id {camera_frame} --child-frame-id {lidar_frame}")


def _plain(v: Any) -> Any:
    """Provenance values as YAML-safe plain types (paths -> str, numpy -> Python)."""
    if isinstance(v, dict):
        return {str(k): _plain(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [_plain(x) for x in v]
    if isinstance(v, np.ndarray):
        return v.tolist()
    if isinstance(v, np.generic):
        return v.item()
    if v is None or isinstance(v, (bool, int, float, str)):
        return v
    return str(v)


def calibration_to_dict(calib: Calibration) -> dict[str, Any]:
    """The YAML document as a plain mapping (see docs/calibration-yaml.md)."""
    T = calib.T_cam_lidar
    cam = calib.camera
    if cam.distortion_model == "none":  # ROS has no "none": an all-zero plumb_bob is the same camera
        model, dist = "plumb_bob", np.zeros(5)
    else:
        model, dist = cam.distortion_model, cam.dist
    q = matrix_to_quat(T[:3, :3])
    rpy = np.degrees(matrix_to_euler(T[:3, :3]))  # near pitch -90 for usual rigs (camera z = LiDAR x)
    provenance = _plain(dict(calib.provenance))
    provenance.setdefault("time", make_provenance()["time"])
    provenance.setdefault("calib_app_version", __version__)
    return {
        "format": FORMAT,
        "convention": "p_camera = T_cam_lidar @ p_lidar; camera frame x right, y down, z forward (OpenCV optical)",
        "T_cam_lidar": [_floats(row) for row in T],
        "translation": dict(zip("xyz", _floats(T[:3, 3]))),
        "quaternion": dict(zip("xyzw", _floats(q))),
        "rpy_deg": dict(zip(("roll", "pitch", "yaw"), _floats(rpy))),
        "lidar_frame": calib.lidar_frame,
        "camera_frame": calib.camera_frame,
        "camera": {
            "image_width": cam.width,
            "image_height": cam.height,
            "camera_matrix": {"rows": 3, "cols": 3, "data": _floats(cam.K.reshape(-1))},
            "distortion_model": model,
            "distortion_coefficients": {"rows": 1, "cols": int(dist.size), "data": _floats(dist)},
        },
        "method": calib.method,
        "score": None if calib.score is None else float(calib.score),
        "provenance": provenance,
        "T_lidar_cam": [_floats(row) for row in invert(T)],
        "T_lidar_cam_rpy_deg": dict(zip(("roll", "pitch", "yaw"), _floats(np.degrees(matrix_to_euler(T[:3, :3].T))))),
        "kitti_tr_velo_to_cam": format_kitti_line("Tr_velo_to_cam", T),
        "ros2_static_transform_publisher": ros2_static_transform_command(T, calib.camera_frame, calib.lidar_frame),
    }


def write_calibration(path: str | Path, calib: Calibration) -> Path:
    """Write the calibration YAML atomically; fills provenance time and version when missing."""
    text = "# calib_app calibration (docs/calibration-yaml.md)\n" + yaml.dump(
        calibration_to_dict(calib), Dumper=_Dumper, sort_keys=False, width=1 << 30, allow_unicode=True)
    return atomic_write_text(path, text)


# ------------------------------------------------------------------------------------------------------------ reading
def read_calibration(path: str | Path) -> Calibration:
    """Read a calibration YAML written by write_calibration (T_cam_lidar and the camera block are required)."""
    path = Path(path)
    if not path.is_file():
        raise InputError(path, "no such file")
    try:
        data = yaml.safe_load(path.read_text())
    except yaml.YAMLError as e:
        raise InputError(path, f"malformed YAML ({' '.join(str(e).split())[:160]})") from None
    except UnicodeDecodeError:
        raise InputError(path, "not a text file (expected a calibration YAML)") from None
    if not isinstance(data, dict) or "T_cam_lidar" not in data:
        raise InputError(path, "not a calibration YAML: no T_cam_lidar")
    T = rigid_or_error(path, data["T_cam_lidar"])
    if not isinstance(data.get("camera"), dict):
        raise InputError(path, "calibration YAML has no camera block")
    camera = camera_info_from_mapping(path, data["camera"])
    score = data.get("score")
    if score is not None and not isinstance(score, (int, float)):
        raise InputError(path, f"score must be a number or null, got {score!r}")
    provenance = data.get("provenance") or {}
    if not isinstance(provenance, dict):
        raise InputError(path, "provenance must be a mapping")
    return Calibration(T, camera, str(data.get("lidar_frame", "lidar")), str(data.get("camera_frame", "camera")),
                       str(data.get("method", "manual")), None if score is None else float(score), provenance)


