"""Project a LiDAR cloud into the image and draw it: the visual check of a T_cam_lidar (CLI, app and tests)."""

from __future__ import annotations

import cv2
import numpy as np

from calib_app.geometry.camera import PinholeCamera
from calib_app.geometry.se3 import apply

COLORS = ("depth", "intensity")


def project_cloud(points: np.ndarray, camera: PinholeCamera, T_cam_lidar: np.ndarray,
                  min_depth: float = 0.5) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """LiDAR points (N, 3) -> those seen by the camera: uv (M, 2) float64 pixels, depth (M,) metres, index (M,) int64.

    A point is kept when depth z > min_depth, its pixel lies in the image, and (with distortion) it is inside the
    camera's real field of view, so distortion polynomials cannot fold far-off points back into the picture.
    """
    points = np.asarray(points)
    if points.ndim != 2 or points.shape[1] != 3:
        raise ValueError(f"points must be (N, 3), got {points.shape}")
    T_cam_lidar = np.asarray(T_cam_lidar, dtype=np.float64)
    if T_cam_lidar.shape != (4, 4):
        raise ValueError(f"T_cam_lidar must be (4, 4), got {T_cam_lidar.shape}")
    p_cam = apply(T_cam_lidar, points)  # (N, 3)
    front = np.flatnonzero(p_cam[:, 2] > min_depth)
    p_front = p_cam[front]
    uv, z = camera.project(p_front)
    keep = camera.in_image(uv) & camera.in_fov(p_front)
    return uv[keep], z[keep], front[keep].astype(np.int64)


def _normalise(values: np.ndarray, lo_pct: float = 2.0, hi_pct: float = 98.0) -> np.ndarray:
    """values (M,) -> [0, 1] by robust percentiles (a few outliers do not wash out the colours)."""
    if values.size == 0:
        return values.astype(np.float64)
    lo, hi = np.percentile(values, [lo_pct, hi_pct])
    if hi - lo < 1e-12:
        return np.full(values.shape, 0.5)
    return np.clip((values - lo) / (hi - lo), 0.0, 1.0)


def point_colors(values01: np.ndarray) -> np.ndarray:
    """[0, 1] (M,) -> (M, 3) uint8 RGB through cv2's JET colormap (0 blue, 1 red)."""
    lut = cv2.applyColorMap(np.arange(256, dtype=np.uint8)[:, None], cv2.COLORMAP_JET)[:, 0, ::-1]  # (256, 3) RGB
    return lut[np.round(np.asarray(values01) * 255).astype(np.int64)]


def draw_overlay(image_rgb: np.ndarray, points: np.ndarray, camera: PinholeCamera, T_cam_lidar: np.ndarray,
                 color: str = "depth", intensity: np.ndarray | None = None, radius: int = 2,
                 alpha: float = 1.0, min_depth: float = 0.5) -> np.ndarray:
    """Draw the projected points on a copy of image_rgb (H, W, 3) uint8 -> (H, W, 3) uint8 RGB.

    color="depth": JET on inverse depth (near red, far blue); "intensity": JET on intensity (N,).
    Far points are drawn first so near ones end up on top. alpha blends the dots over the image.
    """
    image_rgb = np.asarray(image_rgb)
    if image_rgb.dtype != np.uint8 or image_rgb.ndim != 3 or image_rgb.shape[2] != 3:
        raise ValueError(f"image must be (H, W, 3) uint8, got {image_rgb.shape} {image_rgb.dtype}")
    if image_rgb.shape[:2] != (camera.height, camera.width):
        raise ValueError(f"image is {image_rgb.shape[1]}x{image_rgb.shape[0]} but the camera is "
                         f"{camera.width}x{camera.height}")
    if color not in COLORS:
        raise ValueError(f"color must be one of {COLORS}, got {color!r}")
    if not 0.0 <= alpha <= 1.0:
        raise ValueError(f"alpha must be in [0, 1], got {alpha}")
    if color == "intensity":
        if intensity is None:
            raise ValueError("color='intensity' needs the intensity array")
        intensity = np.asarray(intensity, dtype=np.float64).reshape(-1)
        if intensity.shape[0] != np.asarray(points).shape[0]:
            raise ValueError(f"intensity must be ({np.asarray(points).shape[0]},), got {intensity.shape}")
    uv, depth, index = project_cloud(points, camera, T_cam_lidar, min_depth)
    values = _normalise(1.0 / depth) if color == "depth" else _normalise(intensity[index])
    rgb = point_colors(values)
    order = np.argsort(-depth, kind="stable")  # far first
    layer = np.ascontiguousarray(image_rgb.copy())
    shift = 4  # sub-pixel centres: cv2 takes fixed-point coordinates with 4 fractional bits
    centres = np.round(uv[order] * (1 << shift)).astype(np.int64)  # (M, 2)
    colours = rgb[order].tolist()
    r = max(int(radius), 0)
    for (u, v), c in zip(centres.tolist(), colours):
        cv2.circle(layer, (u, v), r << shift, c, thickness=-1, lineType=cv2.LINE_AA, shift=shift)
    if alpha >= 1.0:
        return layer
    return cv2.addWeighted(layer, alpha, image_rgb, 1.0 - alpha, 0.0)
