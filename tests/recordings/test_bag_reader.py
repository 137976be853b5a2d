"""read_bag on bags written with rosbags' writers from the shared real frames: ROS 1, ROS 2 sqlite3 and MCAP."""

from __future__ import annotations

import copy

import numpy as np
import pytest
from bag_builder import ring_and_time, spec, write_bag

from calib_app.errors import InputError
from calib_app.geometry.camera import PinholeCamera
from calib_app.io.images import read_image
from calib_app.recordings.bag_frames import BagOptions, camera_name, read_bag
from calib_app.recordings.pairing import PickConfig

FORMATS = {"ros1": spec(version="ros1"), "ros2-sqlite3": spec(storage="sqlite3"), "ros2-mcap": spec(storage="mcap")}


def _path(tmp_path, name, sp):
    return tmp_path / (f"{name}.bag" if sp.version == "ros1" else name)


@pytest.mark.parametrize("name", list(FORMATS))
def test_every_format_gives_the_pairs_intrinsics_and_init(tmp_path, kitti_sample, name):
    sp = FORMATS[name]
    bag = write_bag(_path(tmp_path, name, sp), kitti_sample, sp)
    rec = read_bag(bag, BagOptions(pick=PickConfig(frames=3)))
    assert rec.kind == sp.version
    assert rec.topics == {"lidar": "/velodyne_points", "image": "/camera/image_raw",
                          "camera_info": "/camera/camera_info"}
    assert (rec.lidar_frame, rec.camera_frame) == ("velodyne", "camera_optical")
    assert len(rec.frames) == 3
    for f, src in zip(rec.frames, kitti_sample.frames):
        assert f.scan_s == pytest.approx(src.scan_s, abs=1e-9)
        assert f.image_s - f.scan_s == pytest.approx(0.01, abs=1e-6)
        np.testing.assert_array_equal(f.cloud.points, src.points[:, :3])
        np.testing.assert_array_equal(f.cloud.intensity, src.points[:, 3])
        np.testing.assert_array_equal(f.image, read_image(src.image_path))
        np.testing.assert_array_equal(f.motion_T_lidar, np.eye(4))
    K = np.asarray(kitti_sample.camera_info["camera_matrix"]["data"]).reshape(3, 3)
    np.testing.assert_allclose(rec.camera.K, K)
    assert (rec.camera.width, rec.camera.height) == (1242, 375)
    # the initial guess from /tf_static: base_link -> velodyne and base_link -> camera give the rig's T_cam_lidar
    np.testing.assert_allclose(rec.T_init, kitti_sample.static_T_cam_lidar, atol=1e-7)
    assert "picked 3 of 3 images" in rec.table


@pytest.mark.parametrize("encoding", ["bgr8", "mono8"])
def test_raw_image_encodings(tmp_path, kitti_sample, encoding):
    bag = write_bag(tmp_path / "b", kitti_sample, spec(encoding=encoding))
    rec = read_bag(bag, BagOptions(pick=PickConfig(frames=1)))
    rgb = read_image(kitti_sample.frames[1].image_path)
    want = rgb if encoding == "bgr8" else np.repeat(rgb.mean(axis=2).astype(np.uint8)[:, :, None], 3, axis=2)
    np.testing.assert_array_equal(rec.frames[0].image, want)


@pytest.mark.parametrize("version", ["ros1", "ros2"])
def test_compressed_images_keep_their_bytes(tmp_path, kitti_sample, version):
    sp = spec(version=version, compressed=True, storage="mcap")
    bag = write_bag(_path(tmp_path, "c", sp), kitti_sample, sp)
    rec = read_bag(bag, BagOptions(pick=PickConfig(frames=3)))
    assert rec.topics["image"] == "/camera/image_raw/compressed"
    assert rec.camera_name == "camera"
    for f, src in zip(rec.frames, kitti_sample.frames):
        assert f.image_bytes == src.image_path.read_bytes()
        assert f.image_ext == ".png"
        np.testing.assert_array_equal(f.image, read_image(src.image_path))


def test_clouds_with_ring_and_time_fields(tmp_path, kitti_sample):
    bag = write_bag(tmp_path / "r", kitti_sample, spec(storage="mcap", ring_time=True))
    rec = read_bag(bag, BagOptions(pick=PickConfig(frames=3)))
    for f, src in zip(rec.frames, kitti_sample.frames):
        ring, t = ring_and_time(src.points)
        np.testing.assert_array_equal(f.cloud.ring, ring)
        np.testing.assert_allclose(f.point_time_s, t.astype(np.float64), atol=1e-7)
        assert f.point_motion is None  # no odometry: nothing to de-skew with


def test_nan_points_are_dropped_with_a_note(tmp_path, kitti_sample, caplog):
    bag = write_bag(tmp_path / "n", kitti_sample, spec(nan_points=25))
    with caplog.at_level("WARNING", logger="calib_app"):
        rec = read_bag(bag, BagOptions(pick=PickConfig(frames=1)))
    f = rec.frames[0]
    assert f.cloud.dropped == 25 and len(f.cloud) == len(kitti_sample.frames[1].points) - 25
    assert "dropped 25 of" in caplog.text


