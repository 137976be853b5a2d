"""1 - NID of LiDAR intensity against the image: the normalised information distance of histogram-equalised
intensity and gray values over the points a camera sees, as koide3's direct_visual_lidar_calibration scores an
extrinsic. It shares nothing with the edge objective (no outlines, no image edges), so it is the second opinion the
calibration's held-out guard asks before keeping a move (``calib_app.calibrate.evidence``), and one of the objective
study's candidates (``calib_app.studies.objectives``).

Three steps, as every study objective: ``NID().prepare(frame)`` (a pinhole ``Frame`` with intensity) ->
``anchor(state, T)`` (the points seen at T (4, 4), z-buffered) -> ``score(anchored, T_cand (M, 4, 4))`` (M,).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import cv2
import numpy as np

from calib_app.geometry.camera import PinholeCamera
from calib_app.geometry.se3 import apply, apply_planes
from calib_app.retrieval.frames import Frame

# the focal length (px) the edge scorer's pixel defaults were tuned at (KITTI); scaled pixel sizes follow f / F_REF
F_REF = 721.5
# cv2.remap takes maps shorter than SHRT_MAX; longer sample sets are read at the nearest pixel
REMAP_MAX = 32000
# candidates projected at once by NID
NID_CHUNK = 64


def project(camera: PinholeCamera, points: np.ndarray, T_cand: np.ndarray) -> tuple[np.ndarray, ...]:
    """Pinhole projections of points (A, 3) under T_cand (M, 4, 4): u, v, z, each (M, A) float32."""
    pc = apply_planes(T_cand, points)  # (M, 3, A) float32
    z = pc[:, 2]
    zs = np.where(z > 1e-3, z, 1.0)
    return camera.fx * pc[:, 0] / zs + camera.cx, camera.fy * pc[:, 1] / zs + camera.cy, z


def scaled_kernel(fx: float) -> tuple[int, int]:
    """The edge scorer's (7, 3) px z-buffer kernel scaled by fx / F_REF, odd sizes."""
    k = fx / F_REF
    return int(7 * k) | 1, int(3 * k) | 1


def equalise(x: np.ndarray) -> np.ndarray:
    """(N,) values -> (N,) float32 ranks / N in [0, 1): histogram equalisation of a sample."""
    ranks = np.argsort(np.argsort(x, kind="stable"), kind="stable")
    return (ranks / max(len(x), 1)).astype(np.float32)


def zbuffer_visible(camera: PinholeCamera, points: np.ndarray, T_cam_lidar: np.ndarray, kernel: tuple[int, int],
                    occlusion_rel: float = 0.05, occlusion_m: float = 0.3, min_depth_m: float = 1.0) -> np.ndarray:
    """Indices (V,) int64, ascending, of the points (N, 3) the camera sees at T_cam_lidar (4, 4): in the image,
    at least min_depth_m ahead, not behind the min-filtered (kernel (h, w) px) z-buffer of the cloud, the nearest one
    per pixel (as the edge scorer's anchor set, over all points)."""
    pc = apply(T_cam_lidar, points)
    uv, z, inside = camera.project_in_frustum(pc, min_depth=min_depth_m)
    H, W = camera.height, camera.width
    idx = np.flatnonzero(inside)
    u = np.rint(uv[idx, 0]).astype(np.int64)
    v = np.rint(uv[idx, 1]).astype(np.int64)
    depth = np.full(H * W, 1e6, np.float32)
    np.minimum.at(depth, v * W + u, z[idx].astype(np.float32))
    depth = cv2.erode(depth.reshape(H, W), np.ones(kernel, np.uint8))  # (H, W)
    seen = z[idx] <= depth[v, u] * (1 + occlusion_rel) + occlusion_m
    idx, u, v = idx[seen], u[seen], v[seen]
    order = np.argsort(z[idx], kind="stable")
    _, first = np.unique((v * W + u)[order], return_index=True)
    return np.sort(idx[order[first]])


@dataclass(frozen=True, eq=False)
class NIDState:
    """NID's per-frame state: camera; gray (H, W) float32 equalised image in [0, 1); points (N, 3) and intensity
    (N,) beyond the minimum range; kernel (h, w) px of the z-buffer. After ``anchor``: anchor_points (A, 3) seen at
    the anchor pose, anchor_levels (A,) int64 their equalised intensity bins."""

    camera: PinholeCamera
    gray: np.ndarray
    points: np.ndarray
    intensity: np.ndarray
    kernel: tuple[int, int]
    anchor_points: np.ndarray | None = None
    anchor_levels: np.ndarray | None = None


