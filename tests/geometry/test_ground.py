"""calib_app.geometry.ground: the ground fit ignores walls, refuses what is not ground, and levels without yaw."""

from __future__ import annotations

import numpy as np
import pytest

from calib_app.geometry.ground import UP_CAMERA, fit_ground, level_rotation, rotation_between
from calib_app.geometry.se3 import rot_x, rot_y, rot_z


def street(rng: np.random.Generator, n_ground: int = 3000, n_wall: int = 6000) -> np.ndarray:
    """(N, 3) camera-frame points: ground 1.7 m below the camera (y down) and two walls with more points than it."""
    g = np.column_stack([rng.uniform(-15, 15, n_ground), np.full(n_ground, 1.7), rng.uniform(2, 40, n_ground)])
    w = np.column_stack([rng.choice([-6.0, 6.0], n_wall), rng.uniform(-6, 1.7, n_wall), rng.uniform(2, 40, n_wall)])
    return np.vstack([g, w]) + rng.normal(0, 0.02, (n_ground + n_wall, 3))


def test_fit_ground_finds_the_ground_not_the_larger_walls():
    plane = fit_ground(street(np.random.default_rng(0)))
    assert plane is not None
    assert np.degrees(np.arccos(plane.normal @ UP_CAMERA)) < 0.5
    assert plane.d == pytest.approx(1.7, abs=0.03)  # n.p + d = 0 with n = -y: y = 1.7
    assert plane.inliers > 2500


def test_fit_ground_refuses_a_cloud_without_ground():
    rng = np.random.default_rng(1)
    p = street(rng)
    assert fit_ground(p[p[:, 1] < 1.0]) is None  # walls only: nothing low and flat enough
    assert fit_ground(p @ rot_x(np.radians(40)).T) is None  # the "ground" tilts 40 deg: not accepted as ground


def test_rotation_between_is_a_rotation_taking_a_to_b():
    rng = np.random.default_rng(2)
    for _ in range(20):
        a, b = rng.normal(size=3), rng.normal(size=3)
        R = rotation_between(a, b)
        np.testing.assert_allclose(R @ (a / np.linalg.norm(a)), b / np.linalg.norm(b), atol=1e-12)
        np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-12)
        assert np.linalg.det(R) == pytest.approx(1.0)
    with pytest.raises(ValueError):
        rotation_between(np.array([0.0, 1.0, 0.0]), np.array([0.0, -1.0, 0.0]))


def test_level_rotation_undoes_roll_and_pitch_and_leaves_yaw():
    p = street(np.random.default_rng(3))
    R_tilt = rot_z(np.radians(6.0)) @ rot_x(np.radians(-8.0)) @ rot_y(np.radians(30.0))  # a tilted start guess
    R = level_rotation(p @ R_tilt.T)
    R_net = R @ R_tilt  # what levelling leaves of the tilt: a turn about camera y only
    np.testing.assert_allclose(R_net @ UP_CAMERA, UP_CAMERA, atol=2e-3)
    yaw = np.degrees(np.arctan2(R_net[0, 2], R_net[2, 2]))
    assert abs(yaw - 30.0) < 2.0
    np.testing.assert_allclose(level_rotation(p[p[:, 1] < 1.0]), np.eye(3))  # no ground: nothing turned
