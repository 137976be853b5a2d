"""The /tf_static + /tf buffer: chains between frames, interpolation in time, motion, turn rate."""

from __future__ import annotations

from types import SimpleNamespace as NS

import numpy as np
import pytest

from calib_app.geometry.se3 import euler_to_matrix, invert, make_T, matrix_to_quat
from calib_app.recordings.tf import TfBuffer


def _ts(parent, child, T, t=0.0):
    q = matrix_to_quat(T[:3, :3])
    return NS(header=NS(frame_id=parent, stamp=NS(sec=int(t), nanosec=int(round((t % 1) * 1e9)))),
              child_frame_id=child,
              transform=NS(translation=NS(x=T[0, 3], y=T[1, 3], z=T[2, 3]),
                           rotation=NS(x=q[0], y=q[1], z=q[2], w=q[3])))


def _T(rpy_deg, xyz):
    return make_T(euler_to_matrix(np.radians(rpy_deg)), np.asarray(xyz, float))


def test_static_chain_between_siblings():
    tf = TfBuffer()
    T_base_lidar = _T([0, 0, 3], [0.5, 0, 1.8])
    T_base_cam = _T([-90, 0, -90], [1.2, 0.1, 1.4])
    tf.add_message(NS(transforms=[_ts("base_link", "velodyne", T_base_lidar), _ts("/base_link", "cam", T_base_cam)]),
                   static=True)
    np.testing.assert_allclose(tf.lookup("cam", "velodyne"), invert(T_base_cam) @ T_base_lidar, atol=1e-12)
    np.testing.assert_allclose(tf.lookup("velodyne", "cam"), invert(T_base_lidar) @ T_base_cam, atol=1e-12)
    assert tf.lookup("cam", "other") is None
    assert not tf.has_motion
    np.testing.assert_allclose(tf.motion("velodyne", 0.0, 1.0), np.eye(4), atol=1e-12)


def test_odometry_is_interpolated_and_gives_the_motion():
    tf = TfBuffer()
    tf.add_message(NS(transforms=[_ts("base_link", "lidar", _T([0, 0, 90], [1, 0, 0]))]), static=True)
    for t, yaw, x in ((10.0, 0.0, 0.0), (10.2, 20.0, 2.0)):  # 10 m/s forward, turning 100 deg/s
        tf.add_message(NS(transforms=[_ts("odom", "base_link", _T([0, 0, yaw], [x, 0, 0]), t)]), static=False)
    mid = tf.lookup("odom", "base_link", 10.1)
    np.testing.assert_allclose(mid, _T([0, 0, 10], [1, 0, 0]), atol=1e-9)
    M = tf.motion("lidar", 10.0, 10.1)
    np.testing.assert_allclose(M, invert(tf.lookup("odom", "lidar", 10.1)) @ tf.lookup("odom", "lidar", 10.0),
                               atol=1e-12)
    assert tf.turn_rate_deg_s("lidar", 10.1) == pytest.approx(100.0, rel=1e-6)
    assert tf.lookup("odom", "lidar", 11.0) is None  # beyond the odometry (+0.2 s held)
    assert tf.motion("lidar", 10.0, 11.0) is None


def test_samples_added_after_a_lookup_count():
    tf = TfBuffer()
    tf.add_message(NS(transforms=[_ts("odom", "base", _T([0, 0, 0], [0, 0, 0]), 1.0)]), static=False)
    tf.add_message(NS(transforms=[_ts("odom", "base", _T([0, 0, 0], [1, 0, 0]), 2.0)]), static=False)
    assert tf.lookup("odom", "base", 1.5)[0, 3] == pytest.approx(0.5)
    tf.add_message(NS(transforms=[_ts("odom", "base", _T([0, 0, 0], [3, 0, 0]), 3.0)]), static=False)
    assert tf.lookup("odom", "base", 2.5)[0, 3] == pytest.approx(2.0)
