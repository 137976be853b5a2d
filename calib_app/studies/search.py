"""The study's local search: a compass search over the six camera-frame offsets, and the seeded starts.

From the current pose T, the 12 candidates one step along each rotation (rx, ry, rz about the camera axes) and
translation axis (tx, ty, tz), both signs, are scored with the objective anchored at T (the anchor set follows the
pose, as koide3's outer loop re-anchors); the best one becomes T while it beats T, else the steps shrink to the next
level. Offsets compose on the left: T' = offsets_to_T(d) @ T.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import numpy as np

from calib_app.geometry.metrics import rre_geodesic_deg, rte_m
from calib_app.retrieval.sampling import offsets_to_T

if TYPE_CHECKING:
    from calib_app.studies.objectives import Objective

# (rotation step deg, translation step m) per level, coarse to fine
LEVELS: tuple[tuple[float, float], ...] = ((0.5, 0.025), (0.2, 0.01), (0.08, 0.004), (0.03, 0.0015))


def compass(objective: Objective, prepared: Any, T_start: np.ndarray, levels: tuple[tuple[float, float], ...] = LEVELS,
            max_moves: int = 25) -> tuple[np.ndarray, int]:
    """The end (4, 4) of a compass search of ``objective`` (objectives.Objective, with its ``prepared`` frame) from
    T_start (4, 4), and the number of candidates scored. At each level at most ``max_moves`` moves."""
    T = np.asarray(T_start, dtype=np.float64).copy()
    evaluations = 0
    for rot_deg, trans_m in levels:
        steps = np.diag([np.radians(rot_deg)] * 3 + [trans_m] * 3)  # (6, 6)
        offsets = np.concatenate([np.zeros((1, 6)), steps, -steps])  # (13, 6): the centre first
        for _ in range(max_moves):
            anchored = objective.anchor(prepared, T)
            candidates = offsets_to_T(offsets) @ T
            scores = objective.score(anchored, candidates)
            evaluations += len(candidates)
            best = int(np.argmax(scores))
            if best == 0 or scores[best] <= scores[0] + 1e-9:
                break
            T = candidates[best]
    return T, evaluations


def pose_error(T: np.ndarray, T_ref: np.ndarray) -> tuple[float, float]:
    """(geodesic rotation error in degrees, translation error in cm) of T (4, 4) against T_ref (4, 4)."""
    return float(rre_geodesic_deg(T, T_ref)), float(rte_m(T, T_ref)) * 100


def seeded_starts(n: int, rot_deg: float, trans_m: float, seed: int) -> np.ndarray:
    """n offsets (n, 4, 4) uniform in +-rot_deg per rotation axis and +-trans_m per translation axis, seeded."""
    rng = np.random.default_rng(seed)
    d = rng.uniform(-1, 1, (n, 6)) * np.array([np.radians(rot_deg)] * 3 + [trans_m] * 3)
    return offsets_to_T(d)
