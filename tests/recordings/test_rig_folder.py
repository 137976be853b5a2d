"""A rig folder as one Recording per camera: the frames picked, the stored extrinsic as the start, the motion kept."""

from __future__ import annotations

import numpy as np
import pytest
from rig_builder import small_rig, source_rig

from calib_app.errors import InputError
from calib_app.geometry.se3 import apply, euler_to_matrix, make_T
from calib_app.io.clouds import read_cloud
from calib_app.io.rig import read_rig
from calib_app.recordings.rig_folder import frame_ids, pick_views, read_rig_camera, select_cameras
from calib_app.recordings.to_calibrate import prepare

NUSCENES = "nuscenes_scene-0523"
OFFSET = make_T(euler_to_matrix(np.radians([0.3, -0.2, 0.4])), np.array([0.02, -0.01, 0.03]))


@pytest.fixture(scope="module")
def nuscenes(real_rigs):
    return source_rig(real_rigs / NUSCENES)


def test_frames_spread_over_the_camera_and_the_stored_extrinsic_is_the_start(nuscenes):
    pick = pick_views(nuscenes, "CAM_BACK", 4)
    assert [f.name for f, _ in pick.views] == ["000", "013", "026", "039"] and pick.of == 40 and not pick.note
    np.testing.assert_allclose(pick.T_init, nuscenes.frames[0].views["CAM_BACK"].static_T_cam_lidar)
    assert "CAM_BACK: picked 4 of 40 frames (000, 013, 026, 039); 4 moved" in pick.table()
    assert [f.name for f, _ in pick_views(nuscenes, "CAM_BACK", 1).views] == ["000"]


def test_frames_with_another_calibration_are_left_out(real_rigs, tmp_path):
    src = real_rigs / NUSCENES
    a = small_rig(src, tmp_path / "a", ("000", "010", "020"), ("CAM_FRONT",))
    b = small_rig(src, tmp_path / "b", ("030",), ("CAM_FRONT",), offsets={"CAM_FRONT": OFFSET})
    (b / "030").rename(a / "030")  # one frame whose stored extrinsic differs
    rig = read_rig(a)
    assert [f.name for f in rig.frames] == ["000", "010", "020"]  # rig.yaml lists three; drop the list:
    (a / "rig.yaml").unlink()
    pick = pick_views(read_rig(a), "CAM_FRONT", 4)
    assert [f.name for f, _ in pick.views] == ["000", "010", "020"] and pick.of == 4
    assert "2 different calibrations" in pick.note and "asked for 4 frames, 3 share one" in pick.note


def test_cameras_and_frame_ids(real_rigs, tmp_path):
    root = small_rig(real_rigs / NUSCENES, tmp_path / "r", ("000",), ("CAM_FRONT", "CAM_BACK"),
                     rig_yaml={"lidar": {"frame_id": "velodyne"},
                               "cameras": [{"name": "CAM_FRONT", "frame_id": "front_optical"}, "CAM_BACK"]})
    rig = read_rig(root)
    assert select_cameras(rig, None) == ("CAM_FRONT", "CAM_BACK")
    assert select_cameras(rig, ["CAM_BACK", "CAM_BACK"]) == ("CAM_BACK",)
    with pytest.raises(InputError, match=r"'CAM_SIDE': no such camera in the rig \(cameras: CAM_FRONT, CAM_BACK\)"):
        select_cameras(rig, ["CAM_SIDE"])
    assert frame_ids(rig, "CAM_FRONT") == ("velodyne", "front_optical")
    assert frame_ids(rig, "CAM_BACK") == ("velodyne", "CAM_BACK")
    with pytest.raises(InputError, match="--frames must be >= 1"):
        pick_views(rig, "CAM_FRONT", 0)


def test_the_clouds_passed_on_are_moved_to_the_image_time(real_rigs, tmp_path):
    root = small_rig(real_rigs / NUSCENES, tmp_path / "r", ("000", "020"), ("CAM_FRONT",))
    rig = read_rig(root)
    rec = read_rig_camera(rig, pick_views(rig, "CAM_FRONT", 2))
    assert rec.kind == "rig" and rec.camera_name == "CAM_FRONT" and (rec.lidar_frame, rec.camera_frame) == (
        "lidar", "CAM_FRONT")
    files = prepare(rec, tmp_path / "out" / "calib.yaml", init_from_tf=True)
    try:
        assert len(files.clouds) == 2
        for path, (frame, view) in zip(files.clouds, ((f, f.views["CAM_FRONT"]) for f in rig.frames)):
            raw = read_cloud(frame.cloud_path).points
            moved = read_cloud(path).points
            assert np.linalg.norm(view.motion_T_lidar[:3, 3]) > 0.1  # the rig drove between scan and image
            np.testing.assert_allclose(moved, apply(view.motion_T_lidar, raw.astype(np.float64)), atol=1e-4)
            assert np.abs(moved - raw).max() > 0.1
        np.testing.assert_allclose(np.loadtxt(files.init), rig.frames[0].views["CAM_FRONT"].static_T_cam_lidar,
                                   atol=1e-12)
    finally:
        files.cleanup()


def test_init_from_tf_needs_a_stored_extrinsic(real_rigs, tmp_path):
    root = small_rig(real_rigs / NUSCENES, tmp_path / "r", ("000",), ("CAM_FRONT",))
    for p in (root / "000" / "CAM_FRONT").glob("*"):
        if p.name in ("meta.yaml", "T_cam_lidar.txt"):
            p.unlink()
    rig = read_rig(root)
    rec = read_rig_camera(rig, pick_views(rig, "CAM_FRONT", 1))
    assert rec.T_init is None
    with pytest.raises(InputError, match="--init-from-tf: the rig folder has no transform.*camera CAM_FRONT"):
        prepare(rec, tmp_path / "calib.yaml", init_from_tf=True)
