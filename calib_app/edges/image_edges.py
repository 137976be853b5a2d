"""Image edges and their distance potential: where a projected LiDAR outline point should land.

The edge map is Canny on the blurred image's strongest colour gradient (CIE Lab) with thresholds from the gradient
statistics, minus short contours (texture, foliage speckle). The potential of a pixel is exp(-d / sigma),
d = distance to the nearest edge pixel (cv2.distanceTransform): 1 on an edge, falling smoothly away from it. A
large sigma gives a wide basin for a coarse search; a small one a sharp peak for the final steps — so sigma
follows the search scale.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from calib_app.config import Config


@dataclass(frozen=True)
class ImageEdgeConfig(Config):
    """blur_px: Gaussian sigma before Canny; low/high_quantile: Canny thresholds as quantiles of the gradient
    magnitude; min_contour_px: connected edge chains with fewer pixels are dropped; color: use the strongest CIE Lab
    channel gradient per pixel instead of the gray one."""

    blur_px: float = 1.5
    low_quantile: float = 0.80
    high_quantile: float = 0.92
    min_contour_px: int = 30
    color: bool = True


def to_gray(image: np.ndarray) -> np.ndarray:
    """RGB (H, W, 3) or gray (H, W) uint8 -> gray (H, W) uint8."""
    img = np.asarray(image)
    if img.dtype != np.uint8:
        raise ValueError(f"image must be uint8, got {img.dtype}")
    if img.ndim == 3 and img.shape[2] == 3:
        return cv2.cvtColor(img, cv2.COLOR_RGB2GRAY)
    if img.ndim == 2:
        return img
    raise ValueError(f"image must be (H, W, 3) or (H, W), got {img.shape}")


def image_gradients(image: np.ndarray, config: ImageEdgeConfig = ImageEdgeConfig()) -> tuple[np.ndarray, np.ndarray]:
    """Sobel gradients (gx, gy) (H, W) float32 of the blurred image.

    Colour images: per pixel, the gradient of the CIE Lab channel with the largest magnitude (a grey rail against
    green grass has almost no gray-level contrast but a strong colour one). Gray images: the gray gradient.
    """
    img = np.asarray(image)
    if img.dtype != np.uint8:
        raise ValueError(f"image must be uint8, got {img.dtype}")
    if img.ndim == 3 and img.shape[2] == 3 and config.color:
        chans = cv2.cvtColor(img, cv2.COLOR_RGB2LAB).astype(np.float32)  # (H, W, 3), each channel 0..255
        chans = np.moveaxis(chans, 2, 0)  # (3, H, W)
    else:
        chans = to_gray(img).astype(np.float32)[None]  # (1, H, W)
    gxs, gys = [], []
    for c in chans:
        if config.blur_px > 0:
            c = cv2.GaussianBlur(c, (0, 0), config.blur_px)
        gxs.append(cv2.Sobel(c, cv2.CV_32F, 1, 0, ksize=3))
        gys.append(cv2.Sobel(c, cv2.CV_32F, 0, 1, ksize=3))
    gx, gy = np.stack(gxs), np.stack(gys)  # (C, H, W)
    best = np.argmax(gx * gx + gy * gy, axis=0)[None]  # (1, H, W)
    return np.take_along_axis(gx, best, 0)[0], np.take_along_axis(gy, best, 0)[0]


def detect_image_edges(image: np.ndarray, config: ImageEdgeConfig = ImageEdgeConfig()) -> np.ndarray:
    """Edge mask (H, W) bool of an RGB or gray uint8 image (Canny on image_gradients, short chains removed)."""
    gx, gy = image_gradients(image, config)
    mag = np.hypot(gx, gy)
    if not np.any(mag > 0):
        return np.zeros(gx.shape, dtype=bool)
    lo, hi = np.quantile(mag, [config.low_quantile, config.high_quantile])
    hi = max(float(hi), 1.0)
    lo = min(max(float(lo), 0.5), hi)
    scale = 16.0  # Canny takes int16 derivatives: keep sub-integer precision
    dx = np.clip(np.rint(gx * scale), -32767, 32767).astype(np.int16)
    dy = np.clip(np.rint(gy * scale), -32767, 32767).astype(np.int16)
    edges = cv2.Canny(dx, dy, lo * scale, hi * scale, L2gradient=True) > 0
    if config.min_contour_px > 1:
        n, labels, stats, _ = cv2.connectedComponentsWithStats(edges.astype(np.uint8), connectivity=8)
        keep = stats[:, cv2.CC_STAT_AREA] >= config.min_contour_px
        keep[0] = False
        edges = keep[labels]
    return edges


def oriented_edges(image: np.ndarray, edges: np.ndarray, config: ImageEdgeConfig = ImageEdgeConfig(),
                   overlap: float = 0.5) -> np.ndarray:
    """Split an edge mask by orientation: (2, H, W) bool, [0] = vertical-ish edge lines (gradient mostly along x),
    [1] = horizontal-ish lines (gradient mostly along y). A pixel is in both when the smaller gradient component is
    at least ``overlap`` times the larger one (diagonals, about 27..63 degrees)."""
    gx, gy = image_gradients(image, config)
    gx, gy = np.abs(gx), np.abs(gy)
    e = np.asarray(edges, dtype=bool)
    return np.stack([e & (gx >= overlap * gy), e & (gy >= overlap * gx)])  # (2, H, W)


def edge_distance(edges: np.ndarray) -> np.ndarray:
    """Distance in pixels (H, W) float32 from every pixel to the nearest edge pixel (inf-free: no edges -> 1e4)."""
    e = np.asarray(edges, dtype=bool)
    if e.ndim != 2:
        raise ValueError(f"edges must be (H, W), got {e.shape}")
    if not e.any():
        return np.full(e.shape, 1e4, dtype=np.float32)
    return cv2.distanceTransform((~e).astype(np.uint8), cv2.DIST_L2, cv2.DIST_MASK_PRECISE)


def edge_potential(distance: np.ndarray, sigma_px: float) -> np.ndarray:
    """exp(-d / sigma): (H, W) float32 in (0, 1], 1 on the edges."""
    if not sigma_px > 0:
        raise ValueError(f"sigma_px must be > 0, got {sigma_px}")
    return np.exp(-np.asarray(distance, dtype=np.float32) / np.float32(sigma_px))
