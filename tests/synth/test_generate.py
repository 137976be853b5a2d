"""generate_dataset / SequenceSim: the KITTI layout on disk, its readers, determinism, exact ground truth."""

from __future__ import annotations

import hashlib

import numpy as np
import pytest

from calib_app.geometry.se3 import apply, axis_angle_to_matrix, invert, make_T
from calib_app.io.clouds import read_cloud
from calib_app.io.images import read_image
from calib_app.io.kitti import read_kitti_calib
from calib_app.synth.generate import SequenceSim, generate_dataset, make_demo_frame, sequence_seed
from calib_app.synth.sensors import CAMERAS, KITTI_T_CAM0_LIDAR


def _digests(root):
    return {str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(root.rglob("*")) if p.is_file()}


def test_tiny_dataset_files_dtypes_shapes(tiny_dataset):
    root, summary = tiny_dataset
    seq = root / "sequences" / "00"
    assert summary.frames == 2
    names = sorted(str(p.relative_to(root)) for p in root.rglob("*") if p.is_file())
    assert names == ["poses/00.txt", "sequences/00/calib.txt", "sequences/00/image_2/000000.png",
                     "sequences/00/image_2/000001.png", "sequences/00/times.txt",
                     "sequences/00/velodyne/000000.bin", "sequences/00/velodyne/000001.bin", "synth.yaml"]
    for k in range(2):
        raw = np.fromfile(seq / "velodyne" / f"{k:06d}.bin", dtype="<f4")
        assert raw.size % 4 == 0
        scan = raw.reshape(-1, 4)  # (N, 4) x, y, z, intensity
        assert 60_000 < scan.shape[0] < 64 * 2083  # a street scan: most of the 133k rays return
        assert np.all(np.isfinite(scan))
        assert 0.0 <= scan[:, 3].min() and scan[:, 3].max() <= 1.0
        r = np.linalg.norm(scan[:, :3], axis=1)
        assert r.min() > 0.8 and r.max() < 120.5
        image = read_image(seq / "image_2" / f"{k:06d}.png")
        assert image.shape == (376, 1241, 3) and image.dtype == np.uint8
        assert 20 < image.mean() < 235 and image.std() > 15  # exposed, not blank
    times = np.loadtxt(seq / "times.txt")
    np.testing.assert_allclose(times, [0.0, 0.1])
    poses = np.loadtxt(root / "poses" / "00.txt")
    assert poses.shape == (2, 12)
    np.testing.assert_array_equal(poses[0], np.eye(4)[:3].reshape(-1))


def test_kitti_readers_load_it(tiny_dataset):
    root, _ = tiny_dataset
    seq = root / "sequences" / "00"
    calib = read_kitti_calib(seq / "calib.txt", camera=2)
    assert calib.layout == "odometry"
    np.testing.assert_allclose(calib.K, CAMERAS["kitti"].K, atol=1e-9)
    sim = SequenceSim(3, 0, 2)  # the generator's own rig for sequence 0 of seed 3
    np.testing.assert_allclose(calib.T_cam_lidar, sim.rig.T_cam_lidar(2), atol=1e-10)
    np.testing.assert_allclose(calib.T_rect0_lidar, sim.rig.T_cam0_lidar, atol=1e-10)
    # camera 2 sits ~6 cm left of camera 0, as in KITTI
    c0, c2 = invert(calib.T_rect0_lidar)[:3, 3], invert(calib.T_cam_lidar)[:3, 3]
    assert 0.055 < np.linalg.norm(c0 - c2) < 0.065
    cloud = read_cloud(seq / "velodyne" / "000001.bin")
    assert cloud.points.dtype == np.float32 and cloud.points.shape[1] == 3
    frame = sim.render(1)
    np.testing.assert_array_equal(cloud.points, frame.scan.points)
    np.testing.assert_array_equal(cloud.intensity, frame.scan.intensity)
    np.testing.assert_array_equal(read_image(seq / "image_2" / "000001.png"), frame.image)


def test_rig_resembles_kitti_with_jitter(small_lidar, small_camera):
    Ts = [SequenceSim(s, 0, 1, small_lidar, small_camera).rig.T_cam0_lidar for s in range(4)]
    for T in Ts:
        dR = T[:3, :3] @ KITTI_T_CAM0_LIDAR[:3, :3].T
        angle = np.degrees(np.arccos(np.clip((np.trace(dR) - 1) / 2, -1, 1)))
        assert angle < 1.8  # each axis-angle component within +-1 deg
        assert np.abs(T[:3, 3] - KITTI_T_CAM0_LIDAR[:3, 3]).max() < 0.0301
        np.testing.assert_allclose(T[:3, :3] @ T[:3, :3].T, np.eye(3), atol=1e-12)
    assert not np.allclose(Ts[0], Ts[1])  # not one memorisable extrinsic


