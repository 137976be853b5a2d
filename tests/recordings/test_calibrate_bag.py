"""calib-app calibrate --bag: the recording's frames into calibrate; the YAML, URDF and launch snippets beside it."""

from __future__ import annotations

import json
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import pytest
from bag_builder import spec, write_bag

from calib_app.app import launch
from calib_app.app.controller import SessionController
from calib_app.cli import main
from calib_app.geometry.se3 import apply, euler_to_matrix, invert, make_T, rotation_angle
from calib_app.io.calibration import read_calibration
from calib_app.io.clouds import read_cloud
from calib_app.recordings.bag_frames import BagOptions, read_bag
from calib_app.recordings.exports import ros2_launch, urdf_joint
from calib_app.recordings.pairing import PickConfig
from calib_app.recordings.to_calibrate import prepare
from calib_app.sessions import Session


def _err(T, ref):
    D = invert(ref) @ T
    return float(np.degrees(rotation_angle(D[:3, :3]))), float(np.linalg.norm(T[:3, 3] - ref[:3, 3]))


@pytest.mark.parametrize("name,sp", [("drive.mcap", spec(storage="mcap")),
                                     ("drive.bag", spec(version="ros1", compressed=True, ring_time=True))])
def test_calibrate_bag_init_from_tf(tmp_path, kitti_sample, capsys, name, sp):
    bag = write_bag(tmp_path / name, kitti_sample, sp)
    out = tmp_path / "out" / "calib.yaml"
    rc = main(["calibrate", "--bag", str(bag), "--init-from-tf", "--method", "edge", "--restarts", "0",
               "--frames", "2", "--out", str(out), "--json"])
    captured = capsys.readouterr()
    assert rc == 0, captured.err
    assert "picked 2 of 3 images" in captured.err
    calib = read_calibration(out)
    assert (calib.lidar_frame, calib.camera_frame) == ("velodyne", "camera_optical")
    inputs = calib.provenance["inputs"]
    assert inputs["recording"] == str(bag) and inputs["lidar_topic"] == "/velodyne_points"
    assert inputs["init"] == "/tf_static" and len(inputs["frames"]) == 2
    np.testing.assert_allclose(calib.provenance["T_start"], kitti_sample.static_T_cam_lidar, atol=1e-7)
    assert "--frame-id camera_optical --child-frame-id velodyne" in out.read_text()
    assert sorted(p.name for p in out.parent.iterdir()) == ["calib.launch.py", "calib.urdf", "calib.yaml"]
    assert not any(p.name.startswith(".") for p in tmp_path.rglob("*"))  # the frames' temporary folder is gone
    paths = json.loads(captured.out)["paths"]
    assert paths["out"] == str(out) and paths["recording"] == str(bag) and paths["urdf"].endswith("calib.urdf")
    joint = ET.fromstring((out.parent / "calib.urdf").read_text().split("-->", 1)[1])
    assert joint.find("parent").get("link") == "velodyne" and joint.find("child").get("link") == "camera_optical"
    compile((out.parent / "calib.launch.py").read_text(), "calib.launch.py", "exec")


def test_urdf_origin_and_launch_arguments_are_T_lidar_cam():
    T = make_T(euler_to_matrix(np.radians([-91.0, 1.0, -89.0])), np.array([0.06, -0.08, -0.27]))
    joint = ET.fromstring(urdf_joint(T, "velodyne", "cam_optical").split("-->", 1)[1])
    origin = joint.find("origin")
    xyz = np.array(origin.get("xyz").split(), float)
    rpy = np.array(origin.get("rpy").split(), float)
    np.testing.assert_allclose(make_T(euler_to_matrix(rpy), xyz), invert(T), atol=1e-12)
    text = ros2_launch(T, "velodyne", "cam_optical")
    args = text.split("arguments=[", 1)[1].split("]", 1)[0].replace('"', "").split(", ")
    kv = dict(zip(args[::2], args[1::2]))
    assert kv["--frame-id"] == "velodyne" and kv["--child-frame-id"] == "cam_optical"
    np.testing.assert_allclose([float(kv[k]) for k in ("--x", "--y", "--z")], invert(T)[:3, 3], atol=1e-12)


def test_without_an_init_the_network_searches_one_frame_and_auto_all(tmp_path, kitti_sample):
    bag = write_bag(tmp_path / "b", kitti_sample, spec())
    files = prepare(read_bag(bag, BagOptions(pick=PickConfig(frames=3))), tmp_path / "calib.yaml", method="learned")
    try:
        assert len(files.clouds) == 1 and "searches one frame" in files.note and files.init is None
    finally:
        files.cleanup()
    files = prepare(read_bag(bag, BagOptions(pick=PickConfig(frames=3))), tmp_path / "calib.yaml")  # auto
    try:  # auto finds a start on the first frame and refines over all (calibrate.pipeline.found_start)
        assert len(files.clouds) == 3 and not files.note and files.init is None
    finally:
        files.cleanup()
    assert not any(p.name.startswith(".calib") for p in tmp_path.iterdir())


