"""project_cloud / draw_overlay, and the quantitative check on real KITTI frames: LiDAR points inside each labelled
3D box project inside its 2D box with the true calibration, and clearly less so after a 1 degree yaw error."""

from __future__ import annotations

import numpy as np
import pytest
from kitti_data import KITTI_FRAME_IDS, kitti_frame_paths, require_shared, write_raw_calib

from calib_app.cli import main
from calib_app.geometry.camera import PinholeCamera
from calib_app.geometry.se3 import apply, make_T, rot_y, rot_z
from calib_app.io.clouds import read_cloud
from calib_app.io.extrinsics import read_extrinsic
from calib_app.io.images import read_image
from calib_app.io.intrinsics import read_intrinsics
from calib_app.io.kitti import read_kitti_calib
from calib_app.overlay import draw_overlay, point_colors, project_cloud

K = np.array([[500.0, 0.0, 319.5], [0.0, 500.0, 239.5], [0.0, 0.0, 1.0]])
CAM = PinholeCamera(640, 480, K)
# LiDAR (x forward, y left, z up) -> camera (x right, y down, z forward), no offset.
T_CAM_LIDAR = make_T(np.array([[0.0, -1.0, 0.0], [0.0, 0.0, -1.0], [1.0, 0.0, 0.0]]), np.zeros(3))


# ------------------------------------------------------------------------------------------------- project_cloud
def test_project_cloud_keeps_visible_points_with_their_indices():
    pts = np.array([[10.0, 0.0, 0.0],  # straight ahead -> principal point
                    [-10.0, 0.0, 0.0],  # behind
                    [0.3, 0.0, 0.0],  # nearer than min_depth
                    [10.0, 50.0, 0.0],  # far left, outside the image
                    [20.0, 2.0, -1.0]])  # ahead, left, below
    uv, depth, index = project_cloud(pts, CAM, T_CAM_LIDAR)
    assert index.tolist() == [0, 4] and index.dtype == np.int64
    assert np.allclose(uv[0], [319.5, 239.5]) and np.allclose(depth, [10.0, 20.0])
    assert np.allclose(uv[1], [319.5 - 500 * 2 / 20, 239.5 + 500 * 1 / 20])
    assert project_cloud(pts, CAM, T_CAM_LIDAR, min_depth=0.2)[2].tolist() == [0, 2, 4]


def test_project_cloud_drops_distortion_fold_back():
    cam = PinholeCamera(640, 480, K, "plumb_bob", [-0.4, 0.05, 0.0, 0.0, 0.0])
    folded = np.array([[10.0, -20.0, 0.0]])  # 63 deg right of the axis: the polynomial folds it into the image
    assert cam.in_image(cam.project(apply(T_CAM_LIDAR, folded))[0]).all()
    assert project_cloud(folded, cam, T_CAM_LIDAR)[2].size == 0


def test_project_cloud_validates_shapes():
    with pytest.raises(ValueError, match=r"points must be \(N, 3\), got \(4,\)"):
        project_cloud(np.zeros(4), CAM, T_CAM_LIDAR)
    with pytest.raises(ValueError, match=r"T_cam_lidar must be \(4, 4\)"):
        project_cloud(np.zeros((1, 3)), CAM, np.eye(3))


# --------------------------------------------------------------------------------------------------- draw_overlay
def test_draw_overlay_draws_at_the_projection_and_leaves_input_alone():
    img = np.full((480, 640, 3), 128, np.uint8)
    out = draw_overlay(img, np.array([[20.0, 2.0, -1.0]]), CAM, T_CAM_LIDAR, radius=2)
    assert out.shape == img.shape and out.dtype == np.uint8
    assert (img == 128).all()  # a copy was drawn on
    changed = np.argwhere((out != 128).any(axis=2))  # (M, 2) rows, cols
    assert np.allclose(changed.mean(axis=0), [264.5, 269.5], atol=0.5)  # centred on (u, v) = (269.5, 264.5)
    assert changed.shape[0] < 40


def test_near_points_are_drawn_on_top_and_depth_colours_run_red_to_blue():
    img = np.zeros((480, 640, 3), np.uint8)
    near, far = [5.0, 0.0, 0.0], [50.0, 0.0, 0.0]  # both at the principal point
    for pts in ([near, far], [far, near]):
        out = draw_overlay(img, np.array(pts), CAM, T_CAM_LIDAR, radius=3)
        assert tuple(out[240, 320]) == tuple(point_colors(np.array([1.0]))[0])  # the near one (red end) is on top
    assert point_colors(np.array([1.0, 0.0])).tolist() == [[128, 0, 0], [0, 0, 128]]  # JET: near dark red, far blue


