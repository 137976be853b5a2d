"""Registration metrics on constructed errors.

P_diff = inv(T_pred) @ T_gt, so T_pred = T_gt @ inv(D) gives P_diff = D exactly.
"""

from __future__ import annotations

import numpy as np
import pytest

from calib_app.geometry import metrics
from calib_app.geometry.se3 import T_from_xyz_rpy, invert, make_T, rot_x, rot_z

T_GT = T_from_xyz_rpy([0.3, -0.1, 0.05], np.radians([-90.0, 1.0, -90.0]))  # LiDAR -> camera-ish


def _pred_with_error(D: np.ndarray) -> np.ndarray:
    return T_GT @ invert(D)


def test_pose_diff_is_the_constructed_error():
    D = T_from_xyz_rpy([1.0, 2.0, 3.0], np.radians([4.0, 5.0, 6.0]))
    assert np.allclose(metrics.pose_diff(_pred_with_error(D), T_GT), D)


def test_known_rte_and_rre():
    D = make_T(rot_z(np.radians(3.0)), [3.0, 4.0, 0.0])
    T_pred = _pred_with_error(D)
    assert np.isclose(metrics.rte_m(T_pred, T_GT), 5.0)
    assert np.isclose(metrics.rre_geodesic_deg(T_pred, T_GT), 3.0)
    assert np.isclose(metrics.rre_euler_sum_deg(T_pred, T_GT), 3.0)  # one axis: both measures agree
    assert metrics.rte_m(T_GT, T_GT) == pytest.approx(0.0, abs=1e-12)
    assert metrics.rre_geodesic_deg(T_GT, T_GT) == pytest.approx(0.0, abs=1e-5)


def test_euler_sum_exceeds_geodesic_for_mixed_axes():
    rpy = np.array([1.0, 2.0, 3.0])
    D = T_from_xyz_rpy(np.zeros(3), np.radians(rpy))
    T_pred = _pred_with_error(D)
    euler = metrics.rre_euler_sum_deg(T_pred, T_GT)
    geo = metrics.rre_geodesic_deg(T_pred, T_GT)
    assert np.isclose(euler, 6.0, atol=1e-9)  # |roll| + |pitch| + |yaw| of P_diff
    assert 3.6 < geo < 3.8  # ~ sqrt(1 + 4 + 9) = 3.74 for small angles
    assert geo < euler


def test_per_axis_errors_are_signed():
    D = T_from_xyz_rpy([0.1, -0.2, 0.3], np.radians([-2.0, 0.5, 1.5]))
    e = metrics.per_axis_errors(_pred_with_error(D), T_GT)
    assert np.allclose([e["roll_deg"], e["pitch_deg"], e["yaw_deg"]], [-2.0, 0.5, 1.5])
    assert np.allclose([e["x_m"], e["y_m"], e["z_m"]], [0.1, -0.2, 0.3])


def test_success_thresholds_are_strict_and_default_to_5m_10deg():
    assert metrics.is_success(4.99, 9.99)
    assert not metrics.is_success(5.0, 1.0)
    assert not metrics.is_success(1.0, 10.0)
    assert metrics.is_success(5.5, 1.0, metrics.SuccessThresholds(rte_m=6.0))


def test_batched_summary_counts_and_averages_successes_only():
    errs = [make_T(rot_x(np.radians(2.0)), [1.0, 0.0, 0.0]),
            make_T(rot_x(np.radians(4.0)), [0.0, 3.0, 0.0]),
            make_T(rot_x(np.radians(40.0)), [20.0, 0.0, 0.0])]  # fails
    T_pred = np.stack([_pred_with_error(D) for D in errs])  # (3, 4, 4)
    T_gt = np.broadcast_to(T_GT, (3, 4, 4))
    assert metrics.rte_m(T_pred, T_gt).shape == (3,)
    s = metrics.registration_summary(T_pred, T_gt)
    assert s["n"] == 3 and np.isclose(s["rr"], 2 / 3)
    assert np.isclose(s["rte_m_mean"], 2.0) and np.isclose(s["rre_deg_mean"], 3.0)
    assert np.isclose(s["rre_geodesic_deg_mean"], 3.0) and np.isclose(s["rte_m_std"], 1.0)
    assert np.isclose(s["rte_m_median_all"], 3.0)
