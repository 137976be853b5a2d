"""KITTI calibration files, both layouts, and the true extrinsic of one camera.

Object detection (``training/calib/000000.txt``): ``P0..P3`` (3x4), ``R0_rect`` (3x3), ``Tr_velo_to_cam`` (3x4),
``Tr_imu_to_velo``. Odometry (``sequences/00/calib.txt``): ``P0..P3`` and ``Tr`` (velodyne -> camera 0, already
rectified). Tracking files (``R_rect``, ``Tr_velo_cam``) read as the object layout.

KITTI images are rectified, so every camera is an undistorted pinhole ``K = P_i[:, :3]``, and camera i sits at
``t_i = K^-1 P_i[:, 3]`` from the rectified camera 0 (P2's baseline offset, about 6 cm). Hence
    object:    T_cami_velo = [I | t_i] @ R0_rect @ Tr_velo_to_cam
    odometry:  T_cami_velo = [I | t_i] @ Tr
and ``P_i @ T_rect0_velo @ p = K @ (T_cami_velo @ p)[:3]``: projecting with (K, T_cam_lidar) gives KITTI's pixels.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from calib_app.errors import InputError
from calib_app.io.text import read_text_file
from calib_app.geometry.camera import PinholeCamera
from calib_app.geometry.se3 import rigidity_error
from calib_app.io.atomic import atomic_write_text

P_KEYS = ("P0", "P1", "P2", "P3")
RIGID_TOL = 1e-4  # KITTI prints 7 significant digits; its rotations are orthonormal to ~1e-6


@dataclass(frozen=True, eq=False)
class KittiCalib:
    """One KITTI calib file, resolved for one camera.

    P: {"P0".."P3": (3, 4)} rectified projection matrices as in the file.
    K: (3, 3) intrinsics of ``camera`` (P[camera][:, :3]).
    T_cam_lidar: (4, 4) velodyne -> that camera's frame, baseline offset included (see module docstring).
    T_rect0_lidar: (4, 4) velodyne -> rectified camera 0 (R0_rect @ Tr_velo_to_cam, or odometry Tr).
    R0_rect: (3, 3) (identity for the odometry layout).
    """

    path: str
    layout: str  # "object" or "odometry"
    camera: int
    P: dict[str, np.ndarray]
    K: np.ndarray
    T_cam_lidar: np.ndarray
    T_rect0_lidar: np.ndarray
    R0_rect: np.ndarray = field(default_factory=lambda: np.eye(3))

    def pinhole(self, width: int, height: int) -> PinholeCamera:
        """The (undistorted) camera for an image of ``width`` x ``height`` pixels (KITTI calib files hold no size)."""
        return PinholeCamera(width, height, self.K, "none")


def is_kitti_calib_text(text: str) -> bool:
    """True when ``text`` looks like a KITTI calib file (lines ``P0: 12 floats``)."""
    keys = {line.split(":", 1)[0].strip() for line in text.splitlines() if ":" in line}
    return bool(keys & set(P_KEYS)) and bool(keys & {"Tr", "Tr_velo_to_cam", "Tr_velo_cam"})


def parse_kitti_calib_text(text: str, path: str | Path = "calib") -> dict[str, np.ndarray]:
    """``KEY: floats`` lines -> {KEY: (n,) float64}. Blank lines are skipped; anything else is an InputError."""
    out: dict[str, np.ndarray] = {}
    for i, line in enumerate(text.splitlines(), 1):
        if not line.strip():
            continue
        key, sep, rest = line.partition(":")
        if not sep:
            raise InputError(path, f"line {i} is not 'KEY: numbers': {line.strip()[:40]!r}")
        try:
            out[key.strip()] = np.array([float(x) for x in rest.split()], dtype=np.float64)
        except ValueError:
            raise InputError(path, f"line {i} ({key.strip()}) holds a value that is not a number") from None
    return out


def _matrix(path: str | Path, values: dict[str, np.ndarray], key: str, rows: int, cols: int) -> np.ndarray:
    if key not in values:
        raise InputError(path, f"KITTI calib file has no {key}")
    v = values[key]
    if v.size != rows * cols:
        raise InputError(path, f"{key} has {v.size} numbers, expected {rows * cols} ({rows}x{cols})")
    if not np.all(np.isfinite(v)):
        raise InputError(path, f"{key} has NaN/inf entries")
    return v.reshape(rows, cols)


def _homogeneous(M34: np.ndarray) -> np.ndarray:
    T = np.eye(4)
    T[:3, :4] = M34
    return T


def read_kitti_calib(path: str | Path, camera: int = 2) -> KittiCalib:
    """Read a KITTI calib file (object or odometry layout, detected) and resolve ``camera`` (0..3)."""
    path = Path(path)
    if camera not in (0, 1, 2, 3):
        raise ValueError(f"camera must be 0..3, got {camera!r}")
    text = read_text_file(path, "a KITTI calib file")
    values = parse_kitti_calib_text(text, path)
    if "Tr_velo_to_cam" in values or "Tr_velo_cam" in values:
        layout = "object"
        r0_key = "R_rect" if "R_rect" in values and "R0_rect" not in values else "R0_rect"
        tr_key = "Tr_velo_to_cam" if "Tr_velo_to_cam" in values else "Tr_velo_cam"
        R0 = _matrix(path, values, r0_key, 3, 3)
        Tr = _homogeneous(_matrix(path, values, tr_key, 3, 4))
        R0_4 = np.eye(4)
        R0_4[:3, :3] = R0
        T_rect0_lidar = R0_4 @ Tr
    elif "Tr" in values:
        layout, R0, tr_key = "odometry", np.eye(3), "Tr"
        T_rect0_lidar = _homogeneous(_matrix(path, values, "Tr", 3, 4))
    else:
        raise InputError(path, "not a KITTI calib file: needs P0..P3 and either R0_rect + Tr_velo_to_cam "
                               "(object layout) or Tr (odometry layout)")
    err = rigidity_error(T_rect0_lidar)
    if err > RIGID_TOL:
        raise InputError(path, f"{tr_key} is not a rigid transform (rigidity error {err:.2e})")
    P = {k: _matrix(path, values, k, 3, 4) for k in P_KEYS if k in values}
    key = f"P{camera}"
    if key not in P:
        raise InputError(path, f"KITTI calib file has no {key} (camera {camera})")
    K = P[key][:, :3].copy()
    if K[0, 0] <= 0 or K[1, 1] <= 0:
        raise InputError(path, f"{key} has fx or fy <= 0 (fx={K[0, 0]:g}, fy={K[1, 1]:g})")
    if abs(K[2, 2] - 1.0) > 1e-9 or abs(K[1, 0]) > 1e-9 or abs(K[2, 0]) > 1e-9 or abs(K[2, 1]) > 1e-9:
        raise InputError(path, f"{key}[:, :3] is not an upper-triangular camera matrix with K[2, 2] = 1")
    offset = np.eye(4)
    offset[:3, 3] = np.linalg.solve(K, P[key][:, 3])  # camera i's position seen from rectified camera 0
    return KittiCalib(str(path), layout, camera, P, K, offset @ T_rect0_lidar, T_rect0_lidar, R0)


def _line(key: str, M: np.ndarray) -> str:
    return f"{key}: " + " ".join(f"{x:.12e}" for x in np.asarray(M, dtype=np.float64).reshape(-1))


def format_kitti_line(key: str, M: np.ndarray) -> str:
    """``KEY: v0 v1 ...`` with KITTI's ``%.12e`` formatting (e.g. a ``Tr_velo_to_cam:`` line from (3, 4)/(4, 4))."""
    M = np.asarray(M, dtype=np.float64)
    if M.shape == (4, 4):
        M = M[:3]
    return _line(key, M)


def write_kitti_odometry_calib(path: str | Path, P: dict[str, np.ndarray], Tr: np.ndarray) -> Path:
    """Write an odometry-layout calib.txt atomically: ``P0: ..`` .. ``P3: ..`` (those given, in order), ``Tr: ..``.

    P: {"P0".."P3": (3, 4)}; Tr: velodyne -> rectified camera 0, (3, 4) or (4, 4).
    """
    unknown = sorted(set(P) - set(P_KEYS))
    if unknown or not P:
        raise ValueError(f"P must map some of {P_KEYS} to (3, 4) matrices, got keys {sorted(P)}")
    lines = []
    for k in P_KEYS:
        if k in P:
            M = np.asarray(P[k], dtype=np.float64)
            if M.shape != (3, 4):
                raise ValueError(f"{k} must be (3, 4), got {M.shape}")
            lines.append(_line(k, M))
    Tr = np.asarray(Tr, dtype=np.float64)
    if Tr.shape not in ((3, 4), (4, 4)):
        raise ValueError(f"Tr must be (3, 4) or (4, 4), got {Tr.shape}")
    lines.append(format_kitti_line("Tr", Tr))
    return atomic_write_text(path, "\n".join(lines) + "\n")