def test_lidar_points_land_where_the_camera_saw_them(small_lidar):
    """Exact ground truth: a LiDAR point projected with the true T_cam_lidar hits a pixel whose rendered depth is
    that point's depth (up to range noise and pixel rounding), because both sensors ray-cast the same geometry."""
    frame = SequenceSim(11, 0, 2, small_lidar, "kitti").render(1)

    def relative_depth_error(T_cam_lidar):
        p_cam = apply(T_cam_lidar, frame.scan.points)
        m = frame.camera.in_frustum(p_cam, max_depth=60.0)
        uv, z = frame.camera.project(p_cam[m])
        u, v = np.rint(uv).astype(int).T
        return np.abs(frame.depth[v, u] - z) / z

    rel = relative_depth_error(frame.T_cam_lidar)
    assert rel.size > 1000
    assert np.median(rel) < 0.003  # measured 0.0020
    assert np.mean(rel < 0.02) > 0.95  # measured 0.979; the rest sit on depth edges or in noisy foliage
    off = relative_depth_error(make_T(axis_angle_to_matrix(np.deg2rad([0.0, 0.5, 0.0])), np.zeros(3))
                               @ frame.T_cam_lidar)
    assert np.median(off) > 2 * np.median(rel)  # a 0.5 deg error is plainly visible in this statistic


def test_same_seed_byte_identical(tmp_path, small_lidar, small_camera):
    kw = dict(sequences=2, frames_per_sequence=2, seed=7, lidar=small_lidar, camera=small_camera, progress=False)
    generate_dataset(tmp_path / "a", **kw)
    generate_dataset(tmp_path / "b", **kw)
    a, b = _digests(tmp_path / "a"), _digests(tmp_path / "b")
    assert len(a) == 2 * (6 + 1) + 1 and a == b  # per sequence: calib, times, 2 scans, 2 images, poses


@pytest.mark.slow
def test_workers_do_not_change_the_bytes(tmp_path, small_lidar, small_camera):
    kw = dict(sequences=2, frames_per_sequence=2, seed=7, lidar=small_lidar, camera=small_camera, progress=False)
    generate_dataset(tmp_path / "one", workers=1, **kw)
    generate_dataset(tmp_path / "two", workers=2, **kw)
    assert _digests(tmp_path / "one") == _digests(tmp_path / "two")


def test_different_seeds_different_scenes(tmp_path, small_lidar, small_camera):
    kw = dict(sequences=1, frames_per_sequence=2, lidar=small_lidar, camera=small_camera, progress=False)
    generate_dataset(tmp_path / "a", seed=1, **kw)
    generate_dataset(tmp_path / "b", seed=2, **kw)
    a, b = _digests(tmp_path / "a"), _digests(tmp_path / "b")
    for name in ("sequences/00/velodyne/000000.bin", "sequences/00/image_2/000000.png", "sequences/00/calib.txt",
                 "poses/00.txt"):
        assert a[name] != b[name], name
    s1, s2 = SequenceSim(1, 0, 1, small_lidar, small_camera), SequenceSim(2, 0, 1, small_lidar, small_camera)
    assert s1.scene.static.n_faces != s2.scene.static.n_faces  # different geometry, not just different noise
    assert sequence_seed(1, 0) != sequence_seed(1, 1)  # and sequences of one dataset differ too


def test_make_demo_frame(small_lidar, small_camera):
    points, intensity, image, camera, T_cam_lidar = make_demo_frame(seed=4, lidar=small_lidar, camera=small_camera)
    assert points.dtype == np.float32 and points.shape[1] == 3 and intensity.shape == (points.shape[0],)
    assert image.shape == (camera.height, camera.width, 3)
    assert T_cam_lidar.shape == (4, 4)
    in_view = camera.in_frustum(apply(T_cam_lidar, points))
    assert in_view.sum() > 500  # the camera looks where the LiDAR sees


@pytest.mark.parametrize("kwargs, message", [
    (dict(sequences=0), "--sequences"),
    (dict(sequences=101), "--sequences"),
    (dict(frames_per_sequence=0), "--frames-per-sequence"),
    (dict(frames_per_sequence=5001), "--frames-per-sequence"),
    (dict(workers=0), "--workers"),
    (dict(seed=-1), "--seed"),
    (dict(lidar="hdl32"), "lidar"),
    (dict(layout="desert"), "layout"),
])
def test_bad_arguments_raise_input_error(tmp_path, kwargs, message):
    from calib_app.errors import InputError

    with pytest.raises(InputError, match=message):
        generate_dataset(tmp_path / "ds", progress=False, **kwargs)
    assert not (tmp_path / "ds").exists()
