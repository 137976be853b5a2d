"""Write a Recording's picked frames as a rig folder, the layout of ``../shared/data/real/`` (its README.md)::

    RIG/rig.yaml                         source, cameras, frames (time order), consecutive: false, notes, pick table
    RIG/FRAME/cloud.pcd                  the scan as recorded (binary PCD: x y z, intensity, ring, time when present)
    RIG/FRAME/CAMERA/image.png | .jpg    the image (a CompressedImage's or dataset's bytes unchanged)
    RIG/FRAME/CAMERA/camera_info.yaml    ROS camera_info field names; projection_matrix [K | 0]
    RIG/FRAME/CAMERA/T_cam_lidar.txt     static_T_cam_lidar @ motion_T_lidar, only when the recording gives an
                                         extrinsic (/tf_static, the dataset's calibration)
    RIG/FRAME/CAMERA/meta.yaml           source, timestamps {scan_s, image_s}, static_T_cam_lidar, motion_T_lidar

Clouds stay raw (no motion compensation, no de-skew), as in the shared rigs; the per-point ``time`` field is in
seconds relative to ``timestamps.scan_s``. The folder is written beside its target under a temporary name and
renamed into place at the end: a failed run leaves nothing.
"""

from __future__ import annotations

import os
import shutil
import tempfile
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from calib_app import __version__
from calib_app.errors import InputError
from calib_app.io.atomic import atomic_path, atomic_write_bytes, atomic_write_text
from calib_app.io.images import write_image
from calib_app.recordings.frames import RecordedFrame, Recording


def _dump(data: Any) -> str:
    return yaml.safe_dump(data, sort_keys=False, width=120, default_flow_style=None)


def camera_info_yaml(rec: Recording) -> str:
    """camera_info.yaml text (camera_calibration_parsers field names) for the recording's camera."""
    cam = rec.camera
    model, dist = ("plumb_bob", np.zeros(5)) if cam.distortion_model == "none" else (cam.distortion_model, cam.dist)
    K = cam.K.astype(np.float64)
    P = np.concatenate([K, np.zeros((3, 1))], axis=1)
    return _dump({
        "image_width": int(cam.width), "image_height": int(cam.height), "camera_name": rec.camera_name,
        "camera_matrix": {"rows": 3, "cols": 3, "data": K.reshape(-1).tolist()},
        "distortion_model": model,
        "distortion_coefficients": {"rows": 1, "cols": int(dist.size), "data": np.asarray(dist).tolist()},
        "rectification_matrix": {"rows": 3, "cols": 3, "data": np.eye(3).reshape(-1).tolist()},
        "projection_matrix": {"rows": 3, "cols": 4, "data": P.reshape(-1).tolist()},
    })


def write_pcd(path: Path, frame: RecordedFrame) -> Path:
    """The frame's scan as a binary PCD (x y z F4, intensity F4, ring U2/I4, time F8 when present), atomically."""
    import open3d as o3d

    c = frame.cloud
    pcd = o3d.t.geometry.PointCloud()
    pcd.point["positions"] = o3d.core.Tensor(c.points)
    if c.intensity is not None:
        pcd.point["intensity"] = o3d.core.Tensor(c.intensity[:, None].copy())
    if c.ring is not None:
        pcd.point["ring"] = o3d.core.Tensor(c.ring[:, None].astype(np.int32))
    if frame.point_time_s is not None:
        pcd.point["time"] = o3d.core.Tensor(frame.point_time_s[:, None].astype(np.float64))
    with atomic_path(path) as tmp:
        if not o3d.t.io.write_point_cloud(str(tmp), pcd):
            raise OSError(f"{path}: open3d could not write the point cloud")
    return path


def _matrix(T: np.ndarray | None) -> list | None:
    return None if T is None else np.asarray(T, dtype=np.float64).tolist()


