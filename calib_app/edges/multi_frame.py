"""Several frames of one rig scored together: the edge method with one extrinsic shared by every frame.

A single frame pins translation weakly (sideways against yaw when the outlines sit at similar depths, the optical
axis always); frames that see other scenes constrain other directions. Started at KITTI's calibration, the edge
LM leaves it by 1.5-10 cm on frames 000001 and 000002 alone but by 1.4 cm on both together
(docs/benchmarks.md). The composite here plugs into everything the edge method uses, unchanged:

- ``MultiFrame(frames)``: the frames (each a retrieval ``Frame``: LiDAR-frame points, its own image and camera);
- ``MultiFrameEdgeScorer``: ``prepare`` runs the edge scorer on every frame; ``score`` and ``self_scores`` are the
  mean over frames of the per-frame scores (each already a weighted fraction in [0, 1], so every frame counts the
  same whatever its number of outline points);
- ``refine.refine_point_to_line`` stacks the per-frame point-to-line residuals (``frame_parts``), and so the wide
  search, the edge plan and ``calibrate`` run on several frames as on one.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from calib_app.edges.scorer import EdgePrepared, EdgeScorer, EdgeScorerConfig
from calib_app.retrieval.frames import MultiFrame


@dataclass(frozen=True, eq=False)
class MultiFramePrepared:
    """One EdgePrepared per frame (``parts``), in the frames' order."""

    parts: tuple[EdgePrepared, ...]
    cache: dict = field(default_factory=dict, repr=False)

    @property
    def n_anchor(self) -> int:
        return int(sum(p.n_anchor for p in self.parts))

    @property
    def camera(self):
        return self.parts[0].camera


class MultiFrameEdgeScorer:
    """The edge scorer over several frames (see module docstring). Higher is better; scores lie in [0, 1]."""

    name = "edge"

    def __init__(self, config: EdgeScorerConfig | None = None, base: EdgeScorer | None = None):
        self.base = base if base is not None else EdgeScorer(config)
        self.config = self.base.config
        self.last_timings: dict[str, float] = {}

    def prepare(self, frame, T_anchor: np.ndarray | None = None) -> MultiFramePrepared:
        """Edges of every frame of ``frame`` (a MultiFrame, or one Frame)."""
        frames = frame.frames if isinstance(frame, MultiFrame) else (frame,)
        return MultiFramePrepared(tuple(self.base.prepare(f, T_anchor) for f in frames))

    def anchored(self, prepared: MultiFramePrepared, T_cam_lidar: np.ndarray) -> MultiFramePrepared:
        return MultiFramePrepared(tuple(self.base.anchored(p, T_cam_lidar) for p in prepared.parts))

    def with_sigma(self, prepared: MultiFramePrepared, sigma_px: float) -> MultiFramePrepared:
        return MultiFramePrepared(tuple(self.base.with_sigma(p, sigma_px) for p in prepared.parts))

    def score(self, prepared: MultiFramePrepared, T_cand: np.ndarray, level=None) -> np.ndarray:
        """(M,) float64: the mean over frames of ``EdgeScorer.score`` for T_cand (M, 4, 4)."""
        out, tim = None, {"project_s": 0.0, "score_s": 0.0, "points_considered": 0}
        for p in prepared.parts:
            s = np.asarray(self.base.score(p, T_cand, level=level), dtype=np.float64)
            out = s if out is None else out + s
            for k in tim:
                tim[k] += self.base.last_timings.get(k, 0)
        self.last_timings = tim
        return out / len(prepared.parts)

    def self_scores(self, prepared: MultiFramePrepared, T_cam_lidar: np.ndarray, sigma_px: float = 2.0) -> np.ndarray:
        """(M,) float64: the mean over frames of ``EdgeScorer.self_scores``."""
        return np.mean([self.base.self_scores(p, T_cam_lidar, sigma_px) for p in prepared.parts], axis=0)


def frame_parts(scorer, prepared) -> tuple[EdgeScorer, tuple[EdgePrepared, ...]]:
    """(the single-frame EdgeScorer, the per-frame states) of a one-frame or multi-frame (scorer, prepared)."""
    if isinstance(prepared, MultiFramePrepared):
        return getattr(scorer, "base", scorer), prepared.parts
    return scorer, (prepared,)


def edge_scorer_for(frame, config: EdgeScorerConfig | None = None):
    """The edge scorer that fits ``frame``: MultiFrameEdgeScorer for a MultiFrame, else EdgeScorer."""
    return MultiFrameEdgeScorer(config) if isinstance(frame, MultiFrame) else EdgeScorer(config)
