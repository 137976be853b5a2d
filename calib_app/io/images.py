"""Camera images (PNG, JPEG, anything cv2 decodes) as (H, W, 3) uint8 RGB; atomic writes."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from calib_app.errors import InputError
from calib_app.io.atomic import atomic_write_bytes


def read_image(path: str | Path) -> np.ndarray:
    """Read an image file -> (H, W, 3) uint8 RGB. Grey images are expanded to 3 channels, alpha is dropped."""
    import cv2

    path = Path(path)
    if not path.is_file():
        raise InputError(path, "no such file")
    data = np.fromfile(path, dtype=np.uint8)
    bgr = cv2.imdecode(data, cv2.IMREAD_COLOR) if data.size else None  # always 8-bit, 3 channels
    if bgr is None or bgr.size == 0:
        raise InputError(path, f"not a readable image ({data.size} bytes; expected PNG or JPEG)")
    return np.ascontiguousarray(bgr[:, :, ::-1])  # (H, W, 3) RGB


def write_image(path: str | Path, rgb: np.ndarray) -> Path:
    """Write (H, W, 3) uint8 RGB (or (H, W) grey) atomically; the format follows the extension (.png, .jpg)."""
    import cv2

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
