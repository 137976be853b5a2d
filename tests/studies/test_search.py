"""calib_app.studies.search: the compass search finds the optimum of a smooth objective; the seeded starts."""

from __future__ import annotations

import numpy as np

from calib_app.edges.repeatability import camera_axis_offsets
from calib_app.geometry.se3 import T_from_xyz_rpy
from calib_app.retrieval.sampling import offsets_to_T
from calib_app.studies.search import LEVELS, compass, pose_error, seeded_starts


class Quadratic:
    """-(weighted squared camera-axis offsets from a target pose): the optimum is the target."""

    name = "quadratic"

    def __init__(self, target: np.ndarray):
        self.target = target
        self.anchors = 0

    def prepare(self, frame):
        return frame

    def anchor(self, prepared, T):
        self.anchors += 1
        return prepared

    def score(self, anchored, T_cand):
        d = camera_axis_offsets(T_cand, self.target)  # (M, 6) deg, m
        return -np.sum((d * np.array([1.0, 2.0, 0.5, 100.0, 50.0, 200.0])) ** 2, axis=1)


def test_compass_search_ends_at_the_optimum_of_a_quadratic():
    target = T_from_xyz_rpy(np.array([0.3, -0.1, 1.2]), np.radians([2.0, -1.0, 0.5]))
    start = offsets_to_T(np.array([[np.radians(1.3), -np.radians(0.9), np.radians(0.4), 0.06, -0.045, 0.02]]))[0]
    objective = Quadratic(target)
    T, evaluations = compass(objective, None, start @ target)
    deg, cm = pose_error(T, target)
    assert deg < 0.03 and cm < 0.15  # within the last level's step (0.03 deg, 0.15 cm)
    assert pose_error(start @ target, target)[0] > 1.0
    assert evaluations == 13 * objective.anchors  # re-anchored before every move, 13 candidates each


def test_compass_search_stays_at_the_optimum():
    target = T_from_xyz_rpy(np.array([0.0, 0.0, 0.5]), np.radians([0.0, 3.0, 0.0]))
    T, evaluations = compass(Quadratic(target), None, target)
    np.testing.assert_allclose(T, target, atol=1e-12)
    assert evaluations == 13 * len(LEVELS)


def test_seeded_starts_are_bounded_per_axis_and_repeatable():
    starts = seeded_starts(50, 2.0, 0.10, 7)
    d = camera_axis_offsets(starts, np.eye(4))
    assert starts.shape == (50, 4, 4)
    assert np.abs(d[:, 3:]).max() <= 0.10 + 1e-9 and np.abs(d[:, 3:]).max() > 0.08
    assert np.abs(d[:, :3]).max() < 3.5  # +-2 deg per Euler axis
    np.testing.assert_array_equal(starts, seeded_starts(50, 2.0, 0.10, 7))
    assert not np.allclose(starts, seeded_starts(50, 2.0, 0.10, 8))


def test_pose_error_is_degrees_and_centimetres():
    T = T_from_xyz_rpy(np.array([0.03, 0.04, 0.0]), np.radians([0.0, 0.0, 1.5]))
    deg, cm = pose_error(T, np.eye(4))
    assert abs(deg - 1.5) < 1e-9 and abs(cm - 5.0) < 1e-6
