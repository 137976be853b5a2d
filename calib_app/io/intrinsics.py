"""Camera intrinsics from the files users have, auto-detected:

- ROS camera_info YAML (camera_calibration_parsers / ``camera_info_url`` files): image_width, image_height,
  camera_matrix {rows, cols, data}, distortion_model, distortion_coefficients {data}; also a dumped CameraInfo
  message (ROS 1 ``width/height/D/K``, ROS 2 ``width/height/d/k``) and the ``camera`` block of our calibration YAML;
- OpenCV FileStorage YAML (``%YAML:1.0``, ``!!opencv-matrix``): camera_matrix, distortion_coefficients,
  image_width, image_height (read with cv2.FileStorage);
- KITTI calib files (either layout; camera 2 unless told): rectified, undistorted; they hold no image size, so
  ``image_size`` must be given (the CLI passes the image's size);
- a KITTI raw recording's ``calib_cam_to_cam.txt``: rectified camera 2 (``P_rect_02``, size ``S_rect_02``).

Distortion models: none, plumb_bob (k1, k2, p1, p2[, k3]), equidistant (k1..k4). rational_polynomial is accepted only
when k4..k6 are zero (then it is plumb_bob); otherwise it is rejected.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import cv2
import numpy as np
import yaml

from calib_app.errors import InputError
from calib_app.geometry.camera import PinholeCamera
from calib_app.io.kitti import (
    RAW_CAM_TO_CAM,
    RAW_VELO_TO_CAM,
    is_kitti_calib_text,
    kitti_raw_kind,
    raw_unrectified_size,
    read_kitti_calib,
    read_kitti_raw,
)
from calib_app.io.text import read_text_file

MODEL_ALIASES = {"": "none", "none": "none", "plumb_bob": "plumb_bob", "radtan": "plumb_bob",
                 "radial-tangential": "plumb_bob", "equidistant": "equidistant", "fisheye": "equidistant",
                 "kannala_brandt": "equidistant"}


def read_intrinsics(path: str | Path, image_size: tuple[int, int] | None = None, camera: int = 2) -> PinholeCamera:
    """Read intrinsics from a camera_info YAML, an OpenCV FileStorage YAML or a KITTI calib file.

    image_size: (width, height), used only when the file declares no size (KITTI calib files never do).
    camera: which KITTI camera (0..3) a KITTI calib file describes.
    """
    path = Path(path)
    text = read_text_file(path, "a camera_info YAML, OpenCV YAML or KITTI calib")
    if text.lstrip().startswith("%YAML") or "!!opencv-matrix" in text:
        return _read_opencv(path, image_size)
    raw = kitti_raw_kind(text)
    if raw == "velo_to_cam":
        raise InputError(path, f"a KITTI raw {RAW_VELO_TO_CAM} holds no intrinsics: pass {RAW_CAM_TO_CAM}")
    if raw == "cam_to_cam":
        return _read_kitti_raw(path, image_size, camera)
    if is_kitti_calib_text(text):
        if image_size is None:
            raise InputError(path, "KITTI calib files hold no image size; pass the image (its size is used)")
        return _make_camera(path, image_size[0], image_size[1], read_kitti_calib(path, camera).K, "none", [])
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as e:
        raise InputError(path, f"malformed YAML ({_first_line(e)})") from None
    if not isinstance(data, dict):
        raise InputError(path, "not a camera_info YAML, OpenCV YAML or KITTI calib file")
    if isinstance(data.get("camera"), dict) and "camera_matrix" in data["camera"]:
        data = data["camera"]  # our calibration YAML
    return _from_camera_info(path, data, image_size)


def camera_info_from_mapping(path: str | Path, data: dict[str, Any],
                             image_size: tuple[int, int] | None = None) -> PinholeCamera:
    """A PinholeCamera from an already-parsed camera_info mapping (used by the calibration YAML reader)."""
    return _from_camera_info(Path(path), data, image_size)


def check_image_matches(camera: PinholeCamera, image: np.ndarray, image_path: str | Path,
                        intrinsics_path: str | Path) -> None:
    """InputError naming the image when its size (H, W[, C]) differs from the size the intrinsics declare."""
    h, w = np.asarray(image).shape[:2]
    if (w, h) != camera.size:
        raise InputError(image_path, f"image is {w}x{h} but the intrinsics {intrinsics_path} are for "
                                     f"{camera.width}x{camera.height}")


def _read_kitti_raw(path: Path, image_size: tuple[int, int] | None, camera: int) -> PinholeCamera:
    """Rectified camera ``camera`` of a raw recording's calib_cam_to_cam.txt, at its S_rect size."""
    calib = read_kitti_raw(path, camera, need_extrinsic=False)
    if image_size is not None and tuple(image_size) != calib.size:
        if tuple(image_size) == raw_unrectified_size(path, camera):
            w, h = image_size
            raise InputError(path, f"the image is {w}x{h}, the unrectified size of camera {camera} (S_0{camera}); "
                                   f"this file's camera is the rectified one ({calib.size[0]}x{calib.size[1]}): "
                                   f"use the rectified images (image_0{camera}/data of the synced+rectified download)")
    return _make_camera(path, calib.size[0], calib.size[1], calib.K, "none", [])


# ----------------------------------------------------------------------------------------------------------- helpers
def _first_line(e: Exception) -> str:
    s = str(e).strip()
    return " ".join(s.split())[:160] if s else type(e).__name__


