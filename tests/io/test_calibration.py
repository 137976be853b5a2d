"""Calibration YAML: exact round trip, every documented field, derived fields consistent with T_cam_lidar."""

from __future__ import annotations

import dataclasses
import datetime as dt
import shlex

import numpy as np
import pytest
import yaml
from hypothesis import given, settings
from hypothesis import strategies as st

from calib_app import __version__
from calib_app.errors import InputError
from calib_app.geometry.camera import PinholeCamera
from calib_app.geometry.se3 import T_from_xyz_rpy, euler_to_matrix, invert, quat_to_matrix
from calib_app.io.calibration import Calibration, make_provenance, read_calibration, write_calibration
from calib_app.io.intrinsics import read_intrinsics

K = np.array([[721.5377, 0.0, 609.5593], [0.0, 721.5377, 172.854], [0.0, 0.0, 1.0]])
T = T_from_xyz_rpy([0.0591, -0.0754, -0.2722], np.radians([-90.44, 0.52, -89.73]))
FIELDS = {"format", "convention", "T_cam_lidar", "translation", "quaternion", "rpy_deg", "lidar_frame",
          "camera_frame", "camera", "method", "score", "provenance", "T_lidar_cam", "T_lidar_cam_rpy_deg",
          "kitti_tr_velo_to_cam",
          "ros2_static_transform_publisher"}


def _calib(T_cam_lidar=T, camera=None, **kw) -> Calibration:
    camera = camera or PinholeCamera(1242, 375, K, "plumb_bob", [-0.1, 0.02, 0.001, -0.002, 0.0003])
    prov = make_provenance({"cloud": "scan.bin", "image": "img.png", "intrinsics": "cam.yaml"})
    return Calibration(T_cam_lidar, camera, method="mafreei2p-learned", score=0.8125, provenance=prov, **kw)


def test_round_trip_is_exact(tmp_path):
    calib = _calib()
    back = read_calibration(write_calibration(tmp_path / "c.yaml", calib))
    assert np.abs(back.T_cam_lidar - calib.T_cam_lidar).max() <= 1e-12
    assert np.array_equal(back.T_cam_lidar, calib.T_cam_lidar)  # repr floats: bit for bit in fact
    assert np.array_equal(back.camera.K, calib.camera.K) and np.array_equal(back.camera.dist, calib.camera.dist)
    assert back.camera.size == (1242, 375) and back.camera.distortion_model == "plumb_bob"
    assert (back.method, back.score, back.lidar_frame, back.camera_frame) == ("mafreei2p-learned", 0.8125,
                                                                              "lidar", "camera")
    assert back.provenance == calib.provenance
    assert [p.name for p in tmp_path.iterdir()] == ["c.yaml"]


@settings(max_examples=30, deadline=None)
@given(st.lists(st.floats(-1e3, 1e3, allow_nan=False), min_size=3, max_size=3),
       st.lists(st.floats(-np.pi, np.pi, allow_nan=False), min_size=3, max_size=3))
def test_round_trip_is_exact_for_any_transform(tmp_path_factory, xyz, rpy):
    path = tmp_path_factory.mktemp("rt") / "c.yaml"
    T_any = T_from_xyz_rpy(xyz, rpy)
    back = read_calibration(write_calibration(path, _calib(T_any)))
    assert np.abs(back.T_cam_lidar - T_any).max() <= 1e-12


def test_every_field_is_written_and_consistent(tmp_path):
    path = write_calibration(tmp_path / "c.yaml", _calib(lidar_frame="velodyne", camera_frame="cam_front_optical"))
    d = yaml.safe_load(path.read_text())
    assert set(d) == FIELDS
    assert np.array_equal(np.array(d["T_cam_lidar"]), T)
    assert np.allclose([d["translation"][k] for k in "xyz"], T[:3, 3])
    q = [d["quaternion"][k] for k in "xyzw"]
    assert np.allclose(quat_to_matrix(q), T[:3, :3]) and q[3] >= 0
    rpy = np.radians([d["rpy_deg"][k] for k in ("roll", "pitch", "yaw")])
    assert np.allclose(euler_to_matrix(rpy), T[:3, :3])
    assert np.allclose(d["rpy_deg"]["roll"], -90.44)
    assert np.allclose(np.array(d["T_lidar_cam"]), invert(T))
    rpy_lc = np.radians([d["T_lidar_cam_rpy_deg"][k] for k in ("roll", "pitch", "yaw")])
    assert np.allclose(euler_to_matrix(rpy_lc), invert(T)[:3, :3])
    assert (d["lidar_frame"], d["camera_frame"]) == ("velodyne", "cam_front_optical")
    cam = d["camera"]
    assert set(cam) == {"image_width", "image_height", "camera_matrix", "distortion_model",
                        "distortion_coefficients"}
    assert cam["camera_matrix"] == {"rows": 3, "cols": 3, "data": K.reshape(-1).tolist()}
    assert cam["distortion_coefficients"]["rows"] == 1 and cam["distortion_coefficients"]["cols"] == 5
    assert d["method"] == "mafreei2p-learned" and d["score"] == 0.8125
    prov = d["provenance"]
    assert prov["inputs"] == {"cloud": "scan.bin", "image": "img.png", "intrinsics": "cam.yaml"}
    assert prov["calib_app_version"] == __version__
    t = dt.datetime.fromisoformat(prov["time"].replace("Z", "+00:00"))
    assert t.tzinfo is not None and abs((dt.datetime.now(dt.timezone.utc) - t).total_seconds()) < 600