def test_bag_and_cloud_together_is_an_error(tmp_path, capsys):
    rc = main(["calibrate", "--bag", str(tmp_path / "x.bag"), "--cloud", "a.bin", "--image", "a.png", "--out",
               str(tmp_path / "c.yaml")])
    assert rc == 2 and "either a recording or --cloud/--image" in capsys.readouterr().err
    rc = main(["calibrate", "--cloud", "a.bin", "--image", "a.png", "--out", str(tmp_path / "c.yaml")])
    assert rc == 2 and "missing --intrinsics" in capsys.readouterr().err
    rc = main(["calibrate", "--init-from-tf", "--cloud", "a.bin", "--image", "a.png", "--intrinsics", "i.yaml",
               "--out", str(tmp_path / "c.yaml")])
    assert rc == 2 and "--init-from-tf needs a recording" in capsys.readouterr().err


@pytest.mark.slow
def test_calibrate_bag_result_against_the_reference(tmp_path, kitti_sample_full, capsys):
    """Whole KITTI scans in a ROS 2 bag, start 1.5 deg / 3 cm off the reference: the rotation lands within 0.6 deg
    of it (the edge method pins rotation far better than translation on two frames), and the result is the one
    calibrate gives on the frames' own files."""
    sample = kitti_sample_full
    ref = sample.static_T_cam_lidar
    bag = write_bag(tmp_path / "drive", sample, spec(storage="sqlite3", compressed=True))
    off = make_T(euler_to_matrix(np.radians([1.0, -0.8, 0.7])), np.array([0.02, -0.015, 0.015])) @ ref
    init = tmp_path / "init.txt"
    np.savetxt(init, off)
    out = tmp_path / "calib.yaml"
    assert main(["calibrate", "--bag", str(bag), "--init", str(init), "--method", "edge", "--restarts", "0",
                 "--frames", "2", "--out", str(out)]) == 0, capsys.readouterr().err
    T = read_calibration(out).T_cam_lidar
    rot0, tr0 = _err(off, ref)
    rot, tr = _err(T, ref)
    assert rot < 0.6 and rot < rot0 / 2 and tr < 0.1, (rot, tr, rot0, tr0)
    direct = tmp_path / "direct.yaml"
    rig = sample.frames
    assert main(["calibrate", "--cloud", *[str(f.image_path.parent.parent / "cloud.bin") for f in rig],
                 "--image", *[str(f.image_path) for f in rig],
                 "--intrinsics", str(rig[0].image_path.parent / "camera_info.yaml"), "--init", str(init),
                 "--method", "edge", "--restarts", "0", "--out", str(direct)]) == 0
    rot_d, tr_d = _err(T, read_calibration(direct).T_cam_lidar)
    assert rot_d < 1e-6 and tr_d < 1e-6, (rot_d, tr_d)


def test_serve_bag_creates_a_session_of_every_picked_frame(tmp_path, kitti_sample, monkeypatch, capsys):
    served = []
    monkeypatch.setattr(launch, "start_app", lambda session, **kw: served.append(session) or "app")
    monkeypatch.setattr(launch, "serve_forever", lambda app, what="session": 0)
    bag = write_bag(tmp_path / "drive.bag", kitti_sample, spec(version="ros1", compressed=True))
    root = tmp_path / "sessions"
    assert main(["serve", "--bag", str(bag), "--init-from-tf", "--frame", "1", "--frames", "3", "--session", "s1",
                 "--sessions-root", str(root)]) == 0, capsys.readouterr().err
    session = Session.open("s1", root)
    assert served and served[0].path == session.path
    np.testing.assert_allclose(session.state["T_init"], kitti_sample.static_T_cam_lidar, atol=1e-7)
    assert session.state["T_gt"] is None  # the recording's /tf is the start being checked, not a reference
    rig = session.state["rig"]
    assert len(rig["frames"]) == 3 and rig["frame"] == 1  # every picked frame, the --frame one shown
    inputs = session.state["inputs"]
    assert all(inputs[k].startswith(str(session.path / "inputs")) for k in ("cloud", "image", "intrinsics"))
    for f in rig["frames"]:  # every frame's files copied in: the session does not need the recording again
        assert Path(f["cloud"]).is_file() and f["cloud"].startswith(str(session.path))
    scans = {len(read_cloud(f["cloud"]).points) for f in rig["frames"]}
    assert scans <= {len(f.points) for f in kitti_sample.frames} and len(scans) > 1  # three different scans
    assert len(SessionController.open(session).run_frames()) == 3  # a Run scores all of them
    assert main(["serve", "--bag", str(bag), "--frame", "5", "--session", "s2", "--sessions-root", str(root)]) == 2
    assert "--frame 5: the recording gave 3 frames (0..2)" in capsys.readouterr().err
    assert not (root / "s2").exists()


def test_calibrate_gets_the_scans_moved_to_the_image_time(tmp_path, nuscenes_sample):
    bag = write_bag(tmp_path / "m", nuscenes_sample, spec(storage="mcap", moving=True))
    rec = read_bag(bag, BagOptions(pick=PickConfig(frames=3)))
    files = prepare(rec, tmp_path / "calib.yaml", init_from_tf=True)
    try:
        assert len(files.clouds) == 3
        np.testing.assert_allclose(np.loadtxt(files.init), nuscenes_sample.static_T_cam_lidar, atol=1e-7)
        for cloud, f in zip(files.clouds, rec.frames):
            moved = apply(f.motion_T_lidar, f.cloud.points)
            np.testing.assert_allclose(read_cloud(cloud).points, moved, atol=1e-4)
            assert np.abs(moved - f.cloud.points).max() > 0.1
    finally:
        files.cleanup()
