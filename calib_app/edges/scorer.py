"""Training-free scorer for real rigs: LiDAR depth outlines against image edges, normalised over a fixed anchor set.

score(T) = sum_p w_p * exp(-max(d_p(T) - s_p, 0) / sigma) / sum_p w_p over the ANCHOR set p, where
    p       LiDAR foreground depth-discontinuity points (lidar_edges.py) and reflectance edges (lane paint, dark
            doors in a light wall: reflectance_edges.py) that the camera sees at the anchor pose (in the image, not
            hidden behind nearer LiDAR points in a camera-view z-buffer, one point per pixel);
    w_p     capped jump weights (reflectance edges: capped contrast times reflectance_weight);
    d_p(T)  distance in pixels from the projection of p to the nearest image edge of the matching orientation
            (image_edges.py); a point behind the camera or outside the image contributes 0;
    s_p     the point's slack: half the angular gap between its near and far beam, in pixels. The true outline lies
            somewhere in that gap (a horizontal outline between two rings is only known to +-2..3 px on a 64-beam
            scan), so any edge within the slack counts as a full match;
    sigma   the potential width, tied to the search step (``at_scale``): wide for the first, coarse steps, sharp
            for the last.
The denominator is fixed: a candidate that pushes points out of view loses their share instead of being rewarded
for dropping the badly aligned ones, and one that brings new points into view gains nothing from them. That removes
the drift of a plain edge sum (the camera walking to wherever more points land on edges). The anchor set is rebuilt
between outer iterations (``anchored``).

Frames are anything with ``points (N, 3)``, ``image (H, W, 3) uint8`` and ``camera`` (a PinholeCamera) — the
engine's ``Frame``. ``prepare`` does the per-frame work once (edge detection on both sides); ``score`` is batched
over candidates ``T_cam_lidar (M, 4, 4)`` and follows the engine's Scorer interface (registered as ``edge``).
"""

from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass, field

import cv2
import numpy as np

from calib_app.config import Config
from calib_app.edges.image_edges import (
    ImageEdgeConfig,
    detect_image_edges,
    edge_distance,
    image_gradients,
    oriented_edges,
)
from calib_app.edges.lidar_edges import LidarEdgeConfig, LidarEdges, detect_depth_edges
from calib_app.edges.reflectance_edges import ReflectanceEdgeConfig, detect_reflectance_edges
from calib_app.geometry.camera import PinholeCamera
from calib_app.geometry.se3 import apply, apply_planes
from calib_app.io.images import undistorted_image
from calib_app.io.rings import rings_for
from calib_app.retrieval.schedule import Level, Schedule
from calib_app.retrieval.scorers import register_scorer


@dataclass(frozen=True)
class EdgeScorerConfig(Config):
    """Parameters of the edge-alignment scorer.

    sigma_px: potential width when no search scale was given; sigma_min_px / sigma_max_px clamp the scale-tied width;
        sigma_per_step: sigma = sigma_per_step * (pixel motion of one search step), clamped.
    slack_factor: slack = slack_factor * (half the near-far beam gap in pixels); 0 disables it.
    oriented: match outlines found along a ring (vertical in the image) only to vertical-ish image edges and those
        found across rings (horizontal) only to horizontal-ish ones, which halves the clutter each point can snap to.
    margin_px: anchor points must project this far inside the image.
    zbuffer_kernel: (height, width) px of the min filter that closes the gaps of the sparse LiDAR depth image.
    occlusion_rel / occlusion_m: an edge point is hidden when it lies further than
        (1 + occlusion_rel) * z_min + occlusion_m behind the nearest LiDAR depth around its pixel.
    max_depth_m: anchor points beyond are ignored.
    chunk: candidates scored at once (memory: chunk * anchors * 3 floats).
    reflectance_weight: weight factor of reflectance edges (reflectance_edges.py; needs frame.intensity); 0 = off.
    undistort: a distorted camera's image is undistorted once with its own K (``io.images.undistorted_image``) and
        scored with the pinhole camera, so that no candidate pays for the distortion model (the extrinsic is the
        same; the corners the undistortion leaves empty give no image edges).
    """

    lidar: LidarEdgeConfig = field(default_factory=LidarEdgeConfig)
    reflectance: ReflectanceEdgeConfig = field(default_factory=ReflectanceEdgeConfig)
    image: ImageEdgeConfig = field(default_factory=ImageEdgeConfig)
    reflectance_weight: float = 2.0
    sigma_px: float = 4.0
    sigma_min_px: float = 2.0
    sigma_max_px: float = 16.0
    sigma_per_step: float = 1.0
    slack_factor: float = 1.0
    oriented: bool = True
    margin_px: float = 2.0
    zbuffer_kernel: tuple[int, int] = (7, 3)
    occlusion_rel: float = 0.05
    occlusion_m: float = 0.3
    max_depth_m: float = 60.0
    chunk: int = 256
    undistort: bool = True