def test_moving_rig_motion_and_deskew_from_tf(tmp_path, nuscenes_sample):
    """nuScenes keyframes (image up to 48 ms before the scan, 4-9 m/s): /tf map -> base_link from the ego poses."""
    bag = write_bag(tmp_path / "m", nuscenes_sample, spec(storage="mcap", compressed=True, moving=True,
                                                           ring_time=True))
    rec = read_bag(bag, BagOptions(pick=PickConfig(frames=3)))
    np.testing.assert_allclose(rec.T_init, nuscenes_sample.static_T_cam_lidar, atol=1e-7)
    for f, src in zip(rec.frames, nuscenes_sample.frames):
        assert f.image_s - f.scan_s == pytest.approx(src.image_s - src.scan_s, abs=1e-6)
        # the rig folder's own motion_T_lidar (from the same ego poses, nuScenes devkit convention)
        np.testing.assert_allclose(f.motion_T_lidar, src.motion_T_lidar, atol=1e-6)
        assert np.linalg.norm(f.motion_T_lidar[:3, 3]) > 0.1  # it moved tens of centimetres
        assert f.point_motion is not None
        moved = f.cloud_at_image_time().points
        assert not np.allclose(moved, f.cloud.points, atol=0.05)


def test_camera_name_from_topic():
    assert camera_name("/cam_front/image_raw") == "cam_front"
    assert camera_name("/camera/image_raw/compressed") == "camera"
    assert camera_name("/sensing/camera/left/image_rect_color") == "sensing_camera_left"
    assert camera_name("/image") == "camera"


def test_intrinsics_option_replaces_a_missing_camera_info(tmp_path, kitti_sample):
    bag = write_bag(tmp_path / "i", kitti_sample, spec(camera_info=False))
    cam = PinholeCamera(1242, 375, np.array([[700.0, 0, 620], [0, 700, 180], [0, 0, 1]]))
    rec = read_bag(bag, BagOptions(pick=PickConfig(frames=1), camera=cam))
    assert rec.camera is cam and rec.topics["camera_info"] is None


def test_several_image_topics_resolved_by_option(tmp_path, kitti_sample):
    bag = write_bag(tmp_path / "s", kitti_sample, spec(extra_image_topic=True))
    rec = read_bag(bag, BagOptions(image_topic="/camera2/image_raw", pick=PickConfig(frames=1)))
    assert rec.topics["image"] == "/camera2/image_raw" and rec.camera_name == "camera2"


def test_the_source_ring_field_travels_through_the_bag(tmp_path, nuscenes_sample):
    bag = write_bag(tmp_path / "g", nuscenes_sample, spec(storage="mcap"))
    rec = read_bag(bag, BagOptions(pick=PickConfig(frames=3)))
    for f, src in zip(rec.frames, nuscenes_sample.frames):
        np.testing.assert_array_equal(f.cloud.ring, src.ring)
        assert f.point_time_s is None


def test_frames_while_the_rig_turns_are_skipped(tmp_path, nuscenes_sample):
    bag = write_bag(tmp_path / "t", nuscenes_sample, spec(storage="mcap", moving=True))
    with pytest.raises(InputError, match=r"every image was skipped \(turning \d+ deg/s"):
        read_bag(bag, BagOptions(pick=PickConfig(frames=3, max_turn_deg_s=1e-3)))
    assert len(read_bag(bag, BagOptions(pick=PickConfig(frames=3, max_turn_deg_s=90.0))).frames) == 3


def test_odometry_that_misses_a_frame_is_noted(tmp_path, nuscenes_sample):
    sample = copy.deepcopy(nuscenes_sample)
    sample.frames[2].T_world_base_scan = sample.frames[2].T_world_base_image = None  # no /tf near frame 2
    bag = write_bag(tmp_path / "o", sample, spec(storage="mcap", moving=True))
    rec = read_bag(bag, BagOptions(pick=PickConfig(frames=3)))
    np.testing.assert_allclose(rec.frames[0].motion_T_lidar, sample.frames[0].motion_T_lidar, atol=1e-6)
    np.testing.assert_array_equal(rec.frames[2].motion_T_lidar, np.eye(4))
    assert any("does not cover the scan and image times of frame(s) 002" in n for n in rec.notes)


def test_images_without_header_stamps_pair_by_bag_time(tmp_path, kitti_sample):
    bag = write_bag(tmp_path / "z", kitti_sample, spec(zero_image_stamps=True))
    rec = read_bag(bag, BagOptions(pick=PickConfig(frames=3)))
    for f, src in zip(rec.frames, kitti_sample.frames):
        assert f.image_s == pytest.approx(src.image_s + 0.002, abs=1e-6)  # the bag time the builder wrote it at
    assert any("3 scans/images have no header stamp" in n for n in rec.notes)
