"""Pictures and scene geometry for the app, as numpy / cv2 (no viser): heatmaps with colour bars, the overlay and
edge views, cloud colours, frustum poses, candidate positions and the sampling-region outline.

The 3D scene's world frame is the LiDAR frame: a camera with extrinsic T_cam_lidar sits at T_lidar_cam =
inv(T_cam_lidar), which is what viser's frustum wants (wxyz, position of the camera in the parent frame).
"""

from __future__ import annotations

import threading
from dataclasses import dataclass

import cv2
import numpy as np

from calib_app.geometry.camera import PinholeCamera
from calib_app.geometry.se3 import camera_centres, invert, matrix_to_quat
from calib_app.overlay import point_colors, project_cloud

CLOUD_COLOURINGS = ("intensity", "height", "depth")
OVERLAY_COLOURINGS = ("depth", "intensity")
MAX_DISPLAY_POINTS = 100_000
_TEXT = (235, 235, 235)
_BG = (28, 28, 32)


# -------------------------------------------------------------------------------------------------------- colours
def colormap(values: np.ndarray, lo: float | None = None, hi: float | None = None,
             cmap: int = cv2.COLORMAP_TURBO) -> np.ndarray:
    """Values (...,) -> RGB uint8 (..., 3) through an OpenCV colour map; NaN -> dark grey. lo/hi default to the
    finite min / max."""
    v = np.asarray(values, dtype=np.float64)
    finite = np.isfinite(v)
    if lo is None:
        lo = float(v[finite].min()) if finite.any() else 0.0
    if hi is None:
        hi = float(v[finite].max()) if finite.any() else 1.0
    span = hi - lo if hi > lo else 1.0
    u8 = np.clip(np.nan_to_num((v - lo) / span, nan=0.0) * 255.0, 0, 255).astype(np.uint8)
    rgb = cv2.applyColorMap(u8.reshape(-1, 1), cmap)[:, 0, ::-1].reshape(v.shape + (3,))  # BGR -> RGB
    rgb = np.ascontiguousarray(rgb)
    rgb[~finite] = (60, 60, 60)
    return rgb


def subsample_for_display(n: int, max_points: int = MAX_DISPLAY_POINTS, seed: int = 0) -> np.ndarray:
    """Sorted indices (K,) of at most ``max_points`` of ``n`` points, the same every time for the same n."""
    if n <= max_points:
        return np.arange(n)
    return np.sort(np.random.default_rng(seed).choice(n, size=max_points, replace=False))


def cloud_colors(points: np.ndarray, intensity: np.ndarray | None, mode: str) -> np.ndarray:
    """Colours (N, 3) uint8 for a LiDAR cloud (N, 3): by ``intensity`` (grey-blue when the cloud has none),
    ``height`` (LiDAR z) or ``depth`` (range from the sensor); 2nd-98th percentile stretch."""
    if mode not in CLOUD_COLOURINGS:
        raise ValueError(f"cloud colouring must be one of {CLOUD_COLOURINGS}, got {mode!r}")
    p = np.asarray(points, dtype=np.float32)
    if mode == "intensity":
        if intensity is None:
            return np.tile(np.array([[150, 170, 200]], np.uint8), (p.shape[0], 1))
        v = np.asarray(intensity, dtype=np.float64)
    elif mode == "height":
        v = p[:, 2].astype(np.float64)
    else:
        v = np.linalg.norm(p, axis=1).astype(np.float64)
    if v.size == 0:
        return np.zeros((0, 3), np.uint8)
    lo, hi = np.percentile(v, [2, 98])
    return colormap(v, float(lo), float(hi))


