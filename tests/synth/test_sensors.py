"""Beam patterns, camera presets and the KITTI-like rig (P_i = K [I | b_i], T_cam_i = [I | b_i] Tr)."""

from __future__ import annotations

import numpy as np
import pytest

from calib_app.synth.sensors import CAMERAS, KITTI_T_CAM0_LIDAR, LIDARS, LidarSpec, make_rig


def test_hdl64_pattern():
    s = LIDARS["hdl64"]
    assert s.n_beams == 64 and s.n_columns == 2083 and s.max_range_m == 120.0
    assert s.elevations_deg.max() == pytest.approx(2.0) and s.elevations_deg.min() == pytest.approx(-24.9)
    assert 360.0 / s.n_columns == pytest.approx(0.17, abs=0.005)
    assert np.all(np.diff(s.elevations_deg) < 0)  # top beam first


def test_other_lidars():
    assert LIDARS["vlp32"].n_beams == 32 and LIDARS["vlp32"].elevations_deg.min() == -25.0
    assert LIDARS["os128"].n_beams == 128 and LIDARS["os128"].n_columns == 2048
    r = LIDARS["hdl64"].reduced(2, 4)
    assert r.n_beams == 32 and r.n_columns == 520


def test_lidar_spec_validates():
    with pytest.raises(ValueError, match="elevations"):
        LidarSpec("x", np.array([95.0]), 100, 50.0)
    with pytest.raises(ValueError, match="min_range"):
        LidarSpec("x", np.array([0.0]), 100, 50.0, min_range_m=60.0)


def test_cameras():
    k = CAMERAS["kitti"]
    assert (k.width, k.height) == (1241, 376) and k.fx == pytest.approx(718.856) and not k.is_distorted
    w = CAMERAS["wide"]
    assert (w.width, w.height) == (1280, 720) and w.fx == 500.0


def test_rig_matches_kitti_conventions():
    rig = make_rig(np.random.default_rng(0), CAMERAS["kitti"].K)
    P2 = rig.P(2)
    b = np.linalg.solve(rig.K, P2[:, 3])
    np.testing.assert_allclose(b, [0.0597, -0.0004, 0.0025], atol=1e-12)
    T2 = rig.T_cam_lidar(2)
    np.testing.assert_allclose(T2[:3, :3], rig.T_cam0_lidar[:3, :3])
    np.testing.assert_allclose(T2[:3, 3], rig.T_cam0_lidar[:3, 3] + b)
    p = np.array([10.0, 1.0, 0.5, 1.0])  # a velodyne point 10 m ahead
    uv_P = P2 @ (rig.T_cam0_lidar @ p)
    uv_K = rig.K @ (T2 @ p)[:3]
    np.testing.assert_allclose(uv_P[:2] / uv_P[2], uv_K[:2] / uv_K[2], atol=1e-9)
    # the velodyne looks along the camera's optical axis: x_velo -> z_cam, y_velo -> -x_cam, z_velo -> -y_cam
    np.testing.assert_allclose(rig.T_cam0_lidar[:3, :3], KITTI_T_CAM0_LIDAR[:3, :3], atol=0.04)
    np.testing.assert_allclose(rig.T_cam0_lidar[:3, :3] @ [1, 0, 0], [0, 0, 1], atol=0.04)


def test_rig_jitter_is_bounded_and_seeded():
    a = make_rig(np.random.default_rng(1), CAMERAS["kitti"].K, rot_jitter_deg=0.0, trans_jitter_m=0.0)
    np.testing.assert_allclose(a.T_cam0_lidar, KITTI_T_CAM0_LIDAR, atol=1e-6)
    b1 = make_rig(np.random.default_rng(2), CAMERAS["kitti"].K)
    b2 = make_rig(np.random.default_rng(2), CAMERAS["kitti"].K)
    np.testing.assert_array_equal(b1.T_cam0_lidar, b2.T_cam0_lidar)