def test_kitti_line_and_ros2_command(tmp_path):
    text = write_calibration(tmp_path / "c.yaml", _calib()).read_text()
    lines = text.splitlines()  # each on one line, ready to paste
    assert any(ln.startswith("kitti_tr_velo_to_cam: 'Tr_velo_to_cam: ") and len(ln.split()) == 14 for ln in lines)
    assert any(ln.startswith("ros2_static_transform_publisher: ros2 run") and ln.endswith("--child-frame-id lidar")
               for ln in lines)
    d = yaml.safe_load(text)
    key, *nums = d["kitti_tr_velo_to_cam"].split()
    assert key == "Tr_velo_to_cam:" and len(nums) == 12
    assert np.allclose(np.array(nums, float).reshape(3, 4), T[:3], atol=1e-12)
    argv = shlex.split(d["ros2_static_transform_publisher"])
    assert argv[:4] == ["ros2", "run", "tf2_ros", "static_transform_publisher"]
    opts = dict(zip(argv[4::2], argv[5::2]))
    assert opts["--frame-id"] == "camera" and opts["--child-frame-id"] == "lidar"
    # tf publishes the child (lidar) pose in the parent (camera) frame: p_camera = T @ p_lidar = T_cam_lidar
    q = [float(opts[k]) for k in ("--qx", "--qy", "--qz", "--qw")]
    assert np.allclose(quat_to_matrix(q), T[:3, :3], atol=1e-12)
    assert np.allclose([float(opts[k]) for k in ("--x", "--y", "--z")], T[:3, 3], atol=1e-15)


def test_camera_block_is_a_camera_info_and_none_becomes_zero_plumb_bob(tmp_path):
    calib = _calib(camera=PinholeCamera(1242, 375, K))
    path = write_calibration(tmp_path / "c.yaml", calib)
    d = yaml.safe_load(path.read_text())
    assert d["camera"]["distortion_model"] == "plumb_bob"
    assert d["camera"]["distortion_coefficients"]["data"] == [0.0] * 5
    cam = read_intrinsics(path)  # our YAML is also an intrinsics file
    assert cam.size == (1242, 375) and np.array_equal(cam.K, K) and not cam.is_distorted
    back = read_calibration(path)
    assert not back.camera.is_distorted


def test_equidistant_and_null_score(tmp_path):
    calib = dataclasses.replace(_calib(camera=PinholeCamera(1242, 375, K, "equidistant", [0.1, 0.01, 0, 0.001])),
                                score=None)
    back = read_calibration(write_calibration(tmp_path / "c.yaml", calib))
    assert back.score is None and back.camera.distortion_model == "equidistant"
    assert np.array_equal(back.camera.dist, calib.camera.dist)


def test_calibration_rejects_non_rigid():
    with pytest.raises(ValueError, match="not a rigid transform"):
        Calibration(np.diag([1.0, 2.0, 1.0, 1.0]), PinholeCamera(10, 10, np.eye(3)))


@pytest.mark.parametrize("text,match", [
    ("T_cam_lidar: [[1, 0, 0, 0]\n  bad: indent: here\n", "malformed YAML"),
    ("- 1\n- 2\n", "no T_cam_lidar"),
    ("T_cam_lidar: [[2, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]]\ncamera: {}\n", "not a rigid transform"),
    ("T_cam_lidar: [[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]]\n", "no camera block"),
    ("T_cam_lidar: [[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]]\ncamera:\n  image_width: 10\n"
     "  image_height: 10\n  camera_matrix: {data: [0, 0, 5, 0, 1, 5, 0, 0, 1]}\n", "fx and fy must be > 0"),
])
def test_malformed_calibration_files(tmp_path, text, match):
    (tmp_path / "c.yaml").write_text(text)
    with pytest.raises(InputError, match=match) as e:
        read_calibration(tmp_path / "c.yaml")
    assert str(e.value).startswith(str(tmp_path / "c.yaml"))


def test_failed_write_leaves_previous_file(tmp_path, monkeypatch):
    path = write_calibration(tmp_path / "c.yaml", _calib())
    before = path.read_bytes()

    def boom(*a, **k):
        raise RuntimeError("disk full")

    monkeypatch.setattr("calib_app.io.calibration.calibration_to_dict", boom)
    with pytest.raises(RuntimeError):
        write_calibration(path, _calib(T_from_xyz_rpy([1, 2, 3], [0, 0, 0])))
    assert path.read_bytes() == before and [p.name for p in tmp_path.iterdir()] == ["c.yaml"]
