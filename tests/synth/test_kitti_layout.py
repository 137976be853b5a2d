"""KITTI Odometry text formats written by the simulator."""

from __future__ import annotations

import numpy as np
import pytest

from calib_app.io.kitti import read_kitti_calib
from calib_app.synth.kitti_layout import calib_text, encode_png, poses_text, write_calib, write_times


def _rig():
    K = np.array([[700.0, 0, 600], [0, 700.0, 180], [0, 0, 1]])
    b = {0: np.zeros(3), 1: np.array([-0.54, 0, 0]), 2: np.array([0.06, 0, 0.002]), 3: np.array([-0.47, 0, 0])}
    P = {i: K @ np.c_[np.eye(3), b[i]] for i in range(4)}
    Tr = np.eye(4)
    Tr[:3, :3] = [[0, -1, 0], [0, 0, -1], [1, 0, 0]]
    Tr[:3, 3] = [0.01, -0.07, -0.3]
    return K, b, P, Tr


def test_calib_text_layout_and_round_trip(tmp_path):
    K, b, P, Tr = _rig()
    text = calib_text(P, Tr)
    lines = text.splitlines()
    assert [ln.split(":")[0] for ln in lines] == ["P0", "P1", "P2", "P3", "Tr"]
    assert all(len(ln.split(":")[1].split()) == 12 for ln in lines)
    assert "7.000000000000e+02" in lines[0]  # KITTI's %.12e
    path = write_calib(tmp_path, P, Tr)
    calib = read_kitti_calib(path, camera=2)
    expected = np.eye(4)
    expected[:3, 3] = b[2]
    np.testing.assert_allclose(calib.T_cam_lidar, expected @ Tr, atol=1e-12)


def test_times_and_poses(tmp_path):
    path = write_times(tmp_path, np.array([0.0, 0.1, 0.2]))
    np.testing.assert_allclose(np.loadtxt(path), [0.0, 0.1, 0.2])
    T = np.stack([np.eye(4)] * 2)
    T[1, :3, 3] = [0.1, 0.0, 1.0]
    rows = np.array([[float(x) for x in ln.split()] for ln in poses_text(T).splitlines()])
    assert rows.shape == (2, 12)
    np.testing.assert_allclose(rows[1].reshape(3, 4), T[1, :3])
    with pytest.raises(ValueError, match="poses"):
        poses_text(np.eye(4))


def test_png_is_rgb_and_deterministic():
    import cv2

    rgb = np.zeros((4, 5, 3), np.uint8)
    rgb[..., 0] = 200  # red
    data = encode_png(rgb)
    assert data == encode_png(rgb.copy())
    back = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR)
    assert back[0, 0].tolist() == [0, 0, 200]  # cv2 reads BGR: red is last
    with pytest.raises(ValueError, match="uint8"):
        encode_png(rgb.astype(np.float32))