@dataclass(frozen=True)
class NID:
    """1 - NID of histogram-equalised LiDAR intensity against the equalised gray image (bins x bins joint histogram,
    linear soft binning of the image value), over the points seen at the anchor pose beyond min_range_m, as
    koide3's direct_visual_lidar_calibration. blur_rel: Gaussian blur of the image, a fraction of fx (0: none)."""

    name: str = "nid"
    bins: int = 16
    blur_rel: float = 0.0
    min_range_m: float = 2.5

    def prepare(self, frame: Frame) -> NIDState:
        if frame.intensity is None:
            raise ValueError("NID needs the LiDAR intensity (frame.intensity is None)")
        gray = frame.image if frame.image.ndim == 2 else cv2.cvtColor(frame.image, cv2.COLOR_RGB2GRAY)
        gray = cv2.equalizeHist(gray).astype(np.float32) / 256.0
        if self.blur_rel > 0:
            gray = cv2.GaussianBlur(gray, (0, 0), self.blur_rel * frame.camera.fx)
        keep = np.linalg.norm(frame.points, axis=1) > self.min_range_m
        return NIDState(frame.camera, gray, frame.points[keep], frame.intensity[keep],
                        scaled_kernel(frame.camera.fx))

    def anchor(self, prepared: NIDState, T_cam_lidar: np.ndarray) -> NIDState:
        idx = zbuffer_visible(prepared.camera, prepared.points, T_cam_lidar, prepared.kernel)
        levels = np.minimum((equalise(prepared.intensity[idx]) * self.bins).astype(np.int64), self.bins - 1)
        return dataclasses.replace(prepared, anchor_points=prepared.points[idx], anchor_levels=levels)

    def score(self, anchored: NIDState, T_cand: np.ndarray) -> np.ndarray:
        H, W = anchored.gray.shape
        out = np.empty(len(T_cand))
        for s in range(0, len(T_cand), NID_CHUNK):
            u, v, z = project(anchored.camera, anchored.anchor_points, T_cand[s:s + NID_CHUNK])
            for j in range(u.shape[0]):
                ok = (z[j] > 0.5) & (u[j] >= 0) & (u[j] <= W - 1) & (v[j] >= 0) & (v[j] <= H - 1)
                values = sample_gray(anchored.gray, u[j][ok], v[j][ok])
                out[s + j] = 1.0 - nid(anchored.anchor_levels[ok], values, self.bins)
        return out


def sample_gray(gray: np.ndarray, u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """gray (H, W) float32 at (u, v) (K,) inside the image: bilinear (cv2.remap), nearest when K >= REMAP_MAX."""
    if len(u) < REMAP_MAX:
        return cv2.remap(gray, u.reshape(1, -1), v.reshape(1, -1), cv2.INTER_LINEAR)[0]
    return gray[np.rint(v).astype(np.int64), np.rint(u).astype(np.int64)]


def nid(levels: np.ndarray, values: np.ndarray, bins: int) -> float:
    """The normalised information distance (H - MI) / H of LiDAR intensity bins levels (K,) int64 and image values
    (K,) in [0, 1), the image value binned linearly between its two nearest bin centres; 0 = one determines the
    other."""
    x = values * bins - 0.5
    i0 = np.floor(x).astype(np.int64)
    frac = x - i0
    lo = np.clip(i0, 0, bins - 1)
    hi = np.clip(i0 + 1, 0, bins - 1)
    hist = np.bincount(levels * bins + lo, 1 - frac, bins * bins) + np.bincount(levels * bins + hi, frac, bins * bins)
    p = hist / max(hist.sum(), 1e-9)
    joint = entropy(p)
    mutual = entropy(p.reshape(bins, bins).sum(1)) + entropy(p.reshape(bins, bins).sum(0)) - joint
    return (joint - mutual) / max(joint, 1e-9)


def entropy(p: np.ndarray) -> float:
    """-sum p log p over the non-zero entries of a probability vector p."""
    q = p[p > 0]
    return float(-np.sum(q * np.log(q)))


