"""KITTI calibration files, both layouts, and the true extrinsic of one camera.

Object detection (``training/calib/000000.txt``): ``P0..P3`` (3x4), ``R0_rect`` (3x3), ``Tr_velo_to_cam`` (3x4),
``Tr_imu_to_velo``. Odometry (``sequences/00/calib.txt``): ``P0..P3`` and ``Tr`` (velodyne -> camera 0, already
rectified). Tracking files (``R_rect``, ``Tr_velo_cam``) read as the object layout.

KITTI images are rectified, so every camera is an undistorted pinhole ``K = P_i[:, :3]``, and camera i sits at
``t_i = K^-1 P_i[:, 3]`` from the rectified camera 0 (P2's baseline offset, about 6 cm). Hence
    object:    T_cami_velo = [I | t_i] @ R0_rect @ Tr_velo_to_cam
    odometry:  T_cami_velo = [I | t_i] @ Tr
and ``P_i @ T_rect0_velo @ p = K @ (T_cami_velo @ p)[:3]``: projecting with (K, T_cam_lidar) gives KITTI's pixels.

Raw recordings (``2011_09_26/``) split the same numbers over two files in the date folder:
``calib_cam_to_cam.txt`` (per camera ``S_0i``, ``K_0i``, ``D_0i``, ``R_0i``, ``T_0i``, ``S_rect_0i``, ``R_rect_0i``,
``P_rect_0i``) and ``calib_velo_to_cam.txt`` (``R``, ``T``: velodyne -> unrectified camera 0). The devkit projects
with ``P_rect_0i @ R_rect_00 @ [R | T]``, so ``P_rect_0i`` plays P_i and ``R_rect_00`` R0_rect; the rectified size
is ``S_rect_0i``. Given either file, ``read_kitti_raw`` reads its sibling from the same folder.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from calib_app.errors import InputError
from calib_app.geometry.camera import PinholeCamera
from calib_app.geometry.se3 import rigidity_error
from calib_app.io.atomic import atomic_write_text
from calib_app.io.text import read_text_file

P_KEYS = ("P0", "P1", "P2", "P3")
RAW_CAM_TO_CAM = "calib_cam_to_cam.txt"
RAW_VELO_TO_CAM = "calib_velo_to_cam.txt"
RAW_TEXT_KEYS = ("calib_time",)  # the raw files' one line that is not numbers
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
    layout: str  # "object", "odometry" or "raw"
    camera: int
    P: dict[str, np.ndarray]
    K: np.ndarray
    T_cam_lidar: np.ndarray
    T_rect0_lidar: np.ndarray
    R0_rect: np.ndarray = field(default_factory=lambda: np.eye(3))
    size: tuple[int, int] | None = None  # (width, height) of the rectified images (raw layout: S_rect_0i)

    def pinhole(self, width: int, height: int) -> PinholeCamera:
        """The (undistorted) camera for an image of ``width`` x ``height`` pixels (KITTI calib files hold no size)."""
        return PinholeCamera(width, height, self.K, "none")


def is_kitti_calib_text(text: str) -> bool:
    """True when ``text`` looks like a KITTI calib file (lines ``P0: 12 floats``)."""
    keys = {line.split(":", 1)[0].strip() for line in text.splitlines() if ":" in line}
    return bool(keys & set(P_KEYS)) and bool(keys & {"Tr", "Tr_velo_to_cam", "Tr_velo_cam"})


def kitti_raw_kind(text: str) -> str | None:
    """``"cam_to_cam"`` or ``"velo_to_cam"`` when ``text`` looks like a raw recording's calib file, else None."""
    counts = {}
    for line in text.splitlines():
        key, sep, rest = line.partition(":")
        if sep:
            try:
                counts[key.strip()] = len([float(x) for x in rest.split()])
            except ValueError:
                counts[key.strip()] = -1  # not numbers (a date, a YAML list)
    if counts.get("R_rect_00") == 9 and any(counts.get(f"P_rect_0{i}") == 12 for i in range(4)):
        return "cam_to_cam"
    if counts.get("R") == 9 and counts.get("T") == 3 and not set(counts) & set(P_KEYS):
        return "velo_to_cam"
    return None


def parse_kitti_calib_text(text: str, path: str | Path = "calib",
                           text_keys: tuple[str, ...] = ()) -> dict[str, np.ndarray]:
    """``KEY: floats`` lines -> {KEY: (n,) float64}. Blank lines and ``text_keys`` (e.g. a date) are skipped;
    anything else is an InputError."""
    out: dict[str, np.ndarray] = {}
    for i, line in enumerate(text.splitlines(), 1):
        if not line.strip():
            continue
        key, sep, rest = line.partition(":")
        if key.strip() in text_keys:
            continue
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
    K, offset = _camera_of(path, key, P[key])
    return KittiCalib(str(path), layout, camera, P, K, offset @ T_rect0_lidar, T_rect0_lidar, R0)


