"""calib-app frames --bag: the picked frames as a rig folder (the layout of ../shared/data/real/README.md)."""

from __future__ import annotations

import numpy as np
import pytest
import yaml
from bag_builder import spec, write_bag

from calib_app.cli import main
from calib_app.io.clouds import read_cloud
from calib_app.io.extrinsics import read_extrinsic
from calib_app.io.images import read_image
from calib_app.io.intrinsics import read_intrinsics
from calib_app.io.rig import load_view, read_rig


def test_frames_writes_the_rig_layout(tmp_path, kitti_sample, capsys):
    bag = write_bag(tmp_path / "drive.bag", kitti_sample, spec(version="ros1", ring_time=True))
    out = tmp_path / "rig"
    assert main(["frames", "--bag", str(bag), "--frames", "3", "--out", str(out)]) == 0
    captured = capsys.readouterr()
    assert "picked 3 of 3 images" in captured.err and f"wrote {out}: 3 frames of camera" in captured.out
    assert sorted(p.name for p in out.iterdir()) == ["000", "001", "002", "rig.yaml"]
    rig = yaml.safe_load((out / "rig.yaml").read_text())
    assert rig["frames"] == ["000", "001", "002"] and rig["cameras"][0]["name"] == "camera"
    assert rig["lidar"]["frame_id"] == "velodyne"
    for name, src in zip(rig["frames"], kitti_sample.frames):
        cdir = out / name / "camera"
        assert sorted(p.name for p in cdir.iterdir()) == ["T_cam_lidar.txt", "camera_info.yaml", "image.png",
                                                          "meta.yaml"]
        cloud = read_cloud(out / name / "cloud.pcd")
        np.testing.assert_array_equal(cloud.points, src.points[:, :3])
        assert cloud.ring is not None
        np.testing.assert_array_equal(read_image(cdir / "image.png"), read_image(src.image_path))
        cam = read_intrinsics(cdir / "camera_info.yaml")
        assert (cam.width, cam.height) == (1242, 375)
        np.testing.assert_allclose(read_extrinsic(cdir / "T_cam_lidar.txt"), src.T_cam_lidar, atol=1e-7)
        meta = yaml.safe_load((cdir / "meta.yaml").read_text())
        assert meta["timestamps"]["scan_s"] == pytest.approx(src.scan_s)
        assert meta["timestamps"]["image_s"] == pytest.approx(src.image_s)
        np.testing.assert_allclose(meta["static_T_cam_lidar"], kitti_sample.static_T_cam_lidar, atol=1e-7)
        np.testing.assert_allclose(meta["motion_T_lidar"], np.eye(4))
        info = yaml.safe_load((cdir / "camera_info.yaml").read_text())
        assert info["projection_matrix"]["data"][3::4] == [0.0, 0.0, 0.0]  # [K | 0]


def test_moving_rig_folder_keeps_the_motion(tmp_path, nuscenes_sample):
    bag = write_bag(tmp_path / "m", nuscenes_sample, spec(storage="mcap", compressed=True, moving=True))
    out = tmp_path / "rig"
    assert main(["frames", "--bag", str(bag), "--out", str(out)]) == 0
    for name, src in zip(("000", "001", "002"), nuscenes_sample.frames):
        cdir = out / name / "camera"
        assert (cdir / "image.jpg").read_bytes() == src.image_path.read_bytes()
        meta = yaml.safe_load((cdir / "meta.yaml").read_text())
        np.testing.assert_allclose(meta["motion_T_lidar"], src.motion_T_lidar, atol=1e-6)
        # T_cam_lidar.txt = static @ motion: the transform this image agrees with, as in the shared rigs
        np.testing.assert_allclose(np.loadtxt(cdir / "T_cam_lidar.txt"), src.T_cam_lidar, atol=1e-6)


def test_the_rig_reader_takes_the_folder(tmp_path, nuscenes_sample):
    bag = write_bag(tmp_path / "m", nuscenes_sample, spec(storage="sqlite3", moving=True, ring_time=True))
    out = tmp_path / "rig"
    assert main(["frames", "--bag", str(bag), "--out", str(out)]) == 0
    rig = read_rig(out)
    assert len(rig.frames) == 3
    view = rig.frames[0].views["camera"]
    np.testing.assert_allclose(view.motion_T_lidar, nuscenes_sample.frames[0].motion_T_lidar, atol=1e-6)
    np.testing.assert_allclose(view.static_T_cam_lidar, nuscenes_sample.static_T_cam_lidar, atol=1e-6)
    lv = load_view(rig.frames[0], "camera")
    assert lv.cloud.ring is not None and lv.cloud.time is not None  # the recording's ring and time fields
