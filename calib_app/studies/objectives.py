"""The objective study's candidate objectives: each scores candidate extrinsics of one frame, higher is better.

Every objective has ``name`` and three steps:
    prepare(frame) -> P          the per-frame work (edges, gradient maps, equalised images), once per frame;
    anchor(P, T) -> S            the set of LiDAR points seen at T (4, 4), fixed while candidates are scored;
    score(S, T_cand) -> (M,)     the scores of candidates T_cand (M, 4, 4) float64.
Frames are the engine's ``Frame`` with a pinhole camera (``pinhole`` undistorts one first). The candidates
(docs/objective-study.md#candidates): ``Edge`` (the edge scorer's alignment at a fixed potential width), ``NID``
(1 - normalised information distance of LiDAR intensity against the gray image), ``Grad`` (outline points on the
image gradient across the outline), ``Combo`` (a weighted sum) and ``FrameMean`` (the mean over frames of one
camera). ``OBJECTIVES`` names the study's candidates.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any, Protocol

import cv2
import numpy as np

from calib_app.calibrate.inputs import undistorted_image
from calib_app.edges.image_edges import ImageEdgeConfig, image_gradients
from calib_app.edges.scorer import EdgePrepared, EdgeScorer, EdgeScorerConfig, edge_alignment
from calib_app.geometry.camera import PinholeCamera
from calib_app.geometry.se3 import apply
from calib_app.retrieval.frames import Frame

# the focal length (px) the edge scorer's pixel defaults were tuned at (KITTI); scaled pixel sizes follow f / F_REF
F_REF = 721.5
# cv2.remap takes maps shorter than SHRT_MAX; longer sample sets are read at the nearest pixel
REMAP_MAX = 32000
# candidates projected at once by NID
NID_CHUNK = 64


class Objective(Protocol):
    """What the compass search and the studies need of a candidate objective (module docstring)."""

    name: str

    def prepare(self, frame: Any) -> Any: ...

    def anchor(self, prepared: Any, T_cam_lidar: np.ndarray) -> Any: ...

    def score(self, anchored: Any, T_cand: np.ndarray) -> np.ndarray: ...


# ----------------------------------------------------------------------------------------------------- helpers
def pinhole(frame: Frame) -> Frame:
    """The frame with its image undistorted with its own K (``undistorted_image``); a pinhole frame as is."""
    image, camera = undistorted_image(frame.image, frame.camera)
    if image is frame.image:
        return frame
    return dataclasses.replace(frame, image=image, camera=camera)


def project(camera: PinholeCamera, points: np.ndarray, T_cand: np.ndarray) -> tuple[np.ndarray, ...]:
    """Pinhole projections of points (A, 3) under T_cand (M, 4, 4): u, v, z, each (M, A) float32."""
    R = T_cand[:, :3, :3].astype(np.float32)
    t = T_cand[:, None, :3, 3].astype(np.float32)
    pc = np.einsum("mij,aj->mai", R, points.astype(np.float32)) + t  # (M, A, 3)
    z = pc[..., 2]
    zs = np.where(z > 1e-3, z, 1.0)
    return camera.fx * pc[..., 0] / zs + camera.cx, camera.fy * pc[..., 1] / zs + camera.cy, z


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
    uv, z = camera.project(pc)
    H, W = camera.height, camera.width
    idx = np.flatnonzero(camera.in_frustum(pc, min_depth=min_depth_m, max_depth=np.inf))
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


# -------------------------------------------------------------------------------------------------------- edge
@dataclass(frozen=True, eq=False)
class EdgeState:
    """An edge objective's per-frame state: the scorer it built and its EdgePrepared (anchored after ``anchor``)."""

    scorer: EdgeScorer
    prepared: EdgePrepared


@dataclass(frozen=True)
class Edge:
    """The edge scorer's alignment (``edge_alignment`` over its anchor set) at a fixed potential width.

    sigma: px, or a fraction of fx when ``relative``; scaled: the scorer's pixel sizes (image blur, minimum contour
    length, z-buffer kernel) scaled by fx / F_REF.
    """

    name: str = "edge4px"
    sigma: float = 4.0
    relative: bool = False
    scaled: bool = False

    def prepare(self, frame: Frame) -> EdgeState:
        config = EdgeScorerConfig()
        if self.scaled:
            k = frame.camera.fx / F_REF
            image = dataclasses.replace(config.image, blur_px=1.5 * k, min_contour_px=int(30 * k))
            config = dataclasses.replace(config, image=image, zbuffer_kernel=scaled_kernel(frame.camera.fx))
        scorer = EdgeScorer(config)
        return EdgeState(scorer, scorer.prepare(frame))

    def anchor(self, prepared: EdgeState, T_cam_lidar: np.ndarray) -> EdgeState:
        sigma = self.sigma * prepared.prepared.camera.fx if self.relative else self.sigma
        state = prepared.scorer.anchored(prepared.prepared, T_cam_lidar)
        return EdgeState(prepared.scorer, dataclasses.replace(state, sigma_px=float(sigma)))

    def score(self, anchored: EdgeState, T_cand: np.ndarray) -> np.ndarray:
        state = anchored.prepared
        arrays = anchored.scorer.anchor_arrays(state)
        return edge_alignment(state.camera, state.distance, *arrays, T_cand, state.sigma_px, 512)