def _camera_of(path: str | Path, key: str, P: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """K (3, 3) of a rectified projection P (3, 4) and the (4, 4) offset [I | K^-1 P[:, 3]] of its camera."""
    K = P[:, :3].copy()
    if K[0, 0] <= 0 or K[1, 1] <= 0:
        raise InputError(path, f"{key} has fx or fy <= 0 (fx={K[0, 0]:g}, fy={K[1, 1]:g})")
    if abs(K[2, 2] - 1.0) > 1e-9 or abs(K[1, 0]) > 1e-9 or abs(K[2, 0]) > 1e-9 or abs(K[2, 1]) > 1e-9:
        raise InputError(path, f"{key}[:, :3] is not an upper-triangular camera matrix with K[2, 2] = 1")
    offset = np.eye(4)
    offset[:3, 3] = np.linalg.solve(K, P[:, 3])  # camera i's position seen from rectified camera 0
    return K, offset


def read_kitti_raw(path: str | Path, camera: int = 2, need_extrinsic: bool = True) -> KittiCalib:
    """Read a raw recording's calibration for rectified ``camera`` (0..3) from ``path`` (either of its two files)
    and, when ``need_extrinsic``, the sibling file in the same folder; ``T_cam_lidar`` is then
    ``[I | K^-1 P_rect_0i[:, 3]] @ R_rect_00 @ [R | T]`` (the identity when not ``need_extrinsic``).

    InputError when a file or key is missing; ``size`` is ``S_rect_0i`` (width, height).
    """
    path = Path(path)
    if camera not in (0, 1, 2, 3):
        raise ValueError(f"camera must be 0..3, got {camera!r}")
    kind = kitti_raw_kind(read_text_file(path, "a KITTI raw calib file"))
    if kind is None:
        raise InputError(path, f"not a KITTI raw calib file ({RAW_CAM_TO_CAM} or {RAW_VELO_TO_CAM})")
    folder = path.parent
    cam_path = path if kind == "cam_to_cam" else folder / RAW_CAM_TO_CAM
    if not cam_path.is_file():
        raise InputError(path, f"a KITTI raw {RAW_VELO_TO_CAM} needs {RAW_CAM_TO_CAM} beside it (camera "
                               f"{camera}'s rectification and intrinsics), not found in {folder}")
    cams = parse_kitti_calib_text(read_text_file(cam_path, "a KITTI raw calib file"), cam_path, RAW_TEXT_KEYS)
    key = f"P_rect_0{camera}"
    P_rect = _matrix(cam_path, cams, key, 3, 4)
    K, offset = _camera_of(cam_path, key, P_rect)
    R0 = _matrix(cam_path, cams, "R_rect_00", 3, 3)
    size_key = f"S_rect_0{camera}"
    w, h = _matrix(cam_path, cams, size_key, 1, 2)[0]
    if w < 1 or h < 1 or w != int(w) or h != int(h):
        raise InputError(cam_path, f"{size_key} is not a positive image size in pixels: {w:g} x {h:g}")
    P = {f"P{i}": _matrix(cam_path, cams, f"P_rect_0{i}", 3, 4) for i in range(4) if f"P_rect_0{i}" in cams}
    R0_4 = np.eye(4)
    R0_4[:3, :3] = R0
    if rigidity_error(R0_4) > RIGID_TOL:
        raise InputError(cam_path, f"R_rect_00 is not a rotation (rigidity error {rigidity_error(R0_4):.2e})")
    T_rect0_lidar = np.eye(4)
    if need_extrinsic:
        velo_path = path if kind == "velo_to_cam" else folder / RAW_VELO_TO_CAM
        if not velo_path.is_file():
            raise InputError(path, f"the LiDAR extrinsic of a KITTI raw recording is in {RAW_VELO_TO_CAM}, not found "
                                   f"in {folder}")
        velo = parse_kitti_calib_text(read_text_file(velo_path, "a KITTI raw calib file"), velo_path, RAW_TEXT_KEYS)
        Tr = np.eye(4)
        Tr[:3, :3] = _matrix(velo_path, velo, "R", 3, 3)
        Tr[:3, 3] = _matrix(velo_path, velo, "T", 3, 1)[:, 0]
        err = rigidity_error(Tr)
        if err > RIGID_TOL:
            raise InputError(velo_path, f"R is not a rotation (rigidity error {err:.2e})")
        T_rect0_lidar = R0_4 @ Tr
    T_cam_lidar = offset @ T_rect0_lidar if need_extrinsic else np.eye(4)
    return KittiCalib(str(path), "raw", camera, P, K, T_cam_lidar, T_rect0_lidar, R0, (int(w), int(h)))


def raw_unrectified_size(path: str | Path, camera: int = 2) -> tuple[int, int] | None:
    """``S_0i`` (width, height) of a raw ``calib_cam_to_cam.txt``: the size of the unrectified images, or None."""
    cams = parse_kitti_calib_text(read_text_file(path, "a KITTI raw calib file"), path, RAW_TEXT_KEYS)
    s = cams.get(f"S_0{camera}")
    return None if s is None or s.size != 2 else (int(s[0]), int(s[1]))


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
