"""``calib-app calibrate --init`` on the inputs real rigs give (made here from the shared real frames): an image at 4K,
clouds cropped to the camera's view (no full rings; with and without a ring field), a 16-beam scan as a PCD with
ring and time fields, a 2 M point cloud (read and prepared), the raw distorted OpenCalib frame with its
binary_compressed PCD, a lens with OpenCV's 8-coefficient rational model. Each must run to a written calibration with
no traceback; accuracy is the benchmark's job."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
import yaml

from calib_app.cli import main
from calib_app.geometry.metrics import rre_geodesic_deg
from calib_app.geometry.se3 import T_from_xyz_rpy
from calib_app.io.calibration import read_calibration
from calib_app.io.clouds import Cloud, read_cloud, write_cloud
from calib_app.io.images import write_image
from calib_app.io.rig import load_view, read_rig
from calib_app.io.rings import rings_for


def _camera_info(path, camera, K=None, size=None):
    K = camera.K if K is None else K
    w, h = camera.size if size is None else size
    dist = np.r_[camera.dist, np.zeros(5)][:5]
    path.write_text(yaml.safe_dump({
        "image_width": int(w), "image_height": int(h),
        "camera_matrix": {"rows": 3, "cols": 3, "data": np.ravel(K).tolist()}, "distortion_model": "plumb_bob",
        "distortion_coefficients": {"rows": 1, "cols": 5, "data": [float(x) for x in dist]}}))
    return path


def _init(path, T):
    rng = np.random.default_rng(7)
    D = T_from_xyz_rpy(rng.uniform(-0.1, 0.1, 3), np.radians(rng.uniform(-2.0, 2.0, 3)))
    np.savetxt(path, D @ T)
    return path


def _calibrate(tmp_path, cloud, image, intrinsics, T_true, capsys) -> float:
    out = tmp_path / "calib.yaml"
    argv = ["calibrate", "--cloud", str(cloud), "--image", str(image), "--intrinsics", str(intrinsics),
            "--init", str(_init(tmp_path / "init.txt", T_true)), "--restarts", "0", "--out", str(out)]
    assert main(argv) == 0
    assert "Traceback" not in capsys.readouterr().err
    return float(rre_geodesic_deg(read_calibration(out).T_cam_lidar, T_true))


@pytest.fixture(scope="module")
def kitti_view(real_rigs):
    return load_view(read_rig(real_rigs / "kitti_raw_2011_09_26").frames[5], "image_02")


@pytest.fixture(scope="module")
def nuscenes_view(real_rigs):
    return load_view(read_rig(real_rigs / "nuscenes_scene-0523").frames[5], "CAM_FRONT")


def _in_view(lv, margin=0.0) -> np.ndarray:
    T = lv.view.T_cam_lidar
    uv, z = lv.view.camera.project(lv.cloud.points.astype(np.float64) @ T[:3, :3].T + T[:3, 3])
    return (z > 0) & lv.view.camera.in_image(uv, margin=margin)


@pytest.mark.slow
@pytest.mark.parametrize("ring_field", [False, True])
def test_a_cloud_cropped_to_the_cameras_view_calibrates(kitti_view, tmp_path, capsys, ring_field):
    keep = _in_view(kitti_view, margin=-50.0)  # ~17% of the scan: no ring is complete
    pts, inten = kitti_view.cloud.points[keep], kitti_view.cloud.intensity[keep]
    ring = rings_for(kitti_view.cloud.points, None)[keep] if ring_field else None
    cloud = write_cloud(tmp_path / ("crop.pcd" if ring_field else "crop.bin"), Cloud(pts, inten, ring=ring))
    image = write_image(tmp_path / "image.png", kitti_view.image)
    intr = _camera_info(tmp_path / "camera_info.yaml", kitti_view.view.camera)
    assert _calibrate(tmp_path, cloud, image, intr, kitti_view.view.T_cam_lidar, capsys) < 5.0


@pytest.mark.slow
def test_a_16_beam_pcd_with_ring_and_time_fields_calibrates(kitti_view, tmp_path, capsys):
    rings = rings_for(kitti_view.cloud.points, None)
    keep = rings % 4 == 0  # every 4th ring of the HDL-64: ~1.7 deg apart, a 16-beam scan
    t = np.linspace(0.0, 0.1, int(keep.sum()))
    cloud = write_cloud(tmp_path / "scan.pcd", Cloud(kitti_view.cloud.points[keep], kitti_view.cloud.intensity[keep],
                                                     ring=rings[keep] // 4, time=t))
    back = read_cloud(cloud)
    assert 16 <= len(np.unique(back.ring)) <= 17 and back.time is not None  # rings_for may count a 65th
    image = write_image(tmp_path / "image.png", kitti_view.image)
    intr = _camera_info(tmp_path / "camera_info.yaml", kitti_view.view.camera)
    assert _calibrate(tmp_path, cloud, image, intr, kitti_view.view.T_cam_lidar, capsys) < 5.0


@pytest.mark.slow
def test_a_4k_image_calibrates(nuscenes_view, tmp_path, capsys):
    cam = nuscenes_view.view.camera
    sx, sy = 3840 / cam.width, 2160 / cam.height
    K = cam.K.copy()
    K[0, 0], K[1, 1] = K[0, 0] * sx, K[1, 1] * sy
    K[0, 2], K[1, 2] = (K[0, 2] + 0.5) * sx - 0.5, (K[1, 2] + 0.5) * sy - 0.5
    image = write_image(tmp_path / "image.png", cv2.resize(nuscenes_view.image, (3840, 2160)))
    intr = _camera_info(tmp_path / "camera_info.yaml", cam, K, (3840, 2160))
    c = nuscenes_view.cloud
    cloud = write_cloud(tmp_path / "scan.pcd", Cloud(c.points, c.intensity, ring=c.ring))
    assert _calibrate(tmp_path, cloud, image, intr, nuscenes_view.view.T_cam_lidar, capsys) < 5.0


@pytest.mark.slow
def test_the_raw_distorted_opencalib_frame_calibrates(real_rigs, tmp_path, capsys):
    rig = read_rig(real_rigs / "opencalib_64beam")
    frame = next(f for f in rig.frames if f.name == "auto_ours_1")  # binary_compressed PCD with ring and time
    view = frame.views["center_camera"]
    assert view.camera.is_distorted
    assert _calibrate(tmp_path, frame.cloud_path, view.image_path, view.intrinsics_path, view.T_cam_lidar,
                      capsys) < 5.0


def _rational_lens_image(image, camera, dist):
    """The pinhole ``image`` as a lens with the rational model ``dist`` (8) and the same K would have taken it."""
    h, w = image.shape[:2]
    grid = np.stack(np.meshgrid(np.arange(w, dtype=np.float64), np.arange(h, dtype=np.float64)), -1).reshape(-1, 1, 2)
    criteria = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 40, 1e-9)
    und = cv2.undistortPoints(grid, camera.K, dist, R=None, P=camera.K, criteria=criteria)
    und = und.reshape(h, w, 2).astype(np.float32)
    return cv2.remap(image, und[..., 0], und[..., 1], cv2.INTER_LINEAR)


def test_a_rational_polynomial_lens_calibrates(kitti_view, tmp_path, capsys):
    """A camera_info with distortion_model rational_polynomial (k4..k6 non-zero): calibrate undistorts with it and
    the YAML keeps the model and its 8 coefficients."""
    cam = kitti_view.view.camera
    dist = np.array([0.12, 0.01, 0.0, 0.0, 0.0, 0.35, 0.02, 0.0])
    image = write_image(tmp_path / "image.png", _rational_lens_image(kitti_view.image, cam, dist))
    intr = tmp_path / "camera_info.yaml"
    intr.write_text(yaml.safe_dump({
        "image_width": cam.width, "image_height": cam.height, "distortion_model": "rational_polynomial",
        "camera_matrix": {"rows": 3, "cols": 3, "data": np.ravel(cam.K).tolist()},
        "distortion_coefficients": {"rows": 1, "cols": 8, "data": dist.tolist()}}))
    c = kitti_view.cloud
    cloud = write_cloud(tmp_path / "scan.pcd", Cloud(c.points, c.intensity))
    assert _calibrate(tmp_path, cloud, image, intr, kitti_view.view.T_cam_lidar, capsys) < 5.0
    written = read_calibration(tmp_path / "calib.yaml").camera
    assert written.distortion_model == "rational_polynomial" and np.allclose(written.dist, dist)


def test_a_2m_point_cloud_is_read_and_prepared(kitti_view, tmp_path):
    """Clouds up to 2 M points: read and prepared by the edge scorer without error (a full calibration of this
    one takes about two minutes on two cores; the benchmark times it)."""
    from calib_app.edges.scorer import EdgeScorer
    from calib_app.retrieval.frames import Frame

    c = kitti_view.cloud
    reps = 2_000_000 // len(c) + 1
    jitter = np.random.default_rng(0).normal(0, 0.01, (len(c), reps, 3)).astype(np.float32)
    big = (c.points[:, None, :] + jitter).reshape(-1, 3)  # each point's copies together: rings stay in scan order
    path = write_cloud(tmp_path / "big.bin", Cloud(big, np.repeat(c.intensity, reps)))
    back = read_cloud(path)
    assert len(back) >= 2_000_000
    frame = Frame(points=back.points, image=kitti_view.image, camera=kitti_view.view.camera,
                  intensity=back.intensity)
    prepared = EdgeScorer().prepare(frame)
    T = kitti_view.view.T_cam_lidar
    s = EdgeScorer().score(prepared, np.stack([T, T_from_xyz_rpy(np.zeros(3), np.radians([0, 3.0, 0])) @ T]))
    assert np.all(np.isfinite(s)) and s[0] > s[1]  # the truth still scores above a 3 deg turn