# --------------------------------------------------------------------------------------------------------- nid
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
        gray = cv2.cvtColor(frame.image, cv2.COLOR_RGB2GRAY)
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


# -------------------------------------------------------------------------------------------------------- grad
@dataclass(frozen=True)
class Grad:
    """Oriented gradients without Canny: the edge scorer's outline points (depth and reflectance edges) sampled on
    the image gradient component across the outline (abs(gx) for vertical outlines, abs(gy) for horizontal ones),
    the image blurred by blur_rel * fx (at least 0.8 px), normalised by the image's own 95th gradient percentile and
    capped at 1; the weighted mean over the anchor set."""

    name: str = "grad"
    blur_rel: float = 0.002

    def prepare(self, frame: Frame) -> EdgeState:
        scorer = EdgeScorer(EdgeScorerConfig(zbuffer_kernel=scaled_kernel(frame.camera.fx)))
        prepared = scorer.prepare(frame)
        blur = max(self.blur_rel * frame.camera.fx, 0.8)
        gx, gy = image_gradients(frame.image, ImageEdgeConfig(blur_px=blur))
        maps = np.stack([np.abs(gx), np.abs(gy)])  # (2, H, W)
        scale = np.quantile(np.hypot(gx, gy), 0.95) + 1e-6
        values = np.minimum(maps / scale, 1.0).astype(np.float32)
        return EdgeState(scorer, dataclasses.replace(prepared, distance=values))  # ``distance`` holds the values

    def anchor(self, prepared: EdgeState, T_cam_lidar: np.ndarray) -> EdgeState:
        return EdgeState(prepared.scorer, prepared.scorer.anchored(prepared.prepared, T_cam_lidar))

    def score(self, anchored: EdgeState, T_cand: np.ndarray) -> np.ndarray:
        state = anchored.prepared
        points, weights, channel, _ = anchored.scorer.anchor_arrays(state)
        C, H, W = state.distance.shape
        flat = state.distance.reshape(-1)  # (C*H*W,)
        u, v, z = project(state.camera, points, T_cand)  # (M, A)
        inside = (u >= 0) & (u <= W - 1) & (v >= 0) & (v <= H - 1) & (z > 0.1)
        uc = np.clip(u, 0, W - 1.001)
        vc = np.clip(v, 0, H - 1.001)
        u0 = uc.astype(np.int64)
        v0 = vc.astype(np.int64)
        du = uc - u0
        dv = vc - v0
        i = v0 * W + u0 + channel * H * W
        top = flat[i] * (1 - du) + flat[i + 1] * du
        bottom = flat[i + W] * (1 - du) + flat[i + W + 1] * du
        value = np.where(inside, top * (1 - dv) + bottom * dv, 0.0)
        return (value @ weights) / max(weights.sum(), 1e-9)


# ------------------------------------------------------------------------------------------ sums, frame means
@dataclass(frozen=True)
class Combo:
    """The weighted sum of several objectives, each prepared and anchored on its own."""

    name: str
    parts: tuple[Any, ...]
    weights: tuple[float, ...]

    def prepare(self, frame: Frame) -> list[Any]:
        return [p.prepare(frame) for p in self.parts]

    def anchor(self, prepared: list[Any], T_cam_lidar: np.ndarray) -> list[Any]:
        return [p.anchor(q, T_cam_lidar) for p, q in zip(self.parts, prepared)]

    def score(self, anchored: list[Any], T_cand: np.ndarray) -> np.ndarray:
        return sum(w * p.score(s, T_cand) for p, s, w in zip(self.parts, anchored, self.weights))


@dataclass(frozen=True)
class FrameMean:
    """The mean of ``objective`` over frames of one camera sharing one static extrinsic: prepare takes
    [(Frame, motion_T_lidar (4, 4))]; a candidate D @ static_T_cam_lidar is scored on frame i at it @ motion_i."""

    objective: Any

    @property
    def name(self) -> str:
        return f"multi:{self.objective.name}"

    def prepare(self, frames: list[tuple[Frame, np.ndarray]]) -> list[tuple[Any, np.ndarray]]:
        return [(self.objective.prepare(f), motion) for f, motion in frames]

    def anchor(self, prepared: list[tuple[Any, np.ndarray]], T_cam_lidar: np.ndarray) -> list[tuple[Any, np.ndarray]]:
        return [(self.objective.anchor(p, T_cam_lidar @ motion), motion) for p, motion in prepared]

    def score(self, anchored: list[tuple[Any, np.ndarray]], T_cand: np.ndarray) -> np.ndarray:
        return np.mean([self.objective.score(s, T_cand @ motion) for s, motion in anchored], axis=0)


EDGE_REL = Edge("edge_rel", 0.0055, relative=True, scaled=True)
OBJECTIVES: dict[str, Any] = {
    "edge4px": Edge("edge4px", 4.0),
    "edge_rel": EDGE_REL,
    "edge_rel2": Edge("edge_rel2", 0.0028, relative=True, scaled=True),
    "nid": NID(),
    "grad": Grad("grad", 0.002),
    "edge+nid": Combo("edge+nid", (EDGE_REL, NID()), (1.0, 1.0)),
    "edge+grad": Combo("edge+grad", (EDGE_REL, Grad("grad", 0.002)), (1.0, 1.0)),
}
