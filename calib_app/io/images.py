"""Camera images (PNG, JPEG, anything cv2 decodes) as (H, W, 3) uint8 RGB; atomic writes."""

from __future__ import annotations

import logging
from pathlib import Path

import cv2
import numpy as np

from calib_app.errors import InputError
from calib_app.io.atomic import atomic_write_bytes
from calib_app.io.paths import require_file

log = logging.getLogger(__name__)


def read_image(path: str | Path) -> np.ndarray:
    """Read an image file -> (H, W, 3) uint8 RGB. Grey images are expanded to 3 channels, alpha is dropped.

    16-bit images (machine-vision cameras often store 10-12 bit data in them) are stretched so that their brightest
    value becomes 255, with a logged note: cv2's plain 8-bit conversion would keep only the top 8 bits (a 12-bit
    image would come out nearly black)."""
    path = Path(path)
    require_file(path)
    data = np.fromfile(path, dtype=np.uint8)
    bgr = cv2.imdecode(data, cv2.IMREAD_COLOR | cv2.IMREAD_ANYDEPTH) if data.size else None  # 3 channels
    if bgr is None or bgr.size == 0:
        raise InputError(path, f"not a readable image ({data.size} bytes; expected PNG or JPEG)")
    if bgr.dtype != np.uint8:
        if not np.issubdtype(bgr.dtype, np.integer):
            raise InputError(path, f"{bgr.dtype} pixels are not supported; expected 8- or 16-bit integer images")
        top = int(bgr.max())
        log.warning("%s: %d-bit image with brightest value %d, stretched to 8 bits", path, 8 * bgr.itemsize, top)
        bgr = np.clip(np.round(bgr.astype(np.float32) * (255.0 / max(top, 1))), 0, 255).astype(np.uint8)
    return np.ascontiguousarray(bgr[:, :, ::-1])  # (H, W, 3) RGB


def write_image(path: str | Path, rgb: np.ndarray) -> Path:
    """Write (H, W, 3) uint8 RGB (or (H, W) grey) atomically; the format follows the extension (.png, .jpg)."""
    path = Path(path)
    rgb = np.asarray(rgb)
    if rgb.dtype != np.uint8 or not (rgb.ndim == 2 or (rgb.ndim == 3 and rgb.shape[2] == 3)):
        raise ValueError(f"image must be (H, W, 3) or (H, W) uint8, got {rgb.shape} {rgb.dtype}")
    bgr = rgb if rgb.ndim == 2 else np.ascontiguousarray(rgb[:, :, ::-1])
    ext = path.suffix.lower() or ".png"
    try:
        ok, buf = cv2.imencode(ext, bgr)
    except cv2.error:
        ok = False
    if not ok:
        raise ValueError(f"cv2 cannot encode images as {ext!r}; use .png or .jpg")
    return atomic_write_bytes(path, buf.tobytes())


def undistorted_image(image: np.ndarray, camera):
    """(image (H, W, 3), PinholeCamera) -> the image undistorted with cv2 keeping K (plumb_bob: cv2.undistort;
    equidistant: cv2.fisheye) and its pinhole camera; an undistorted camera is returned as is."""
    import cv2

    if not camera.is_distorted:
        return image, camera
    if camera.distortion_model == "equidistant":
        out = cv2.fisheye.undistortImage(image, camera.K, camera.dist.reshape(4, 1), Knew=camera.K)
    else:
        out = cv2.undistort(image, camera.K, camera.opencv_dist())
    return np.ascontiguousarray(out), camera.undistorted()
