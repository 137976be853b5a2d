"""Nudges in the camera frame, undo / redo / reset (no browser)."""

from __future__ import annotations

import numpy as np
import pytest

from calib_app.app.state import (
    NUDGE_AXES,
    ROTATION_STEPS_DEG,
    TRANSLATION_STEPS_M,
    PoseEditor,
    apply_nudge,
    delta_between,
    nudge_delta,
)
from calib_app.geometry.se3 import T_from_xyz_rpy, invert, rot_x, rot_y, rot_z


@pytest.fixture
def T0() -> np.ndarray:
    return T_from_xyz_rpy(np.array([0.1, -0.3, 0.05]), np.radians([-90.0, 1.0, -90.0]))


def test_steps_are_the_issue_s_choices() -> None:
    assert ROTATION_STEPS_DEG == (0.05, 0.1, 0.2, 0.5, 1.0, 2.0)
    assert TRANSLATION_STEPS_M == (0.005, 0.01, 0.02, 0.05, 0.1, 0.2)


@pytest.mark.parametrize("axis, rot", [("yaw", rot_y), ("pitch", rot_x), ("roll", rot_z)])
def test_rotation_nudge_is_exactly_that_rotation_about_the_camera_axis(T0, axis, rot) -> None:
    for step in ROTATION_STEPS_DEG:
        T1 = apply_nudge(T0, axis, step)
        np.testing.assert_allclose(T1 @ invert(T0), np.block([[rot(np.radians(step)), np.zeros((3, 1))],
                                                              [np.zeros((1, 3)), np.ones((1, 1))]]), atol=1e-14)
        # the camera rotates in place: its centre in the LiDAR frame does not move
        np.testing.assert_allclose(invert(T1)[:3, 3], invert(T0)[:3, 3], atol=1e-12)
        assert delta_between(T0, T1)["angle_deg"] == pytest.approx(step, abs=1e-9)


@pytest.mark.parametrize("axis, i", [("x", 0), ("y", 1), ("z", 2)])
def test_translation_nudge_shifts_points_along_the_camera_axis(T0, axis, i) -> None:
    T1 = apply_nudge(T0, axis, 0.02)
    p_lidar = np.array([5.0, 1.0, -0.5])
    shift = (T1[:3, :3] @ p_lidar + T1[:3, 3]) - (T0[:3, :3] @ p_lidar + T0[:3, 3])
    expected = np.zeros(3)
    expected[i] = 0.02
    np.testing.assert_allclose(shift, expected, atol=1e-14)
    np.testing.assert_allclose(T1[:3, :3], T0[:3, :3], atol=0)


def test_plus_then_minus_is_identity(T0) -> None:
    for axis in NUDGE_AXES:
        np.testing.assert_allclose(apply_nudge(apply_nudge(T0, axis, 0.5), axis, -0.5), T0, atol=1e-14)


def test_bad_axis_and_shape() -> None:
    with pytest.raises(ValueError, match="unknown nudge axis"):
        nudge_delta("twist", 1.0)
    with pytest.raises(ValueError, match="T_cam_lidar must be"):
        apply_nudge(np.eye(3), "yaw", 1.0)


def test_undo_redo_stack(T0) -> None:
    ed = PoseEditor(T0)
    assert not ed.undo() and not ed.redo()
    T1 = ed.nudge("yaw", 0.1)
    T2 = ed.nudge("x", 0.01)
    assert ed.undo() and np.array_equal(ed.current, T1)
    assert ed.undo() and np.array_equal(ed.current, T0)
    assert not ed.undo()
    assert ed.redo() and np.array_equal(ed.current, T1)
    T3 = ed.nudge("roll", -0.2)  # a new edit drops the redo branch
    assert not ed.redo() and np.array_equal(ed.current, T3)
    assert not np.array_equal(T3, T2)
    again = PoseEditor(**{"current": np.array(ed.to_lists()["T_current"]),
                          "undo_stack": ed.to_lists()["undo"], "redo_stack": ed.to_lists()["redo"]})
    assert np.array_equal(again.current, ed.current) and len(again.undo_stack) == 2