def _make_camera(path: Path, width: Any, height: Any, K: Any, model: str, dist: Any) -> PinholeCamera:
    try:
        K = np.asarray(K, dtype=np.float64).reshape(3, 3)
        dist = np.asarray(dist, dtype=np.float64).reshape(-1)
        width, height = int(width), int(height)
    except (TypeError, ValueError):
        raise InputError(path, "camera matrix, distortion or image size is not numeric (camera matrix needs 9 "
                               "numbers)") from None
    if not np.all(np.isfinite(K)) or not np.all(np.isfinite(dist)):
        raise InputError(path, "camera matrix or distortion coefficients have NaN/inf entries")
    if K[0, 0] <= 0 or K[1, 1] <= 0:
        raise InputError(path, f"fx and fy must be > 0, got fx={K[0, 0]:g}, fy={K[1, 1]:g}")
    if width <= 0 or height <= 0:
        raise InputError(path, f"image size must be positive, got {width}x{height}")
    try:
        return PinholeCamera(width, height, K, model, dist)
    except ValueError as e:
        raise InputError(path, str(e)) from None


def _model(path: Path, name: Any, dist: np.ndarray) -> tuple[str, np.ndarray]:
    """Map a distortion-model name (+ coefficients) to one of ours."""
    name = "" if name is None else str(name).strip().lower()
    if name in ("", "none") and dist.size > 5:
        name = "rational_polynomial"  # an unnamed model with more than 5 coefficients is OpenCV's rational one
    if name in ("rational_polynomial", "rational"):
        if dist.size > 8 and np.any(dist[8:] != 0):
            raise InputError(path, f"{dist.size} distortion coefficients with non-zero thin-prism or tilt terms "
                                   "(s1..s4, tx, ty) are not supported (supported: none, plumb_bob, "
                                   "rational_polynomial with 8, equidistant)")
        if dist.size > 5 and np.any(dist[5:8] != 0):
            return "rational_polynomial", dist[:8]
        return "plumb_bob", dist[:5]
    if name not in MODEL_ALIASES:
        raise InputError(path, f"distortion_model {name!r} is not supported (supported: none, plumb_bob, "
                               "rational_polynomial, equidistant)")
    model = MODEL_ALIASES[name]
    if model == "none" and dist.size and np.any(dist != 0):
        model = "plumb_bob"  # an unnamed model with coefficients is OpenCV's default (k1, k2, p1, p2[, k3])
    return model, dist


def _matrix_data(path: Path, node: Any, what: str) -> np.ndarray:
    """camera_info matrix: {rows, cols, data} or a flat list -> (n,) float64."""
    if isinstance(node, dict):
        node = node.get("data")
    if node is None:
        return np.zeros(0)
    try:
        return np.asarray(node, dtype=np.float64).reshape(-1)
    except (TypeError, ValueError):
        raise InputError(path, f"{what} is not a list of numbers") from None


def _from_camera_info(path: Path, data: dict[str, Any], image_size: tuple[int, int] | None) -> PinholeCamera:
    if "camera_matrix" in data:  # camera_calibration_parsers file
        K = _matrix_data(path, data["camera_matrix"], "camera_matrix")
        dist = _matrix_data(path, data.get("distortion_coefficients"), "distortion_coefficients")
        width, height = data.get("image_width"), data.get("image_height")
    else:  # a dumped CameraInfo message (ROS 1: D, K; ROS 2: d, k)
        k_key = "K" if "K" in data else "k" if "k" in data else None
        if k_key is None:
            raise InputError(path, "no camera_matrix (or K) found: not a camera_info YAML, OpenCV YAML or KITTI "
                                   "calib file")
        K = _matrix_data(path, data[k_key], k_key)
        dist = _matrix_data(path, data.get("D", data.get("d")), "D")
        width, height = data.get("width"), data.get("height")
    if K.size != 9:
        raise InputError(path, f"camera matrix needs 9 numbers, got {K.size}")
    if width in (None, 0) or height in (None, 0):
        if image_size is None:
            raise InputError(path, "no image_width/image_height given")
        width, height = image_size
    model, dist = _model(path, data.get("distortion_model"), dist)
    return _make_camera(path, width, height, K, model, dist)


def _read_opencv(path: Path, image_size: tuple[int, int] | None) -> PinholeCamera:
    try:
        fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_READ)
    except (cv2.error, SystemError) as e:  # cv2 5 raises SystemError on some parse errors
        raise InputError(path, f"malformed OpenCV YAML ({_first_line(e)})") from None
    if not fs.isOpened():
        raise InputError(path, "malformed OpenCV YAML (cv2.FileStorage cannot open it)")
    try:
        def node(*names: str):
            for n in names:
                nd = fs.getNode(n)
                if not nd.empty():
                    return nd
            return None

        def number(*names: str):
            nd = node(*names)
            return None if nd is None else nd.real()

        k_node = node("camera_matrix", "K", "cameraMatrix", "intrinsic_matrix")
        if k_node is None or k_node.mat() is None:
            raise InputError(path, "OpenCV YAML has no camera_matrix")
        K = k_node.mat()
        d_node = node("distortion_coefficients", "dist_coeffs", "distCoeffs", "D", "distortion")
        dist = np.zeros(0) if d_node is None or d_node.mat() is None else d_node.mat().reshape(-1)
        width, height = number("image_width", "width"), number("image_height", "height")
        m_node = node("distortion_model")
        model_name = m_node.string() if m_node is not None and m_node.isString() else None
    finally:
        fs.release()
    if not width or not height:
        if image_size is None:
            raise InputError(path, "no image_width/image_height given")
        width, height = image_size
    if model_name is None and dist.size > 5:
        model_name = "rational_polynomial"  # OpenCV's 8/12/14-coefficient models
    model, dist = _model(path, model_name, np.asarray(dist, dtype=np.float64))
    return _make_camera(path, width, height, K, model, dist)