def test_intensity_colouring_and_alpha():
    img = np.zeros((480, 640, 3), np.uint8)
    pts = np.array([[10.0, 0.0, 0.0], [10.0, 3.0, 0.0]])
    inten = np.array([0.0, 1.0])
    out = draw_overlay(img, pts, CAM, T_CAM_LIDAR, color="intensity", intensity=inten, radius=1)
    lo, hi = point_colors(np.array([0.0, 1.0]))
    assert tuple(out[240, 320]) == tuple(lo) and tuple(out[240, 170]) == tuple(hi)
    half = draw_overlay(img, pts, CAM, T_CAM_LIDAR, color="intensity", intensity=inten, radius=1, alpha=0.5)
    assert np.allclose(half[240, 320].astype(int), np.asarray(lo) / 2, atol=1)


@pytest.mark.parametrize("kwargs,match", [
    (dict(color="height"), "color must be"),
    (dict(color="intensity"), "needs the intensity"),
    (dict(color="intensity", intensity=np.zeros(3)), r"intensity must be \(1,\)"),
    (dict(alpha=2.0), "alpha"),
])
def test_draw_overlay_validates(kwargs, match):
    with pytest.raises(ValueError, match=match):
        draw_overlay(np.zeros((480, 640, 3), np.uint8), np.array([[10.0, 0, 0]]), CAM, T_CAM_LIDAR, **kwargs)
    with pytest.raises(ValueError, match="image is 10x10 but the camera is 640x480"):
        draw_overlay(np.zeros((10, 10, 3), np.uint8), np.zeros((1, 3)), CAM, T_CAM_LIDAR)


# -------------------------------------------------------------------------------------------- real KITTI frames
def _labels(path) -> list[dict]:
    """label_2 rows except DontCare: 2D box (x1, y1, x2, y2) and 3D box h, w, l, bottom centre (rect cam 0), ry."""
    out = []
    for line in path.read_text().splitlines():
        f = line.split()
        if f and f[0] != "DontCare":
            out.append({"type": f[0], "bbox": np.array(f[4:8], float), "hwl": np.array(f[8:11], float),
                        "xyz": np.array(f[11:14], float), "ry": float(f[14])})
    return out


def _box_scores(frame_id: str, T_error: np.ndarray) -> list[tuple[float, float]]:
    """Per labelled object: (fraction of its 3D-box points projecting inside its 2D box, IoU of the points' 2D hull
    box with the 2D box), projecting with T_cam_lidar @ T_error."""
    fr = kitti_frame_paths(frame_id)
    calib = read_kitti_calib(fr.calib)
    cloud = read_cloud(fr.cloud)
    h, w = read_image(fr.image).shape[:2]
    cam = read_intrinsics(fr.calib, image_size=(w, h))
    p_rect = apply(calib.T_rect0_lidar, cloud.points)  # (N, 3) in the rectified camera-0 frame of the labels
    scores = []
    for lab in _labels(fr.label):
        hh, ww, ll = lab["hwl"]
        q = (p_rect - lab["xyz"]) @ rot_y(lab["ry"])  # box frame: R_y(ry)^T (p - c), rows
        inside = (np.abs(q[:, 0]) <= ll / 2) & (q[:, 1] <= 0) & (q[:, 1] >= -hh) & (np.abs(q[:, 2]) <= ww / 2)
        assert inside.sum() >= 5, f"{frame_id} {lab['type']}: too few LiDAR points in its 3D box"
        uv, _, _ = project_cloud(cloud.points[inside], cam, calib.T_cam_lidar @ T_error)
        x1, y1, x2, y2 = lab["bbox"]
        if len(uv) == 0:
            scores.append((0.0, 0.0))
            continue
        frac = float(((uv[:, 0] >= x1) & (uv[:, 0] <= x2) & (uv[:, 1] >= y1) & (uv[:, 1] <= y2)).mean())
        hull = np.r_[uv.min(axis=0), uv.max(axis=0)]
        iw = max(min(hull[2], x2) - max(hull[0], x1), 0.0)
        ih = max(min(hull[3], y2) - max(hull[1], y1), 0.0)
        union = (hull[2] - hull[0]) * (hull[3] - hull[1]) + (x2 - x1) * (y2 - y1) - iw * ih
        scores.append((frac, iw * ih / union))
    return scores


def _all_scores(T_error: np.ndarray) -> np.ndarray:
    return np.array([s for fid in KITTI_FRAME_IDS for s in _box_scores(fid, T_error)])  # (boxes, 2)


