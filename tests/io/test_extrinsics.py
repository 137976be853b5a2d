"""read_extrinsic: calibration YAML, 3x4/4x4 text matrices, KITTI calib; non-rigid and malformed input."""

from __future__ import annotations

import numpy as np
import pytest
from kitti_data import write_raw_calib

from calib_app.errors import InputError
from calib_app.geometry.camera import PinholeCamera
from calib_app.geometry.se3 import T_from_xyz_rpy, invert, rigidity_error
from calib_app.io.calibration import Calibration, write_calibration
from calib_app.io.extrinsics import read_extrinsic
from calib_app.io.kitti import read_kitti_calib

T = T_from_xyz_rpy([0.05, -0.08, -0.27], np.radians([-90.3, 0.4, -89.6]))


def test_from_calibration_yaml(tmp_path):
    cam = PinholeCamera(640, 480, np.diag([500.0, 500.0, 1.0]) + np.array([[0, 0, 320], [0, 0, 240], [0, 0, 0]]))
    path = write_calibration(tmp_path / "calib.yaml", Calibration(T, cam))
    assert np.allclose(read_extrinsic(path), T, atol=1e-15)


def test_from_minimal_yaml(tmp_path):
    (tmp_path / "a.yaml").write_text(f"T_cam_lidar: {T.tolist()}\n")
    assert np.allclose(read_extrinsic(tmp_path / "a.yaml"), T)
    (tmp_path / "b.yaml").write_text(f"T_lidar_cam: {invert(T).tolist()}\n")
    assert np.allclose(read_extrinsic(tmp_path / "b.yaml"), T)


@pytest.mark.parametrize("rows,fmt,sep", [(4, "{:.9f}", " "), (3, "{:.9f}", " "), (4, "{:.9e}", ", "),
                                          (3, "{}", "\t")])
def test_from_text_matrix(tmp_path, rows, fmt, sep):
    text = "# T_cam_lidar\n" + "\n".join(sep.join(fmt.format(float(v)) for v in row) for row in T[:rows]) + "\n"
    (tmp_path / "T.txt").write_text(text)
    out = read_extrinsic(tmp_path / "T.txt")
    assert out.shape == (4, 4) and np.allclose(out, T, atol=1e-8)


def test_numpy_style_brackets(tmp_path):
    (tmp_path / "T.txt").write_text(np.array2string(T, precision=12, separator=", "))
    assert np.allclose(read_extrinsic(tmp_path / "T.txt"), T, atol=1e-10)


def test_six_digit_text_is_orthonormalised(tmp_path):
    (tmp_path / "T.txt").write_text("\n".join(" ".join(f"{v:.5f}" for v in row) for row in T[:3]))
    out = read_extrinsic(tmp_path / "T.txt")
    assert rigidity_error(out) < 1e-12 and np.allclose(out, T, atol=1e-5)


def test_from_kitti_calib(kitti_frame):
    assert np.allclose(read_extrinsic(kitti_frame.calib), read_kitti_calib(kitti_frame.calib).T_cam_lidar,
                       atol=1e-6)


@pytest.mark.parametrize("M,match", [
    (np.diag([2.0, 1.0, 1.0, 1.0]), r"not a rigid transform: \|R\^T R - I\| = 3.00e\+00"),
    (np.diag([1.0, 1.0, -1.0, 1.0]), "det R = -1"),
    (np.vstack([T[:3], [0.0, 0.0, 1.0, 1.0]]), "last row"),
    (T + 1e-3, r"not a rigid transform"),
])
def test_non_rigid_matrices(tmp_path, M, match):
    (tmp_path / "T.txt").write_text("\n".join(" ".join(repr(float(v)) for v in row) for row in M))
    with pytest.raises(InputError, match=match) as e:
        read_extrinsic(tmp_path / "T.txt")
    assert str(e.value).startswith(str(tmp_path / "T.txt")) and "\n" not in str(e.value)


@pytest.mark.parametrize("text,match", [
    ("1 2 3 4 5 6 7 8 9\n", "needs 12 .* or 16 .* got 9"),
    ("T_cam_lidar: [[1, 0, 0, 0], [0, 1, 0\n", "malformed YAML"),
    ("T_cam_lidar: [[1, 0], [0, 1]]\n", r"3x4 or 4x4, got shape \(2, 2\)"),
    ("T_cam_lidar: [[1, 0, 0, .nan], [0, 1, 0, 0], [0, 0, 1, 0]]\n", "NaN/inf"),
    ("T_cam_lidar: [[a, b, c, d]]\n", "not a matrix of numbers"),
    ("something: else\n", "no T_cam_lidar found"),
])
def test_malformed_files(tmp_path, text, match):
    (tmp_path / "bad.yaml").write_text(text)
    with pytest.raises(InputError, match=match):
        read_extrinsic(tmp_path / "bad.yaml")


def test_missing_file(tmp_path):
    with pytest.raises(InputError, match="no such file"):
        read_extrinsic(tmp_path / "nope.yaml")


def test_from_kitti_raw_recording(kitti_frame, tmp_path):
    folder = write_raw_calib(tmp_path / "2011_09_26", kitti_frame.calib.read_text())
    for name in ("calib_velo_to_cam.txt", "calib_cam_to_cam.txt"):
        assert np.allclose(read_extrinsic(folder / name), read_extrinsic(kitti_frame.calib), atol=1e-9)
