"""How firmly one run's data pins each axis: the spread of the edge method restarted near its result.

A calibration is only as good as what its frames constrain. On one KITTI frame the edge score is flat over a few
centimetres of translation (docs/benchmarks.md), and the method ends wherever in that valley it
entered; with two frames of the rig it does not. Restarting the edge plan (rotation grid, then point-to-line LM:
``refine.retrieve_and_refine``) from R seeded offsets around the result (uniform within +-rot_deg / +-trans_m per
camera axis) and measuring where the restarts end shows that flatness per axis: where they scatter, the data does
not decide. (The LM alone is no measure: from +-4 cm it stalls short of the optimum even on synthetic frames, and
from +-1 cm it returns to its start on KITTI frames whose result is 5 cm off; docs/history.md.)

The restarts are also extra starts of a multi-start search: ``best_of_restarts`` keeps, of the result and the
restarts' ends, the one the edge scorer rates best anchored at itself (``EdgeScorer.self_scores``, as the ego-speed
and start choices), so a run that stopped in a side valley moves on (KITTI: median 6.6 -> 4.7 cm, docs/benchmarks.md).

This is a spread of repeated solutions, not an error bound: the data term's optimum can itself lie away from the
truth, so the true error is often larger (KITTI 000001+000002 together: restarts within 0.2 cm, 2-3 cm from
KITTI's calibration). It tells a user when one frame is not enough and more frames of the rig are needed.

Axes are the camera's (x right, y down, z forward): rotation vector of R_end R^T in degrees and translation of
T_end @ inv(T) (the camera centre's displacement) in metres, as the per-axis columns of
``calib-app eval --protocol calib``.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from calib_app.config import Config
from calib_app.edges.pick import PICK_SIGMA_PX
from calib_app.edges.refine import RefineConfig, retrieve_and_refine
from calib_app.geometry.se3 import invert, matrix_to_axis_angle
from calib_app.retrieval.sampling import offsets_to_T

AXES = ("x", "y", "z")


@dataclass(frozen=True)
class RepeatabilityConfig(Config):
    """restarts: edge plans restarted around the result (0 = off); keep_best: the result becomes the best-rated of
    it and the restarts' ends (``best_of_restarts``); rot_deg / trans_m: the restarts' start offsets, uniform per
    camera axis (a little more than the refinement's last gate moves a near outline); seed: of the offsets;
    note_rot_deg / note_trans_m: a spread above these on any axis makes ``Repeatability.note`` say so."""

    restarts: int = 8
    keep_best: bool = True
    rot_deg: float = 0.3
    trans_m: float = 0.04
    seed: int = 0
    note_rot_deg: float = 0.1
    note_trans_m: float = 0.01

    def __post_init__(self) -> None:
        if self.restarts < 0 or self.restarts == 1:
            raise ValueError(f"restarts must be 0 (off) or >= 2, got {self.restarts}")
        for name in ("rot_deg", "trans_m", "note_rot_deg", "note_trans_m"):
            v = getattr(self, name)
            if not (np.isfinite(v) and v > 0):
                raise ValueError(f"{name} must be > 0, got {v}")


@dataclass(frozen=True, eq=False)
class Repeatability:
    """rot_deg (3,) / trans_m (3,): standard deviation of the restarts' ends about / along camera x, y, z;
    ends: (R, 4, 4) the restarts' T_cam_lidar; config: what produced them."""

    rot_deg: np.ndarray
    trans_m: np.ndarray
    ends: np.ndarray
    config: RepeatabilityConfig

    @property
    def loose_axes(self) -> list[str]:
        """Axes whose spread exceeds the config's note thresholds, e.g. ['tz', 'rx']."""
        c = self.config
        return ([f"t{a}" for a, s in zip(AXES, self.trans_m) if s > c.note_trans_m]
                + [f"r{a}" for a, s in zip(AXES, self.rot_deg) if s > c.note_rot_deg])

    def note(self) -> str | None:
        """One line for the user when some axis is loose, else None."""
        loose = self.loose_axes
        if not loose:
            return None
        t = ", ".join(f"t{a} {100 * s:.1f} cm" for a, s in zip(AXES, self.trans_m))
        r = ", ".join(f"r{a} {s:.2f}" for a, s in zip(AXES, self.rot_deg)) + " deg"
        return (f"{', '.join(loose)} not pinned down: the edge plan restarted {len(self.ends)} times near the "
                f"result ends with a spread (std) of {t}; {r} (camera axes; not an error bound, the error can be "
                f"larger). More frames of the rig (several --cloud/--image) pin them better")

    def to_json(self) -> dict:
        """restarts, rot_deg, trans_m, loose_axes and the restarts' start offsets; ``calibrate`` adds ``kept`` (0 =
        the run's own result, k = restart k) and ``self_scores``."""
        return {"restarts": len(self.ends), "rot_deg": [float(v) for v in self.rot_deg],
                "trans_m": [float(v) for v in self.trans_m], "loose_axes": self.loose_axes,
                "start_rot_deg": self.config.rot_deg, "start_trans_m": self.config.trans_m}


def camera_axis_offsets(T: np.ndarray, T_ref: np.ndarray) -> np.ndarray:
    """(..., 6) signed offsets of T from T_ref about / along the camera axes: rotation vector of R R_ref^T in
    degrees, translation of T @ inv(T_ref) in metres. T, T_ref: (..., 4, 4)."""
    D = np.asarray(T, dtype=np.float64) @ invert(np.asarray(T_ref, dtype=np.float64))
    return np.concatenate([np.degrees(matrix_to_axis_angle(D[..., :3, :3])), D[..., :3, 3]], axis=-1)


def repeatability(scorer, prepared, T_cam_lidar: np.ndarray, config: RepeatabilityConfig = RepeatabilityConfig(),
                  schedule=None, refine: RefineConfig = RefineConfig()) -> Repeatability | None:
    """Restart the edge plan (``retrieve_and_refine`` with ``schedule``, default the edge scorer's fine_schedule,
    and ``refine``; scorer: an EdgeScorer or MultiFrameEdgeScorer with its prepared frame) from ``config.restarts``
    seeded offsets of T_cam_lidar (4, 4); None when restarts is 0."""
    if config.restarts == 0:
        return None
    T = np.asarray(T_cam_lidar, dtype=np.float64)
    rng = np.random.default_rng(config.seed)
    d = rng.uniform(-1.0, 1.0, (config.restarts, 6)) * np.array([np.radians(config.rot_deg)] * 3
                                                                 + [config.trans_m] * 3)
    starts = offsets_to_T(d) @ T  # (R, 4, 4)
    ends = np.stack([retrieve_and_refine(scorer, None, S, schedule, prepared=prepared, refine=refine).T_cam_lidar
                     for S in starts])
    off = camera_axis_offsets(ends, T)  # (R, 6)
    spread = off.std(axis=0)
    return Repeatability(rot_deg=spread[:3], trans_m=spread[3:], ends=ends, config=config)


def best_of_restarts(scorer, prepared, T_cam_lidar: np.ndarray, rep: Repeatability,
                     accept: Callable[[np.ndarray], bool] | None = None) -> tuple[int, list[float]]:
    """Which of the result T_cam_lidar (4, 4) (index 0) and the restarts' ends (1..R) to keep: the highest
    ``self_scores`` (each pose anchored at itself, sigma deskew.PICK_SIGMA_PX) that ``accept(T)`` allows (e.g. the
    run's guard against its start; None = all). Returns (index, the self-scores). Index 0 when nothing beats the
    result or the ends are not accepted."""
    cands = np.concatenate([np.asarray(T_cam_lidar, dtype=np.float64)[None], rep.ends])
    scores = [float(v) for v in scorer.self_scores(prepared, cands, PICK_SIGMA_PX)]
    for i in np.argsort(scores, kind="stable")[::-1]:
        if i == 0 or scores[i] <= scores[0]:
            return 0, scores
        if accept is None or accept(cands[i]):
            return int(i), scores
    return 0, scores