@pytest.fixture(scope="module")
def truth_scores(kitti_object):
    for fid in KITTI_FRAME_IDS:
        require_shared(kitti_frame_paths(fid).label, f"KITTI frame {fid}")
    return _all_scores(np.eye(4))


def test_box_points_project_inside_their_2d_boxes(truth_scores):
    # Measured: 6 boxes (pedestrian, truck, 2 cars, cyclist, misc), fraction >= 0.997 each, mean IoU 0.61.
    print(f"\ntrue T_cam_lidar: per-box fraction inside {np.round(truth_scores[:, 0], 3).tolist()}, "
          f"mean {truth_scores[:, 0].mean():.4f}, mean IoU {truth_scores[:, 1].mean():.3f}")
    assert len(truth_scores) == 6
    assert truth_scores[:, 0].min() >= 0.95


@pytest.mark.parametrize("yaw_deg", [1.0, -1.0])
def test_one_degree_yaw_error_moves_points_out_of_the_boxes(truth_scores, yaw_deg):
    """A 1 deg LiDAR yaw error (about LiDAR z) shifts far objects by ~12 px, more than many of their 2D boxes."""
    err = _all_scores(make_T(rot_z(np.radians(yaw_deg)), np.zeros(3)))
    print(f"\nyaw {yaw_deg:+.0f} deg: per-box fraction inside {np.round(err[:, 0], 3).tolist()}, "
          f"mean {err[:, 0].mean():.4f}, mean IoU {err[:, 1].mean():.3f}")
    # Measured (mean fraction, mean IoU over the 6 boxes): truth 0.9996 / 0.615; +1 deg 0.600 / 0.369;
    # -1 deg 0.721 / 0.360 (pytest tests/test_overlay.py -s -k yaw prints them)
    assert err[:, 0].mean() <= truth_scores[:, 0].mean() - 0.2
    assert err[:, 1].mean() <= 0.75 * truth_scores[:, 1].mean()
    assert err[:, 0].min() <= 0.5  # at least one object is mostly missed


def test_overlay_command_on_kitti_frame(kitti_frame, tmp_path, capsys):
    out = tmp_path / "overlay.png"
    rc = main(["overlay", "--cloud", str(kitti_frame.cloud), "--image", str(kitti_frame.image),
               "--intrinsics", str(kitti_frame.calib), "--extrinsic", str(kitti_frame.calib), "--out", str(out)])
    assert rc == 0
    assert "points in view" in capsys.readouterr().out
    drawn = read_image(out)
    image = read_image(kitti_frame.image)
    cam = read_intrinsics(kitti_frame.calib, image_size=(image.shape[1], image.shape[0]))
    cloud = read_cloud(kitti_frame.cloud)
    expected = draw_overlay(image, cloud.points, cam, read_extrinsic(kitti_frame.calib))
    assert np.array_equal(drawn, expected)  # the command draws exactly what the library draws
    uv, _, _ = project_cloud(cloud.points, cam, read_extrinsic(kitti_frame.calib))
    assert len(uv) > 10000
    # The labelled pedestrian (2D box 712..810 x 143..308) is covered by dots.
    box = (drawn[143:308, 712:811] != image[143:308, 712:811]).any(axis=2)
    assert box.mean() > 0.3


def test_overlay_command_with_kitti_raw_calib_files(kitti_frame, tmp_path, capsys):
    """A raw recording's two calib files (made from the frame's numbers) draw the same overlay as its object file."""
    h, w = read_image(kitti_frame.image).shape[:2]
    folder = write_raw_calib(tmp_path / "2011_09_26", kitti_frame.calib.read_text(), size=(w, h))
    args = ["overlay", "--cloud", str(kitti_frame.cloud), "--image", str(kitti_frame.image)]
    assert main(args + ["--intrinsics", str(folder / "calib_cam_to_cam.txt"), "--extrinsic",
                        str(folder / "calib_velo_to_cam.txt"), "--out", str(tmp_path / "raw.png")]) == 0
    assert main(args + ["--intrinsics", str(kitti_frame.calib), "--extrinsic", str(kitti_frame.calib),
                        "--out", str(tmp_path / "object.png")]) == 0
    assert np.array_equal(read_image(tmp_path / "raw.png"), read_image(tmp_path / "object.png"))
    (folder / "calib_cam_to_cam.txt").unlink()
    assert main(args + ["--intrinsics", str(kitti_frame.calib), "--extrinsic", str(folder / "calib_velo_to_cam.txt"),
                        "--out", str(tmp_path / "no.png")]) == 2
    assert "needs calib_cam_to_cam.txt beside it" in capsys.readouterr().err
    assert not (tmp_path / "no.png").exists()
