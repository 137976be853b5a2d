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

import numpy as np

from calib_app.calibrate.inputs import undistorted_image
from calib_app.edges.image_edges import ImageEdgeConfig, image_gradients
from calib_app.edges.nid import F_REF, NID, project, scaled_kernel
from calib_app.edges.scorer import EdgePrepared, EdgeScorer, EdgeScorerConfig, edge_alignment
from calib_app.retrieval.frames import Frame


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
