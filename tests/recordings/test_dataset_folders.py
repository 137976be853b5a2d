"""The KITTI raw drive and nuScenes folder readers, on folders rebuilt from the shared rig frames."""

from __future__ import annotations

import numpy as np
import pytest
import yaml
from bag_builder import KITTI_FRAMES, NUSCENES_FRAMES
from dataset_builder import make_kitti_raw, make_nuscenes

from calib_app.cli import main
from calib_app.errors import InputError
from calib_app.io.clouds import read_cloud
from calib_app.recordings.kitti_raw import read_kitti_raw_drive
from calib_app.recordings.nuscenes import read_nuscenes
from calib_app.recordings.pairing import PickConfig


def test_kitti_raw_drive(tmp_path, kitti_rig):
    drive = make_kitti_raw(tmp_path, kitti_rig, KITTI_FRAMES)
    rec = read_kitti_raw_drive(drive, PickConfig(frames=3))
    assert rec.kind == "kitti_raw" and rec.camera_name == "image_02"
    ref = np.loadtxt(kitti_rig / KITTI_FRAMES[0] / "image_02" / "T_cam_lidar.txt")
    np.testing.assert_allclose(rec.T_init, ref, atol=1e-9)
    assert (rec.camera.width, rec.camera.height) == (1242, 375)
    np.testing.assert_allclose(rec.camera.K[0], [721.5377, 0, 609.5593])
    for f, name in zip(rec.frames, KITTI_FRAMES):
        np.testing.assert_array_equal(f.cloud.points, read_cloud(kitti_rig / name / "cloud.bin").points)
        assert f.image_bytes == (kitti_rig / name / "image_02" / "image.png").read_bytes()
        assert f.image_s - f.scan_s == pytest.approx(0.004, abs=1e-6)


def test_kitti_raw_without_timestamps_pairs_by_name(tmp_path, kitti_rig):
    drive = make_kitti_raw(tmp_path, kitti_rig, KITTI_FRAMES[:2], stamps=False)
    rec = read_kitti_raw_drive(drive, PickConfig(frames=2))
    assert len(rec.frames) == 2 and rec.frames[0].scan_s is None
    assert any("paired by file name" in n for n in rec.notes)


def test_kitti_raw_missing_calib(tmp_path, kitti_rig):
    drive = make_kitti_raw(tmp_path, kitti_rig, KITTI_FRAMES[:1])
    (drive.parent / "calib_velo_to_cam.txt").unlink()
    with pytest.raises(InputError, match="no calib_velo_to_cam.txt in the drive folder or beside it"):
        read_kitti_raw_drive(drive)


def test_nuscenes_folder_motion_from_ego_poses(tmp_path, nuscenes_rig):
    root = make_nuscenes(tmp_path, nuscenes_rig, NUSCENES_FRAMES)
    rec = read_nuscenes(root, "scene-0523", "CAM_FRONT", PickConfig(frames=3))
    assert (rec.lidar_frame, rec.camera_frame, rec.camera_name) == ("LIDAR_TOP", "CAM_FRONT", "CAM_FRONT")
    assert len(rec.frames) == 3
    for f, name in zip(rec.frames, NUSCENES_FRAMES):
        meta = yaml.safe_load((nuscenes_rig / name / "CAM_FRONT" / "meta.yaml").read_text())
        np.testing.assert_allclose(rec.T_init, meta["static_T_cam_lidar"], atol=1e-6)
        np.testing.assert_allclose(f.motion_T_lidar, meta["motion_T_lidar"], atol=1e-6)
        np.testing.assert_allclose(rec.T_init @ f.motion_T_lidar,
                                   np.loadtxt(nuscenes_rig / name / "CAM_FRONT" / "T_cam_lidar.txt"), atol=1e-6)
        assert f.image_s - f.scan_s == pytest.approx(meta["timestamps"]["image_minus_scan_s"], abs=1e-6)
        assert len(f.cloud) == meta["cloud"]["points"]


def test_nuscenes_unknown_scene_lists_the_scenes(tmp_path, nuscenes_rig):
    root = make_nuscenes(tmp_path, nuscenes_rig, NUSCENES_FRAMES[:1])
    with pytest.raises(InputError, match=r"scene.json: no scene 'scene-9999'; it has: scene-0523"):
        read_nuscenes(root, "scene-9999")


def test_frames_command_on_both_folders(tmp_path, kitti_rig, nuscenes_rig, capsys):
    drive = make_kitti_raw(tmp_path / "k", kitti_rig, KITTI_FRAMES)
    assert main(["frames", "--kitti-raw", str(drive), "--frames", "2", "--out", str(tmp_path / "rk")]) == 0
    assert sorted(p.name for p in (tmp_path / "rk").iterdir()) == ["000", "001", "rig.yaml"]
    root = make_nuscenes(tmp_path / "n", nuscenes_rig, NUSCENES_FRAMES)
    assert main(["frames", "--nuscenes", str(root), "--scene", "scene-0523", "--out", str(tmp_path / "rn")]) == 0
    assert (tmp_path / "rn" / "002" / "CAM_FRONT" / "image.jpg").is_file()
    assert main(["frames", "--nuscenes", str(root), "--out", str(tmp_path / "rx")]) == 2
    assert "--nuscenes needs --scene NAME" in capsys.readouterr().err