# --------------------------------------------------------------------------------------------------- scene poses
def camera_pose_in_lidar(T_cam_lidar: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(wxyz (4,), position (3,)) of the camera in the LiDAR frame, i.e. of T_lidar_cam = inv(T_cam_lidar)."""
    T_lidar_cam = invert(np.asarray(T_cam_lidar, dtype=np.float64))
    x, y, z, w = matrix_to_quat(T_lidar_cam[:3, :3])
    return np.array([w, x, y, z]), T_lidar_cam[:3, 3].copy()


def frustum_fov_aspect(camera: PinholeCamera) -> tuple[float, float]:
    """Vertical field of view (radians) and aspect (width / height) of a pinhole camera, for viser frusta."""
    return float(2.0 * np.arctan2(camera.height / 2.0, camera.fy)), camera.width / camera.height


def candidate_positions(T_cam_lidar: np.ndarray) -> np.ndarray:
    """Camera centres (M, 3) in the LiDAR frame of candidate extrinsics T_cam_lidar (M, 4, 4): -R^T t."""
    return camera_centres(np.asarray(T_cam_lidar, dtype=np.float64).reshape(-1, 4, 4))


def candidate_axes(T_cam_lidar: np.ndarray) -> np.ndarray:
    """Optical axes (M, 3) (camera +z) of candidate extrinsics, in the LiDAR frame: third row of R."""
    T = np.asarray(T_cam_lidar, dtype=np.float64).reshape(-1, 4, 4)
    return T[:, 2, :3].copy()


_BOX_EDGES = np.array([[0, 1], [1, 3], [3, 2], [2, 0], [4, 5], [5, 7], [7, 6], [6, 4], [0, 4], [1, 5], [2, 6], [3, 7]])


def sampling_region_segments(T_center: np.ndarray, T_candidates: np.ndarray, fan_length: float = 2.0,
                             max_fan: int = 48) -> np.ndarray:
    """Line segments (L, 2, 3) in the LiDAR frame outlining where an iteration sampled.

    The box spans the candidates' camera centres, expressed in the camera frame of the iteration's centre (so it is
    aligned with the camera axes the sampling grid is built on); a fan of optical axes from the centre shows the
    sampled rotations (at most ``max_fan`` distinct ones).
    """
    T_center = np.asarray(T_center, dtype=np.float64)
    pos = candidate_positions(T_candidates)                              # (M, 3) LiDAR frame
    pos_c = pos @ T_center[:3, :3].T + T_center[:3, 3]                   # (M, 3) centre camera frame
    lo, hi = pos_c.min(axis=0), pos_c.max(axis=0)
    pad = np.where(hi - lo < 1e-6, 0.02, 0.0)                            # a flat grid still shows as a box
    lo, hi = lo - pad, hi + pad
    corners_c = np.array([[(hi if i & 4 else lo)[0], (hi if i & 2 else lo)[1], (hi if i & 1 else lo)[2]]
                          for i in range(8)])                            # (8, 3)
    T_lidar_center = invert(T_center)
    corners = corners_c @ T_lidar_center[:3, :3].T + T_lidar_center[:3, 3]
    box = corners[_BOX_EDGES]                                            # (12, 2, 3)
    axes = np.unique(np.round(candidate_axes(T_candidates), 6), axis=0)
    if axes.shape[0] > max_fan:
        axes = axes[np.linspace(0, axes.shape[0] - 1, max_fan).astype(int)]
    origin = T_lidar_center[:3, 3]
    fan = np.stack([np.broadcast_to(origin, axes.shape), origin + fan_length * axes], axis=1)  # (F, 2, 3)
    return np.concatenate([box, fan], axis=0).astype(np.float32)


# --------------------------------------------------------------------------------------------------- heatmaps
def _put(img: np.ndarray, text: str, org: tuple[int, int], scale: float = 0.42, color=_TEXT, thick: int = 1) -> None:
    cv2.putText(img, text, org, cv2.FONT_HERSHEY_SIMPLEX, scale, color, thick, cv2.LINE_AA)


def _fmt(v: float, span: float | None = None) -> str:
    """A short number; with ``span`` (the range it is shown in), enough digits to tell the ends apart."""
    if not np.isfinite(v):
        return "nan"
    if span is not None and span > 0:
        digits = int(np.clip(np.ceil(-np.log10(span)) + 1, 0, 8))
        return f"{v:.{digits}f}"
    return f"{v:.3g}" if abs(v) < 1000 else f"{v:.0f}"


def colour_bar(height: int, lo: float, hi: float, width: int = 14) -> np.ndarray:
    """A vertical colour bar (height, width + 58, 3) uint8 from ``hi`` (top) to ``lo`` (bottom) with both labels."""
    bar = np.full((height, width + 58, 3), _BG, np.uint8)
    ramp = colormap(np.linspace(1.0, 0.0, max(height - 20, 2)), 0.0, 1.0)  # (h', 3)
    bar[10:10 + ramp.shape[0], 2:2 + width] = ramp[:, None, :]
    span = hi - lo
    _put(bar, _fmt(hi, span), (width + 5, 16), 0.36)
    _put(bar, _fmt(lo, span), (width + 5, height - 6), 0.36)
    return bar


def draw_heatmap(values: np.ndarray, chosen: tuple[int, int] | None = None, *, title: str = "",
                 row_label: str = "", col_label: str = "", row_ticks: tuple[float, float] | None = None,
                 col_ticks: tuple[float, float] | None = None, cell_px: int | None = None,
                 lo: float | None = None, hi: float | None = None) -> np.ndarray:
    """A score grid (R, C) as an RGB uint8 image: one coloured cell per entry (row 0 at the top), the ``chosen``
    (row, col) cell outlined in white with a cross, a colour bar, a title, the axis names and their first / last
    values. NaN cells (no candidate there) are dark grey.
    """
    v = np.asarray(values, dtype=np.float64)
    if v.ndim != 2 or v.size == 0:
        raise ValueError(f"heatmap values must be a non-empty (R, C) array, got {v.shape}")
    rows, cols = v.shape
    if cell_px is None:
        cell_px = int(np.clip(216 // max(rows, cols), 16, 64))
    finite = v[np.isfinite(v)]
    lo = (float(finite.min()) if finite.size else 0.0) if lo is None else lo
    hi = (float(finite.max()) if finite.size else 1.0) if hi is None else hi
    cells = colormap(v, lo, hi)                                                        # (R, C, 3)
    grid = np.repeat(np.repeat(cells, cell_px, axis=0), cell_px, axis=1)              # (R*px, C*px, 3)
    grid[::cell_px, :] = _BG                                                           # cell borders
    grid[:, ::cell_px] = _BG
    if chosen is not None:
        r, c = int(chosen[0]), int(chosen[1])
        if 0 <= r < rows and 0 <= c < cols:
            cv2.rectangle(grid, (c * cell_px + 1, r * cell_px + 1), ((c + 1) * cell_px - 2, (r + 1) * cell_px - 2),
                          (255, 255, 255), 2)
            cv2.drawMarker(grid, (c * cell_px + cell_px // 2, r * cell_px + cell_px // 2), (0, 0, 0),
                           cv2.MARKER_CROSS, max(cell_px // 2, 6), 2)
    top, left, bottom = 40, 52, 34
    gh, gw = grid.shape[:2]
    bar = colour_bar(gh, lo, hi)
    canvas = np.full((top + gh + bottom, left + gw + 8 + bar.shape[1] + 4, 3), _BG, np.uint8)
    canvas[top:top + gh, left:left + gw] = grid
    canvas[top:top + gh, left + gw + 8:left + gw + 8 + bar.shape[1]] = bar
    _put(canvas, title, (4, 15), 0.45)
    if row_label or col_label:
        _put(canvas, f"rows: {row_label}   cols: {col_label}", (4, 32), 0.38, (190, 190, 190))
    if col_ticks is not None:
        _put(canvas, _fmt(col_ticks[0]), (left, top + gh + 14), 0.36)
        s = _fmt(col_ticks[1])
        _put(canvas, s, (left + gw - 7 * len(s), top + gh + 14), 0.36)
    if col_label:
        _put(canvas, col_label, (max(left + gw // 2 - 4 * len(col_label), 2), top + gh + 29), 0.38)
    if row_ticks is not None:
        _put(canvas, _fmt(row_ticks[0]), (4, top + 12), 0.36)
        _put(canvas, _fmt(row_ticks[1]), (4, top + gh - 2), 0.36)
    if row_label:
        _put(canvas, row_label.split(" ")[0], (4, top + gh // 2 + 4), 0.38)
    return canvas


def draw_score_curve(x: np.ndarray, scores: np.ndarray, chosen: int | None = None, *, title: str = "",
                     x_label: str = "", size: tuple[int, int] = (300, 170)) -> np.ndarray:
    """Best score per sampled value (e.g. the score over the angles) as a small RGB line plot, the chosen point
    ringed. x: (K,), scores: (K,) (NaN allowed)."""
    x = np.asarray(x, dtype=np.float64).reshape(-1)
    s = np.asarray(scores, dtype=np.float64).reshape(-1)
    if x.shape != s.shape or x.size == 0:
        raise ValueError(f"x and scores must be the same non-empty (K,), got {x.shape} and {s.shape}")
    w, h = size
    img = np.full((h, w, 3), _BG, np.uint8)
    left, right, top, bottom = 56, 10, 24, 34
    pw, ph = w - left - right, h - top - bottom
    cv2.rectangle(img, (left, top), (left + pw, top + ph), (90, 90, 96), 1)
    ok = np.isfinite(s)
    lo, hi = (float(s[ok].min()), float(s[ok].max())) if ok.any() else (0.0, 1.0)
    span = hi - lo if hi > lo else 1.0
    xlo, xhi = float(x.min()), float(x.max())
    xspan = xhi - xlo if xhi > xlo else 1.0
    px = (left + (x - xlo) / xspan * pw).astype(int) if x.size > 1 else np.full(1, left + pw // 2)
    py = np.where(ok, top + ph - (np.nan_to_num(s, nan=lo) - lo) / span * ph, top + ph).astype(int)
    colours = colormap(s, lo, hi)
    for i in range(x.size - 1):
        if ok[i] and ok[i + 1]:
            cv2.line(img, (int(px[i]), int(py[i])), (int(px[i + 1]), int(py[i + 1])), (200, 200, 200), 1, cv2.LINE_AA)
    for i in range(x.size):
        if ok[i]:
            cv2.circle(img, (int(px[i]), int(py[i])), 4, tuple(int(c) for c in colours[i]), -1, cv2.LINE_AA)
    if chosen is not None and 0 <= chosen < x.size and ok[chosen]:
        cv2.circle(img, (int(px[chosen]), int(py[chosen])), 8, (255, 255, 255), 2, cv2.LINE_AA)
    _put(img, title, (4, 16), 0.45)
    _put(img, _fmt(hi, hi - lo), (2, top + 8), 0.34)
    _put(img, _fmt(lo, hi - lo), (2, top + ph), 0.34)
    _put(img, _fmt(xlo), (left, top + ph + 14), 0.34)
    sx = _fmt(xhi)
    _put(img, sx, (left + pw - 7 * len(sx), top + ph + 14), 0.34)
    if x_label:
        _put(img, x_label, (left + pw // 2 - 4 * len(x_label), top + ph + 28), 0.38)
    return img


def placeholder(text: str, size: tuple[int, int] = (300, 120)) -> np.ndarray:
    """A dark RGB image with one line of text (for "no run yet", "start: no candidates")."""
    img = np.full((size[1], size[0], 3), _BG, np.uint8)
    _put(img, text, (10, size[1] // 2), 0.45)
    return img


# ------------------------------------------------------------------------------------------------------ overlays
def display_camera(camera: PinholeCamera, max_width: int) -> tuple[PinholeCamera, float]:
    """The camera scaled so the image is at most ``max_width`` px wide, and the scale used (<= 1)."""
    s = min(1.0, max_width / camera.width)
    return (camera if s == 1.0 else camera.scaled(s)), s


def resize_for_display(image: np.ndarray, camera: PinholeCamera, display: PinholeCamera) -> np.ndarray:
    if display.size == camera.size:
        return np.ascontiguousarray(image)
    return cv2.resize(image, display.size, interpolation=cv2.INTER_AREA)


def edge_view(gray_edges: np.ndarray, image: np.ndarray, lidar_edge_points: np.ndarray, camera: PinholeCamera,
              T_cam_lidar: np.ndarray, radius: int = 1) -> np.ndarray:
    """Image edges (cyan) against projected LiDAR depth-edge points (magenta) on a darkened image, RGB uint8.

    gray_edges: (H, W) bool edge map of ``image`` (H, W, 3); lidar_edge_points: (E, 3) in the LiDAR frame.
    Where the two line up, the calibration is right.
    """
    out = (np.asarray(image, dtype=np.float32) * 0.35).astype(np.uint8)
    out[np.asarray(gray_edges, dtype=bool)] = (0, 230, 255)
    pts = np.asarray(lidar_edge_points, dtype=np.float64).reshape(-1, 3)
    if pts.shape[0]:
        T = np.asarray(T_cam_lidar, dtype=np.float64)
        p_cam = pts @ T[:3, :3].T + T[:3, 3]
        keep = camera.in_frustum(p_cam)
        uv, _ = camera.project(p_cam[keep])
        uvi = np.round(uv).astype(int)
        if radius <= 0:
            out[uvi[:, 1], uvi[:, 0]] = (255, 40, 200)
        else:
            for u, v in uvi:
                cv2.circle(out, (int(u), int(v)), radius, (255, 40, 200), -1)
    return out


def _disc_offsets(radius: int) -> np.ndarray:
    """(D, 2) integer pixel offsets (dx, dy) of a filled disc of ``radius`` px (radius 0: one pixel)."""
    r = max(int(radius), 0)
    d = np.arange(-r, r + 1)
    dx, dy = np.meshgrid(d, d)
    keep = dx * dx + dy * dy <= r * r + r  # a little rounder than the strict disc for small radii
    return np.stack([dx[keep], dy[keep]], axis=1)


_FAR = np.iinfo(np.int32).max
_zbuffers = threading.local()


def _zbuffer(n: int) -> np.ndarray:
    """A (n,) int32 buffer filled with _FAR, kept per thread and size (overlay_dots leaves it filled again), so
    a full-size overlay does not allocate and fill 2.3 M entries on every nudge."""
    bufs = getattr(_zbuffers, "bufs", None)
    if bufs is None:
        bufs = _zbuffers.bufs = {}
    if n not in bufs:
        bufs.clear()
        bufs[n] = np.full(n, _FAR, np.int32)
    return bufs[n]


def overlay_dots(image_rgb: np.ndarray, points: np.ndarray, camera: PinholeCamera, T_cam_lidar: np.ndarray,
                 color: str = "depth", intensity: np.ndarray | None = None, radius: int = 2,
                 alpha: float = 1.0, window: tuple[int, int, int, int] | None = None) -> np.ndarray:
    """The overlay of calib_app.overlay.draw_overlay (same projection, the same JET colours on inverse depth or
    intensity, near points on top, ``alpha`` blend), with the dots splatted as filled discs in one vectorised pass
    instead of one cv2.circle call per point: ~20k visible points take a few ms instead of ~100 ms, which is what
    keeps a nudge's redraw interactive. (H, W, 3) uint8 in and out; with ``window`` = (u0, v0, u1, v1) only that
    part of the image, columns u0..u1-1 and rows v0..v1-1, is drawn and returned ((v1 - v0, u1 - u0, 3); the
    colours are still those of the whole image), which is all a zoomed view needs.
    """
    img = np.asarray(image_rgb)
    if img.dtype != np.uint8 or img.ndim != 3 or img.shape[2] != 3 or img.shape[:2] != (camera.height, camera.width):
        raise ValueError(f"image must be ({camera.height}, {camera.width}, 3) uint8, got {img.shape} {img.dtype}")
    if color not in OVERLAY_COLOURINGS:
        raise ValueError(f"color must be one of {OVERLAY_COLOURINGS}, got {color!r}")
    if color == "intensity" and intensity is None:
        raise ValueError("color='intensity' needs the intensity array")
    a, b, c, d = (0, 0, camera.width, camera.height) if window is None else (int(x) for x in window)
    if not (0 <= a < c <= camera.width and 0 <= b < d <= camera.height):
        raise ValueError(f"window {window} is not inside the {camera.width}x{camera.height} image")
    out = img[b:d, a:c].copy()
    uv, depth, index = project_cloud(points, camera, T_cam_lidar)
    if depth.size == 0:
        return out
    values = 1.0 / depth if color == "depth" else np.asarray(intensity, dtype=np.float64)[index]
    lo, hi = np.percentile(values, [2.0, 98.0])
    v01 = np.full(values.shape, 0.5) if hi - lo < 1e-12 else np.clip((values - lo) / (hi - lo), 0.0, 1.0)
    r = max(int(radius), 0)
    cu = np.rint(uv[:, 0]).astype(np.int32) - a                              # (M,) centres in the window
    cv = np.rint(uv[:, 1]).astype(np.int32) - b
    h, w = d - b, c - a
    near = (cu >= -r) & (cu < w + r) & (cv >= -r) & (cv < h + r)             # (M,) a disc reaches the window
    order = np.flatnonzero(near)[np.argsort(depth[near], kind="stable")]    # near first
    rgb = point_colors(v01[order])                                           # (M', 3) uint8, rank order
    _splat(out, cu[order], cv[order], rgb, r, alpha)
    return out


def _splat(out: np.ndarray, cu: np.ndarray, cv: np.ndarray, rgb: np.ndarray, radius: int, alpha: float) -> None:
    """Filled discs at int32 centres (cu, cv) (M,), nearest first, colours rgb (M, 3) uint8, into out (H, W, 3)
    uint8 in place: each pixel takes the nearest disc over it, blended by alpha (integer arithmetic)."""
    h, w = out.shape[:2]
    offs = _disc_offsets(radius).astype(np.int32)                           # (D, 2)
    u = cu[:, None] + offs[None, :, 0]                                       # (M, D)
    v = cv[:, None] + offs[None, :, 1]                                       # (M, D)
    inside = (u.view(np.uint32) < w) & (v.view(np.uint32) < h)               # negatives wrap to large
    flat_inside = inside.ravel()
    lin = (v * w + u).ravel()[flat_inside]                                   # (K,) pixel of each disc sample
    rank = (np.flatnonzero(flat_inside) // len(offs)).astype(np.int32)       # (K,) its point, 0 = nearest
    zbuf = _zbuffer(h * w)                                                   # (H*W,) nearest point per pixel
    np.minimum.at(zbuf, lin, rank)
    win = zbuf[lin] == rank                                                  # (K,) the nearest sample per pixel
    pix = lin[win]                                                           # (P,) covered pixels, each once
    owner = rank[win]                                                        # (P,) the point drawn there
    zbuf[lin] = _FAR                                                         # reset only what was written
    k = int(round(min(max(alpha, 0.0), 1.0) * 256))
    flat = out.reshape(-1)                                                   # (H*W*3,) view of out
    for ch in range(3):  # one colour plane at a time: 1-D gathers, several times faster than (P, 3) rows
        plane, colour = flat[ch::3], rgb[:, ch][owner]                       # (H*W,) strided view, (P,)
        if k >= 256:
            plane[pix] = colour
        else:
            mix = colour.astype(np.uint16) * k + plane[pix].astype(np.uint16) * (256 - k) + 128
            plane[pix] = (mix >> 8).astype(np.uint8)


# ---------------------------------------------------------------------------------------------- the overlay view
@dataclass(frozen=True)
class ViewMap:
    """Where a zoomed window of an image lies in the view (canvas_w x canvas_h px): view pixel x = ox + (u - u0) *
    sx for image column u, likewise y for rows. ``to_image`` maps a view position (0..1 each) back to the image's
    pixel (u, v), or None outside the image."""

    canvas_w: int
    canvas_h: int
    u0: float
    v0: float
    sx: float
    sy: float
    ox: float
    oy: float
    image_w: int
    image_h: int

    def to_image(self, x01: float, y01: float) -> tuple[float, float] | None:
        # pixel centres: view pixel x covers [x, x + 1), image pixel u is centred at u (OpenCV)
        u = self.u0 + (x01 * self.canvas_w - self.ox) / self.sx - 0.5
        v = self.v0 + (y01 * self.canvas_h - self.oy) / self.sy - 0.5
        if not (-0.5 <= u < self.image_w - 0.5 and -0.5 <= v < self.image_h - 0.5):
            return None
        return float(u), float(v)


@dataclass(frozen=True)
class ZoomWindow:
    """The part of an image a zoomed view shows: columns u0..u1-1 and rows v0..v1-1 (``box``), scaled by s and cut
    to the view at (shift_x, shift_y) inside the scaled part, placed at (ox, oy) in the view; ``view_map`` maps view
    positions back to image pixels."""

    box: tuple[int, int, int, int]
    out_size: tuple[int, int]
    shift: tuple[int, int]
    view_map: ViewMap


def zoom_geometry(image_w: int, image_h: int, canvas_w: int, canvas_h: int, zoom: float = 1.0, cx: float = 0.5,
                  cy: float = 0.5) -> ZoomWindow:
    """Where an image_w x image_h image lies in a canvas_w x canvas_h view (``zoom_window``), without the pixels:
    what a view needs drawn (``box``) before it is drawn."""
    w, h = int(image_w), int(image_h)
    cw, ch = max(int(canvas_w), 16), max(int(canvas_h), 16)
    s = min(cw / w, ch / h) * max(float(zoom), 1.0)
    win_w, win_h = min(w, cw / s), min(h, ch / s)                       # the image window shown (image px)
    u0 = float(np.clip(cx * w - win_w / 2, 0, w - win_w))
    v0 = float(np.clip(cy * h - win_h / 2, 0, h - win_h))
    a, b = int(np.floor(u0)), int(np.floor(v0))
    c, d = min(w, int(np.ceil(u0 + win_w))), min(h, int(np.ceil(v0 + win_h)))
    out_w, out_h = max(1, int(round((c - a) * s))), max(1, int(round((d - b) * s)))
    ox = (cw - min(out_w, cw)) // 2 if win_w >= w else 0
    oy = (ch - min(out_h, ch)) // 2 if win_h >= h else 0
    shift_x, shift_y = int(round((u0 - a) * s)), int(round((v0 - b) * s))  # the window's start inside the crop
    sx, sy = out_w / (c - a), out_h / (d - b)
    vmap = ViewMap(cw, ch, a + shift_x / sx, b + shift_y / sy, sx, sy, ox, oy, w, h)
    return ZoomWindow((a, b, c, d), (out_w, out_h), (shift_x, shift_y), vmap)


def zoom_compose(crop: np.ndarray, zw: ZoomWindow) -> np.ndarray:
    """The view (canvas_h, canvas_w, 3) uint8 from the image's part ``crop`` (zw.box of it): scaled (nearest
    neighbour when magnified, INTER_AREA when shrunk, none at scale 1) and letterboxed in black."""
    vmap, (out_w, out_h), (shift_x, shift_y) = zw.view_map, zw.out_size, zw.shift
    cw, ch = vmap.canvas_w, vmap.canvas_h
    if (out_w, out_h) == (crop.shape[1], crop.shape[0]):
        scaled = crop
    else:
        interp = cv2.INTER_AREA if out_w < crop.shape[1] else cv2.INTER_NEAREST_EXACT
        scaled = cv2.resize(crop, (out_w, out_h), interpolation=interp)
    part = scaled[shift_y:shift_y + ch - vmap.oy, shift_x:shift_x + cw - vmap.ox]
    if part.shape[:2] == (ch, cw):
        return np.ascontiguousarray(part)
    view = np.zeros((ch, cw, 3), np.uint8)
    view[vmap.oy:vmap.oy + part.shape[0], vmap.ox:vmap.ox + part.shape[1]] = part
    return view


def zoom_window(image: np.ndarray, canvas_w: int, canvas_h: int, zoom: float = 1.0, cx: float = 0.5,
                cy: float = 0.5) -> tuple[np.ndarray, ViewMap]:
    """The image (H, W, 3) uint8 shown in a canvas_w x canvas_h view: at zoom 1 the whole image fitted (letterboxed
    in black), at zoom z that magnified z times about the image point (cx * W, cy * H) (kept inside the image);
    magnified pixels stay sharp squares (nearest neighbour), a shrunk image is averaged (INTER_AREA). Returns the
    view (canvas_h, canvas_w, 3) and its ViewMap."""
    zw = zoom_geometry(image.shape[1], image.shape[0], canvas_w, canvas_h, zoom, cx, cy)
    a, b, c, d = zw.box
    return zoom_compose(image[b:d, a:c], zw), zw.view_map


def mark_points(image: np.ndarray, uv: np.ndarray, labels: list[str], color=(255, 255, 0),
                size: int = 14) -> np.ndarray:
    """Crosses with labels at image pixels uv (K, 2), drawn on a copy of image (H, W, 3) uint8 (picked points)."""
    out = np.ascontiguousarray(image).copy()
    for (u, v), text in zip(np.asarray(uv, dtype=np.float64).reshape(-1, 2), labels):
        p = (int(round(u)), int(round(v)))
        cv2.drawMarker(out, p, (0, 0, 0), cv2.MARKER_CROSS, size + 4, 4)
        cv2.drawMarker(out, p, color, cv2.MARKER_CROSS, size, 2)
        _put(out, text, (p[0] + 8, p[1] - 8), 0.6, color, 2)
    return out


def nearest_on_ray(points: np.ndarray, origin: np.ndarray, direction: np.ndarray,
                   max_angle_deg: float = 0.5) -> int | None:
    """Index of the point (N, 3) a click ray (origin (3,), direction (3,)) picks: of the points within
    ``max_angle_deg`` of the ray, in front of its origin, the nearest to the origin; None when there is none."""
    d = np.asarray(direction, dtype=np.float64)
    d = d / max(np.linalg.norm(d), 1e-12)
    rel = np.asarray(points, dtype=np.float64) - np.asarray(origin, dtype=np.float64)
    along = rel @ d
    dist = np.linalg.norm(rel, axis=1)
    ok = (along > 0) & (dist > 1e-6)
    cos = np.where(ok, along / np.maximum(dist, 1e-12), -1.0)
    near = np.flatnonzero(cos >= np.cos(np.radians(max_angle_deg)))
    if near.size == 0:
        return None
    return int(near[np.argmin(dist[near])])
