"""Tail consensus of a global search: rerun its last levels from seeded starts around the result and average the ends.

Why: on the paper protocol the learned scorer's late levels end wherever their path leads inside the right basin;
the same last levels started a few decimetres away end elsewhere (on the seed-2 selection set the ends of one pair
spread by 0.1-0.5 m). That is path noise, not grid noise (the sub-grid mean of one path's candidates did not help),
so averaging independent ends lowers it: the winner's end and 6 reruns, camera centres averaged and rotations
projected back onto SO(3), took the paper protocol's RTE on the seed-3 test set from 0.542 to 0.512 m
(docs/benchmarks.md; chosen on the selection sets).

Starts: the result moved by offsets drawn uniformly within ``offset_frac`` of the range of level ``from_level`` on
every axis that level searches (the paper schedule: yaw and the ground plane), seeded. Scorer-agnostic.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from calib_app.config import Config
from calib_app.geometry.se3 import camera_centres
from calib_app.retrieval.sampling import offsets_to_T
from calib_app.retrieval.schedule import Schedule


@dataclass(frozen=True)
class TailConfig(Config):
    """restarts: reruns of the last levels (0 = off); from_level: the first level rerun (index; the paper schedule's
    level 4 spans +-1.41 m / +-8 deg); offset_frac: start offsets within this fraction of that level's ranges;
    seed: of the offsets; views: image phase views the reruns spread over (1, 2 or 4; phase_views.py: the caller
    wraps its scorer in a PhaseViewScorer, ``tail_consensus`` reads the views from the prepared state)."""

    restarts: int = 6
    from_level: int = 4
    offset_frac: float = 0.5
    seed: int = 0
    views: int = 1

    def __post_init__(self) -> None:
        if int(self.restarts) < 0:
            raise ValueError(f"restarts must be >= 0, got {self.restarts}")
        if int(self.from_level) < 1:
            raise ValueError(f"from_level must be >= 1 (level 0 is the global first look), got {self.from_level}")
        if not 0.0 < float(self.offset_frac) <= 1.0:
            raise ValueError(f"offset_frac must be in (0, 1], got {self.offset_frac}")
        if int(self.views) not in (1, 2, 4):
            raise ValueError(f"views must be 1, 2 or 4, got {self.views}")


def mean_pose(Ts: np.ndarray, weights: np.ndarray | None = None) -> np.ndarray:
    """(4, 4) mean of poses Ts (K, 4, 4) T_cam_x: camera centres averaged, the mean rotation matrix projected onto
    SO(3) (chordal L2 mean). weights: (K,) >= 0, default uniform."""
    Ts = np.asarray(Ts, dtype=np.float64)
    w = np.ones(len(Ts)) if weights is None else np.asarray(weights, dtype=np.float64)
    w = w / w.sum()
    U, _, Vt = np.linalg.svd(np.einsum("k,kab->ab", w, Ts[:, :3, :3]))
    R = U @ np.diag([1.0, 1.0, np.linalg.det(U @ Vt)]) @ Vt
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = -R @ (w @ camera_centres(Ts))  # the mean camera centre in the x frame
    return T


def end_spread(Ts: np.ndarray) -> float:
    """RMS distance (m) of the camera centres of poses Ts (K, 4, 4) from their mean (``mean_pose``'s centre): how
    far the ends of a tail consensus scatter (0 for one pose)."""
    C = camera_centres(np.asarray(Ts, dtype=np.float64).reshape(-1, 4, 4))  # (K, 3)
    return float(np.sqrt(np.mean(np.sum((C - C.mean(axis=0)) ** 2, axis=1))))


def tail_starts(T: np.ndarray, schedule: Schedule, config: TailConfig) -> np.ndarray:
    """(restarts, 4, 4) seeded starts around T (4, 4): offsets uniform within offset_frac of level from_level's
    ranges on the axes that level searches."""
    lv = schedule.levels[config.from_level]
    span = np.array([np.radians(r) for r in lv.rot_range_deg] + list(lv.trans_range_m))
    span = np.where(np.array(lv.counts) > 1, span, 0.0) * config.offset_frac
    rng = np.random.default_rng(config.seed)
    d = rng.uniform(-1.0, 1.0, (int(config.restarts), 6)) * span  # (R, 6): rx ry rz (rad), tx ty tz (m)
    return offsets_to_T(d) @ np.asarray(T, dtype=np.float64)


def tail_iterations(schedule: Schedule, config: "TailConfig | None") -> int:
    """Iterations ``tail_consensus`` scores for ``schedule`` (0 when off or the schedule is too short)."""
    if config is None or config.restarts == 0 or schedule.n_iterations <= config.from_level:
        return 0
    return int(config.restarts) * (schedule.n_iterations - int(config.from_level))