@dataclass(frozen=True, eq=False)
class EdgePrepared:
    """Per-frame state of the edge scorer.

    camera: the PinholeCamera; points: (N, 3) float32 whole cloud (for the z-buffer); edges: LidarEdges;
    image_edges: (H, W) bool; distance: (2, H, W) float32 px to the nearest image edge of each orientation
    ([0] vertical-ish, [1] horizontal-ish; both the whole edge map when not oriented); sigma_px: potential width;
    gradients: (gx, gy) (H, W) float32 image gradients (for refine.py's edge normals).
    Anchor (None until ``anchored``): T_anchor (4, 4); anchor (A,) int64 indices into ``edges``.
    """

    camera: PinholeCamera
    points: np.ndarray
    edges: LidarEdges
    image_edges: np.ndarray
    distance: np.ndarray
    sigma_px: float
    gradients: tuple[np.ndarray, np.ndarray] | None = None
    T_anchor: np.ndarray | None = None
    anchor: np.ndarray | None = None
    cache: dict = field(default_factory=dict, repr=False)  # per-level anchored states, see EdgeScorer.score

    @property
    def n_anchor(self) -> int:
        return 0 if self.anchor is None else int(self.anchor.shape[0])


class EdgeScorer:
    """LiDAR depth outlines vs image edges (see module docstring). Higher is better; scores lie in [0, 1]."""

    name = "edge"

    def __init__(self, config: EdgeScorerConfig | None = None):
        self.config = EdgeScorerConfig() if config is None else config
        self.last_timings: dict[str, float] = {}

    # ------------------------------------------------------------------------------------------------ per frame
    def prepare(self, frame, T_anchor: np.ndarray | None = None) -> EdgePrepared:
        """Detect edges on both sides; anchor at T_anchor (4, 4) when given."""
        camera = frame.camera
        if not isinstance(camera, PinholeCamera):
            raise ValueError(f"frame.camera must be a PinholeCamera, got {type(camera).__name__}")
        points = np.asarray(frame.points, dtype=np.float32)
        if points.ndim != 2 or points.shape[1] != 3:
            raise ValueError(f"frame.points must be (N, 3), got {points.shape}")
        image = np.asarray(frame.image)
        if image.shape[:2] != (camera.height, camera.width):
            raise ValueError(f"frame.image is {image.shape[1]}x{image.shape[0]}, "
                             f"but the camera is {camera.width}x{camera.height}")
        image, camera, valid = _pinhole_view(image, camera) if self.config.undistort else (image, camera, None)
        rings = rings_for(points, getattr(frame, "ring", None))  # the file's ring field when it has one
        edges = detect_depth_edges(points, self.config.lidar, rings)
        intensity = getattr(frame, "intensity", None)
        if self.config.reflectance_weight > 0 and intensity is not None:
            refl = detect_reflectance_edges(points, intensity, self.config.reflectance, rings)
            edges = _concat_edges(edges, refl, self.config.reflectance_weight)
        img_edges = detect_image_edges(image, self.config.image)
        if valid is not None:
            img_edges &= valid
        if self.config.oriented:
            split = oriented_edges(image, img_edges, self.config.image)
            distance = np.stack([edge_distance(split[0]), edge_distance(split[1])])  # (2, H, W)
        else:
            distance = np.repeat(edge_distance(img_edges)[None], 2, axis=0)  # (2, H, W)
        prepared = EdgePrepared(camera=camera, points=points, edges=edges, image_edges=img_edges, distance=distance,
                                sigma_px=float(self.config.sigma_px),
                                gradients=image_gradients(image, self.config.image))
        return prepared if T_anchor is None else self.anchored(prepared, T_anchor)

    def anchored(self, prepared: EdgePrepared, T_cam_lidar: np.ndarray) -> EdgePrepared:
        """The same state with the anchor set rebuilt at T_cam_lidar (4, 4): visible edge points, one per pixel."""
        T = _check_T(T_cam_lidar)
        keep = visible_edge_points(prepared.camera, prepared.points, prepared.edges, T, self.config)
        return dataclasses.replace(prepared, T_anchor=T, anchor=keep)

    def with_sigma(self, prepared: EdgePrepared, sigma_px: float) -> EdgePrepared:
        """The same state with the potential width set to sigma_px (clamped to [sigma_min_px, sigma_max_px])."""
        c = self.config
        sigma = float(np.clip(sigma_px, c.sigma_min_px, c.sigma_max_px))
        return prepared if sigma == prepared.sigma_px else dataclasses.replace(prepared, sigma_px=sigma)

    def sigma_for_scale(self, prepared: EdgePrepared, rot_step_rad: float, trans_step_m: float) -> float:
        """Potential width for a search step: the pixel motion of one rotation or translation step, clamped.

        Translation moves a point at depth z by f * t / z pixels; we use the lower quartile depth of the anchor set
        (near points move most, and they are the ones that constrain translation).
        """
        cam = prepared.camera
        f = 0.5 * (cam.fx + cam.fy)
        z_ref = 10.0
        if prepared.n_anchor and prepared.T_anchor is not None:
            z = apply(prepared.T_anchor, prepared.edges.points[prepared.anchor])[:, 2]
            z_ref = float(max(np.quantile(z, 0.25), 1.0))
        step_px = max(f * abs(rot_step_rad), f * abs(trans_step_m) / z_ref)
        c = self.config
        return float(np.clip(c.sigma_per_step * step_px, c.sigma_min_px, c.sigma_max_px))

    def at_scale(self, prepared: EdgePrepared, T_center: np.ndarray, rot_step_rad: float,
                 trans_step_m: float) -> EdgePrepared:
        """Re-anchor at T_center and tie sigma to the search step (what ``score`` does for each engine level)."""
        p = self.anchored(prepared, T_center)
        return self.with_sigma(p, self.sigma_for_scale(p, rot_step_rad, trans_step_m))

    # -------------------------------------------------------------------------------------------------- scoring
    def score(self, prepared: EdgePrepared, T_cand: np.ndarray, level=None) -> np.ndarray:
        """Scores (M,) float64 in [0, 1] of candidates T_cam_lidar (M, 4, 4).

        With ``level`` (the engine's SearchLevel) the state is re-anchored at the grid's centre ``level.T_center``
        (when a caller leaves it None: the middle candidate T_cand[M // 2], the zero offset of an odd grid) and
        sigma follows the level's largest step. Without it an anchored ``prepared`` is used as
        is, and an unanchored one is anchored at T_cand[M // 2].
        """
        T = np.asarray(T_cand, dtype=np.float64)
        if T.ndim == 2:
            T = T[None]
        if T.ndim != 3 or T.shape[1:] != (4, 4) or T.shape[0] == 0:
            raise ValueError(f"T_cand must be (M, 4, 4) with M > 0, got {np.asarray(T_cand).shape}")
        t0 = time.perf_counter()
        state = prepared
        if level is not None:
            center = getattr(level, "T_center", None)
            center = T[T.shape[0] // 2] if center is None else _check_T(center)
            state = self._level_state(prepared, center, level)
        elif prepared.anchor is None:
            state = self.anchored(prepared, T[T.shape[0] // 2])
        t1 = time.perf_counter()
        out = edge_alignment(state.camera, state.distance, *self.anchor_arrays(state), T, state.sigma_px,
                             self.config.chunk)
        self.last_timings = {"project_s": t1 - t0, "score_s": time.perf_counter() - t1,
                             "points_considered": state.n_anchor * T.shape[0]}
        return out

    def self_scores(self, prepared: EdgePrepared, T_cam_lidar: np.ndarray, sigma_px: float = 2.0) -> np.ndarray:
        """(M,) float64: each T_cam_lidar (M, 4, 4) scored anchored at itself (the outlines it sees) with a sharp
        potential: the fraction of its outline weight that lands on image edges. Ranks hypotheses that the
        fixed-anchor ``score`` cannot compare (they see different outlines)."""
        T = np.asarray(T_cam_lidar, dtype=np.float64).reshape(-1, 4, 4)
        out = np.empty(len(T))
        for i, Ti in enumerate(T):
            state = self.with_sigma(self.anchored(prepared, Ti), sigma_px)
            out[i] = self.score(state, Ti[None])[0]
        return out

    def anchor_arrays(self, state: EdgePrepared) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """The anchor set as (points (A, 3) float32, weights (A,) float32, maps (A,) int64, slack_px (A,) float32)."""
        e, a = state.edges, state.anchor
        f = 0.5 * (state.camera.fx + state.camera.fy)
        slack = (self.config.slack_factor * 0.5 * f * e.gap_rad[a]).astype(np.float32)
        return e.points[a], e.weights[a], e.direction[a].astype(np.int64), slack

    def _level_state(self, prepared: EdgePrepared, T_center: np.ndarray, level) -> EdgePrepared:
        steps_r = [s for s in level.rot_step_deg if s > 0] or [0.0]
        steps_t = [s for s in level.trans_step_m if s > 0] or [0.0]
        key = (T_center.tobytes(), float(max(steps_r)), float(max(steps_t)))
        state = prepared.cache.get(key)
        if state is None:
            state = self.at_scale(prepared, T_center, np.radians(max(steps_r)), max(steps_t))
            if len(prepared.cache) > 8:
                prepared.cache.clear()
            prepared.cache[key] = state
        return state


# --------------------------------------------------------------------------------------------------- functions
def fine_schedule(rot_range_deg: float = 2.8) -> Schedule:
    """The edge scorer's own plan around an initial extrinsic: rotation only (camera x, y, z), 9^3 candidates over
    +-rot_range_deg, then 7^3 over a quarter of it, then 5^3 over 1/14 of it (+-0.2 deg for the default); the
    translation stays fixed for refine.py's point-to-line LM to solve.

    Why rotation only: a translation error of 10 cm moves outlines by f t / z, under 10 px beyond 7 m, so at the
    coarse levels it hides in the blur, while a 6-DoF 3^6 grid with steps of several cm walks along the flat
    yaw/sideways and pitch/height valleys (measured on KITTI and synthetic frames: docs/benchmarks.md).
    """
    if not rot_range_deg > 0:
        raise ValueError(f"rot_range_deg must be > 0, got {rot_range_deg}")
    levels = ((rot_range_deg, 9), (rot_range_deg / 4.0, 7), (rot_range_deg / 14.0, 5))
    return Schedule(name="edge-fine", levels=tuple(Level(rot_range_deg=(r, r, r), rot_counts=(n, n, n))
                                                   for r, n in levels))


def visible_edge_points(camera: PinholeCamera, points: np.ndarray, edges: LidarEdges, T_cam_lidar: np.ndarray,
                        config: EdgeScorerConfig = EdgeScorerConfig()) -> np.ndarray:
    """The anchor set at T_cam_lidar: indices (A,) int64 into ``edges``, ascending.

    Kept: in front of the camera, inside the image by margin_px, not hidden behind nearer LiDAR points (camera-view
    z-buffer of the whole cloud, min-filtered to close the gaps between beams), and the nearest one per pixel.
    """
    T = _check_T(T_cam_lidar)
    H, W = camera.height, camera.width
    if len(edges) == 0:
        return np.zeros(0, np.int64)
    # z-buffer of the whole cloud
    pc = apply(T, points)
    uv, z, inside = camera.project_in_frustum(pc, min_depth=0.5)
    u = np.rint(uv[inside, 0]).astype(np.int64)
    v = np.rint(uv[inside, 1]).astype(np.int64)
    depth = np.full(H * W, 1e6, dtype=np.float32)
    np.minimum.at(depth, v * W + u, z[inside].astype(np.float32))
    kh, kw = config.zbuffer_kernel
    depth = cv2.erode(depth.reshape(H, W), np.ones((int(kh), int(kw)), np.uint8))  # (H, W) min filter
    # edge points in view and not occluded
    pe = apply(T, edges.points)
    uv_e, z_e = camera.project(pe)
    ok = (z_e > 0.5) & (z_e < config.max_depth_m) & camera.in_image(uv_e, margin=config.margin_px)
    idx = np.flatnonzero(ok)
    ue = np.rint(uv_e[idx, 0]).astype(np.int64)
    ve = np.rint(uv_e[idx, 1]).astype(np.int64)
    seen = z_e[idx] <= depth[ve, ue] * (1.0 + config.occlusion_rel) + config.occlusion_m
    idx, ue, ve = idx[seen], ue[seen], ve[seen]
    # one point per pixel: the nearest
    order = np.argsort(z_e[idx], kind="stable")
    _, first = np.unique((ve * W + ue)[order], return_index=True)
    return np.sort(idx[order[first]])


def edge_alignment(camera: PinholeCamera, distance: np.ndarray, points: np.ndarray, weights: np.ndarray,
                   maps: np.ndarray | None, slack_px: np.ndarray | None, T_cand: np.ndarray, sigma_px: float,
                   chunk: int = 256) -> np.ndarray:
    """sum_p w_p exp(-max(d_p - s_p, 0) / sigma) / sum_p w_p for each T in T_cand (M, 4, 4) -> (M,) float64.

    distance: (H, W) or (C, H, W) pixel distance maps, sampled bilinearly, channel maps[p] for point p (A,) (0 when
    None); points: (A, 3) LiDAR frame; weights: (A,); slack_px: (A,) or None. A point behind the camera or outside
    the image contributes 0 but stays in the denominator.
    """
    T = np.asarray(T_cand, dtype=np.float64)
    if T.ndim != 3 or T.shape[1:] != (4, 4):
        raise ValueError(f"T_cand must be (M, 4, 4), got {T.shape}")
    if not sigma_px > 0:
        raise ValueError(f"sigma_px must be > 0, got {sigma_px}")
    M = T.shape[0]
    pts = np.asarray(points, dtype=np.float32).reshape(-1, 3)
    A = pts.shape[0]
    w = np.asarray(weights, dtype=np.float32).reshape(-1)
    if w.shape != (A,):
        raise ValueError(f"weights must be ({A},), got {w.shape}")
    total = float(w.sum())
    if A == 0 or total <= 0:
        return np.zeros(M)
    dist = np.asarray(distance, dtype=np.float32)
    if dist.ndim == 2:
        dist = dist[None]
    C, H, W = dist.shape
    flat = np.ascontiguousarray(dist).reshape(-1)  # (C*H*W,)
    maps = np.zeros(A, np.int64) if maps is None else np.asarray(maps, np.int64).reshape(-1)
    if maps.shape != (A,) or np.any((maps < 0) | (maps >= C)):
        raise ValueError(f"maps must be ({A},) with values in [0, {C}), got shape {maps.shape}")
    base = maps * (H * W)
    slack = np.zeros(A, np.float32) if slack_px is None else np.asarray(slack_px, np.float32).reshape(-1)
    inv_sigma = np.float32(1.0 / sigma_px)
    fx, fy, cx, cy, skew = camera.fx, camera.fy, camera.cx, camera.cy, float(camera.K[0, 1])
    out = np.empty(M)
    step = max(int(chunk), 1)
    for s in range(0, M, step):
        pc = apply_planes(T[s:s + step], pts)  # (m, 3, A) float32
        if camera.is_distorted:
            import torch

            uv, z = camera.project_torch(torch.from_numpy(np.ascontiguousarray(pc.transpose(0, 2, 1))))
            uv, z = uv.numpy(), z.numpy()
            u, v = uv[..., 0], uv[..., 1]
        else:
            z = pc[:, 2]
            zs = np.where(z > 1e-3, z, 1.0)
            xn, yn = pc[:, 0] / zs, pc[:, 1] / zs
            u = fx * xn + skew * yn + cx
            v = fy * yn + cy
        d, inside = _bilinear(flat, H, W, u, v, base)  # (m, A)
        val = np.exp(-np.maximum(d - slack, 0.0) * inv_sigma)
        val = np.where(inside & (z > 0.1), val, 0.0)
        out[s:s + step] = (val @ w) / total
    return out


# ----------------------------------------------------------------------------------------------------- helpers
def _bilinear(flat: np.ndarray, H: int, W: int, u: np.ndarray, v: np.ndarray,
              base: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Bilinear samples of flat (C*H*W,) maps at (u, v) (m, A) with channel offsets base (A,), and the in-image mask."""
    inside = (u >= 0) & (u <= W - 1) & (v >= 0) & (v <= H - 1)
    uc = np.clip(u, 0, W - 1.001)
    vc = np.clip(v, 0, H - 1.001)
    fu, fv = np.floor(uc), np.floor(vc)  # >= 0: the truncation, in u's dtype
    du = (uc - fu).astype(np.float32, copy=False)  # exact: the fraction of a float32 is a float32
    dv = (vc - fv).astype(np.float32, copy=False)
    i00 = fv.astype(np.int64)  # (m, A): the top-left neighbour, built in place (this is the scorers' hot loop)
    i00 *= W
    i00 += fu.astype(np.int64)
    i00 += base
    p00, p01 = flat[i00], flat[i00 + 1]
    i00 += W
    p10, p11 = flat[i00], flat[i00 + 1]
    val = (p00 * (1 - du) + p01 * du) * (1 - dv) + (p10 * (1 - du) + p11 * du) * dv
    return val, inside


def _concat_edges(a: LidarEdges, b: LidarEdges, b_weight: float) -> LidarEdges:
    return LidarEdges(points=np.concatenate([a.points, b.points]),
                      weights=np.concatenate([a.weights, b_weight * b.weights]).astype(np.float32),
                      index=np.concatenate([a.index, b.index]), jump_m=np.concatenate([a.jump_m, b.jump_m]),
                      direction=np.concatenate([a.direction, b.direction]),
                      gap_rad=np.concatenate([a.gap_rad, b.gap_rad]))


def _check_T(T: np.ndarray) -> np.ndarray:
    T = np.asarray(T, dtype=np.float64)
    if T.shape != (4, 4):
        raise ValueError(f"T_cam_lidar must be (4, 4), got {T.shape}")
    return T


def _register() -> None:
    def factory(config: EdgeScorerConfig | None = None, **kwargs) -> EdgeScorer:
        return EdgeScorer(config if config is not None else EdgeScorerConfig(**kwargs))

    register_scorer("edge", factory, overwrite=True)


_register()


def _pinhole_view(image: np.ndarray, camera: PinholeCamera) -> tuple[np.ndarray, PinholeCamera, np.ndarray | None]:
    """(image (H, W, 3), camera) -> the image undistorted with its own K, the pinhole camera and the (H, W) bool mask
    of pixels that the undistortion filled from the image, shrunk by 3 px (its border is no edge); a camera without
    distortion comes back as is, with no mask."""
    if not camera.is_distorted:
        return image, camera, None
    out, pinhole = undistorted_image(image, camera)
    full = np.full((camera.height, camera.width), 255, np.uint8)
    filled, _ = undistorted_image(full, camera)
    valid = cv2.erode((filled == 255).astype(np.uint8), np.ones((7, 7), np.uint8)) > 0
    return out, pinhole, valid