def _meta(rec: Recording, frame: RecordedFrame, image_name: str) -> dict:
    static = rec.T_init
    return {
        "source": {"recording": Path(rec.source).name, "kind": rec.kind, **frame.source},
        "frame": frame.name, "camera": rec.camera_name,
        "lidar_frame": rec.lidar_frame, "camera_frame": rec.camera_frame,
        "timestamps": {"scan_s": frame.scan_s, "image_s": frame.image_s,
                       "image_minus_scan_s": None if frame.scan_s is None or frame.image_s is None
                       else frame.image_s - frame.scan_s},
        "image": {"file": image_name, "width": int(frame.image.shape[1]), "height": int(frame.image.shape[0]),
                  "bytes_unchanged": frame.image_bytes is not None},
        "cloud": {"file": "../cloud.pcd", "points": len(frame.cloud), "dropped_no_return": int(frame.cloud.dropped),
                  "time_field": "seconds relative to timestamps.scan_s" if frame.point_time_s is not None else None},
        "reference": "static_T_cam_lidar from the recording (/tf_static or the dataset's calibration), not checked"
                     if static is not None else None,
        "motion_compensated": not np.allclose(frame.motion_T_lidar, np.eye(4)),
        "static_T_cam_lidar": _matrix(static),
        "motion_T_lidar": _matrix(frame.motion_T_lidar),
    }


def _write_frame(root: Path, rec: Recording, frame: RecordedFrame) -> None:
    fdir = root / frame.name
    cdir = fdir / rec.camera_name
    cdir.mkdir(parents=True)
    write_pcd(fdir / "cloud.pcd", frame)
    if frame.image_bytes is not None:
        image_name = "image" + frame.image_ext
        atomic_write_bytes(cdir / image_name, frame.image_bytes)
    else:
        image_name = "image.png"
        write_image(cdir / image_name, frame.image)
    atomic_write_text(cdir / "camera_info.yaml", camera_info_yaml(rec))
    if rec.T_init is not None:
        T = rec.T_init @ frame.motion_T_lidar
        atomic_write_text(cdir / "T_cam_lidar.txt", "\n".join(" ".join(repr(float(x)) for x in row) for row in T)
                          + "\n")
    atomic_write_text(cdir / "meta.yaml", _dump(_meta(rec, frame, image_name)))


def rig_yaml(rec: Recording) -> str:
    cam = rec.camera
    return _dump({
        "rig": Path(rec.source).name,
        "source": {"recording": Path(rec.source).name, "kind": rec.kind, "topics": rec.topics,
                   "written_by": f"calib-app {__version__} frames"},
        "lidar": {"frame_id": rec.lidar_frame, "cloud": "cloud.pcd (binary PCD: x y z intensity [ring] [time])"},
        "cameras": [{"name": rec.camera_name, "frame_id": rec.camera_frame, "width": int(cam.width),
                     "height": int(cam.height)}],
        "frames": [f.name for f in rec.frames],
        "consecutive": False,
        "notes": list(rec.notes) + ["Frames picked from the recording; the pick table is under 'pick'."],
        "pick": rec.table.splitlines(),
    })


def write_rig(out: str | Path, rec: Recording) -> Path:
    """Write ``rec`` as the rig folder ``out`` (must not exist, or be empty). Returns ``out``."""
    out = Path(out)
    if out.exists() and (not out.is_dir() or any(out.iterdir())):
        raise InputError(out, "exists and is not an empty folder; choose a new --out folder")
    if rec.camera is None:
        raise InputError(rec.source, "no intrinsics: the rig folder needs camera_info.yaml")
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{out.name}.", dir=out.parent))
    try:
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o777 & ~umask)  # mkdtemp makes 0700; give the folder the mode a plain mkdir would
        for frame in rec.frames:
            _write_frame(tmp, rec, frame)
        atomic_write_text(tmp / "rig.yaml", rig_yaml(rec))
        if out.exists():
            out.rmdir()
        tmp.rename(out)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return out
