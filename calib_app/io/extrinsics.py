"""The LiDAR -> camera extrinsic ``T_cam_lidar`` (4, 4) from the files users have, auto-detected:

- our calibration YAML (its ``T_cam_lidar``; a YAML holding only ``T_cam_lidar`` or ``T_lidar_cam`` also works);
- a plain text file with a 3x4 or 4x4 matrix (rows on lines, numbers split by spaces or commas, ``#`` comments,
  brackets ignored); it must be T_cam_lidar (LiDAR points -> camera frame);
- a KITTI calib file (object or odometry layout): camera 2's T_cam_lidar, baseline offset included;
- either calib file of a KITTI raw recording (the other one read from the same folder): rectified camera 2's.

Matrices must be rigid to ``RIGID_TOL`` (text rounding noise); the rotation is then re-orthonormalised.
"""

from __future__ import annotations

import re
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from calib_app.errors import InputError
from calib_app.geometry.se3 import invert, orthonormalize
from calib_app.io.kitti import is_kitti_calib_text, kitti_raw_kind, read_kitti_calib, read_kitti_raw
from calib_app.io.text import read_text_file

RIGID_TOL = 1e-4  # a rotation printed with 5 significant digits is orthonormal to ~1e-5


def rigid_or_error(path: str | Path, T: Any, what: str = "T_cam_lidar", tol: float = RIGID_TOL) -> np.ndarray:
    """T as (4, 4) float64 (a 3x4 gets the row 0 0 0 1), or InputError saying how far from rigid it is."""
    try:
        T = np.asarray(T, dtype=np.float64)
    except (TypeError, ValueError):
        raise InputError(path, f"{what} is not a matrix of numbers") from None
    if T.shape == (3, 4):
        T = np.vstack([T, [0.0, 0.0, 0.0, 1.0]])
    if T.shape != (4, 4):
        raise InputError(path, f"{what} must be 3x4 or 4x4, got shape {T.shape}")
    if not np.all(np.isfinite(T)):
        raise InputError(path, f"{what} has NaN/inf entries")
    R = T[:3, :3]
    orth = float(np.abs(R.T @ R - np.eye(3)).max())
    det = float(np.linalg.det(R))
    last = float(np.abs(T[3] - [0, 0, 0, 1]).max())
    if orth > tol or abs(det - 1.0) > tol or last > tol:
        raise InputError(path, f"{what} is not a rigid transform: |R^T R - I| = {orth:.2e}, det R = {det:.6g}, "
                               f"last row {T[3].tolist()} (tolerance {tol:g})")
    return T


def read_extrinsic(path: str | Path) -> np.ndarray:
    """Read T_cam_lidar (4, 4) float64 from a calibration YAML, a 3x4/4x4 text matrix or a KITTI calib file."""
    path = Path(path)
    text = read_text_file(path, "a calibration YAML, a 3x4/4x4 matrix or KITTI calib")
    if kitti_raw_kind(text) is not None:
        T = read_kitti_raw(path, camera=2).T_cam_lidar
    elif is_kitti_calib_text(text):
        T = read_kitti_calib(path, camera=2).T_cam_lidar
    else:
        numbers = _parse_matrix_text(text)
        if numbers is not None:
            if numbers.size not in (12, 16):
                raise InputError(path, f"a text matrix needs 12 (3x4) or 16 (4x4) numbers, got {numbers.size}")
            T = numbers.reshape(-1, 4)
        else:
            T = _from_yaml(path, text)
    return orthonormalize(rigid_or_error(path, T))


def _parse_matrix_text(text: str) -> np.ndarray | None:
    """All numbers of a plain matrix file, or None when the file holds anything but numbers and separators."""
    body = "\n".join(line.split("#", 1)[0] for line in text.splitlines())
    tokens = [t for t in re.split(r"[\s,;\[\]()]+", body) if t]
    if not tokens:
        return None
    try:
        return np.array([float(t) for t in tokens], dtype=np.float64)
    except ValueError:
        return None


def _from_yaml(path: Path, text: str) -> np.ndarray:
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as e:
        raise InputError(path, f"malformed YAML ({' '.join(str(e).split())[:160]})") from None
    if isinstance(data, list):
        return rigid_or_error(path, data)
    if isinstance(data, dict):
        if "T_cam_lidar" in data:
            return rigid_or_error(path, data["T_cam_lidar"])
        if "T_lidar_cam" in data:
            return invert(rigid_or_error(path, data["T_lidar_cam"], "T_lidar_cam"))
    raise InputError(path, "no T_cam_lidar found: expected a calibration YAML, a 3x4/4x4 matrix or a KITTI calib "
                           "file")
