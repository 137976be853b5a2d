"""PinholeCamera: projection against OpenCV, masks, and resize/crop keeping K consistent with real cv2 images."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
import torch

from calib_app.geometry.camera import PinholeCamera

K = np.array([[600.0, 0.0, 330.0], [0.0, 580.0, 235.0], [0.0, 0.0, 1.0]])
PLUMB_BOB = np.array([-0.28, 0.09, 0.0012, -0.0008, -0.012])
EQUIDISTANT = np.array([-0.013, 0.021, -0.009, 0.0017])
RATIONAL = np.array([0.42, -0.05, 0.0009, -0.0006, 0.002, 0.78, 0.03, 0.006])  # a wide lens's 8 coefficients


def _points_in_view(rng: np.random.Generator, n: int = 500, half_fov: float = 0.6) -> np.ndarray:
    z = rng.uniform(0.5, 60.0, n)
    xy = rng.uniform(-half_fov, half_fov, (n, 2)) * z[:, None]
    return np.c_[xy, z]  # (N, 3)


def test_undistorted_projection_is_K_p_over_z(rng):
    cam = PinholeCamera(640, 480, K)
    p = _points_in_view(rng)
    uv, z = cam.project(p)
    expected = (p @ K.T)[:, :2] / p[:, 2:3]
    assert np.allclose(uv, expected) and np.allclose(z, p[:, 2])
    assert not cam.is_distorted and cam.size == (640, 480)


def test_zero_coefficients_project_and_mask_as_no_distortion(rng):
    p = np.r_[_points_in_view(rng), [[np.nan, 0.0, 5.0], [np.inf, 1.0, 5.0], [1.0, 1.0, -2.0]]]
    plain = PinholeCamera(640, 480, K)
    zeros = PinholeCamera(640, 480, K, distortion_model="plumb_bob", dist=np.zeros(5))
    assert not zeros.is_distorted
    (uv_a, z_a), (uv_b, z_b) = plain.project(p), zeros.project(p)
    assert np.array_equal(uv_a, uv_b, equal_nan=True) and np.array_equal(z_a, z_b)
    fov = zeros.in_fov(p)
    assert fov[:-3].all() and not fov[-3:].any()  # non-finite and behind: out
    assert np.array_equal(zeros.in_frustum(p), plain.in_frustum(p))
    uv, z, mask = zeros.project_in_frustum(p, min_depth=0.5)
    assert np.array_equal(uv, uv_b, equal_nan=True) and np.array_equal(mask, zeros.in_frustum(p, min_depth=0.5))


def test_plumb_bob_matches_cv2_projectPoints(rng):
    cam = PinholeCamera(640, 480, K, "plumb_bob", PLUMB_BOB)
    p = _points_in_view(rng)
    uv, _ = cam.project(p)
    ref, _ = cv2.projectPoints(p.reshape(-1, 1, 3), np.zeros(3), np.zeros(3), K, PLUMB_BOB)
    assert np.abs(uv - ref.reshape(-1, 2)).max() < 1e-6


def test_rational_polynomial_matches_cv2_projectPoints(rng):
    cam = PinholeCamera(640, 480, K, "rational_polynomial", RATIONAL)
    p = _points_in_view(rng, half_fov=0.9)
    uv, _ = cam.project(p)
    ref, _ = cv2.projectPoints(p.reshape(-1, 1, 3), np.zeros(3), np.zeros(3), K, RATIONAL)
    assert np.abs(uv - ref.reshape(-1, 2)).max() < 1e-6
    assert np.abs(uv - cam.undistorted().project(p)[0]).max() > 5  # the lens really bends the points
    assert cam.max_normalized_radius < np.inf


def test_rational_polynomial_undistorts_as_cv2(rng):
    """The image undistorted with the camera's own K: a point drawn where the lens puts it lands where the
    undistorted (pinhole) camera projects it."""
    from calib_app.io.images import undistorted_image

    cam = PinholeCamera(640, 480, K, "rational_polynomial", RATIONAL)
    p = np.array([[2.0, 1.2, 8.0]])
    u, v = cam.project(p)[0][0]
    img = np.zeros((480, 640, 3), np.uint8)
    cv2.circle(img, (int(round(u)), int(round(v))), 3, (255, 255, 255), -1)
    out, pinhole = undistorted_image(img, cam)
    assert pinhole.distortion_model == "none"
    ys, xs = np.nonzero(out[:, :, 0] > 100)
    assert np.hypot(xs.mean() - pinhole.project(p)[0][0, 0], ys.mean() - pinhole.project(p)[0][0, 1]) < 1.5


def test_rational_polynomial_five_coefficients_mean_k4_to_k6_zero():
    cam = PinholeCamera(640, 480, K, "rational_polynomial", PLUMB_BOB)
    assert cam.dist.shape == (8,) and not np.any(cam.dist[5:])


def test_equidistant_matches_cv2_fisheye_projectPoints(rng):
    cam = PinholeCamera(640, 480, K, "equidistant", EQUIDISTANT)
    p = _points_in_view(rng, half_fov=2.0)  # fisheye: up to ~63 deg off axis
    uv, _ = cam.project(p)
    ref, _ = cv2.fisheye.projectPoints(p.reshape(-1, 1, 3), np.zeros(3), np.zeros(3), K, EQUIDISTANT)
    assert np.abs(uv - ref.reshape(-1, 2)).max() < 1e-6


def test_plumb_bob_four_coefficients_mean_k3_zero(rng):
    cam4 = PinholeCamera(640, 480, K, "plumb_bob", PLUMB_BOB[:4])
    assert cam4.dist.shape == (5,) and cam4.dist[4] == 0
    p = _points_in_view(rng, 50)
    ref, _ = cv2.projectPoints(p.reshape(-1, 1, 3), np.zeros(3), np.zeros(3), K, PLUMB_BOB[:4])
    assert np.abs(cam4.project(p)[0] - ref.reshape(-1, 2)).max() < 1e-6


@pytest.mark.parametrize("model,dist", [("none", []), ("plumb_bob", PLUMB_BOB), ("rational_polynomial", RATIONAL),
                                        ("equidistant", EQUIDISTANT)])
def test_torch_projection_matches_numpy(rng, model, dist):
    cam = PinholeCamera(640, 480, K, model, dist)
    p = _points_in_view(rng, 100)
    uv_np, z_np = cam.project(p)
    uv_t, z_t = cam.project_torch(torch.as_tensor(p)[None].expand(2, -1, -1))  # (2, N, 3) batch
    assert uv_t.shape == (2, 100, 2)
    assert np.allclose(uv_t[1].numpy(), uv_np, atol=1e-8) and np.allclose(z_t[0].numpy(), z_np)


def test_masks_behind_outside_and_depth_limits():
    cam = PinholeCamera(640, 480, K)
    p = np.array([[0.0, 0.0, 10.0], [0.0, 0.0, -10.0], [100.0, 0.0, 10.0], [0.0, 0.0, 0.05], [0.0, 0.0, 200.0]])
    uv, z = cam.project(p)
    assert np.isnan(uv[1]).all()
    assert cam.in_frustum(p).tolist() == [True, False, False, False, True]
    assert cam.in_frustum(p, max_depth=100.0).tolist() == [True, False, False, False, False]
    edge = np.array([[-0.5, -0.5], [639.49, 479.49], [639.5, 0.0], [-0.51, 10.0]])
    assert cam.in_image(edge).tolist() == [True, True, False, False]


def test_distortion_fold_back_is_masked():
    """Strong barrel distortion turns round: a point 63 deg off axis lands in the image, but is not in view."""
    cam = PinholeCamera(640, 480, K, "plumb_bob", [-0.4, 0.05, 0.0, 0.0, 0.0])
    far_off = np.array([[2.0 * 10.0, 0.0, 10.0]])  # x/z = 2 (63 deg): far beyond the lens' field of view
    uv, _ = cam.project(far_off)
    assert cam.in_image(uv).all()  # the polynomial folds it back into the picture ...
    assert not cam.in_frustum(far_off).any()  # ... and in_frustum knows better
    centre = np.array([[0.5, 0.3, 5.0]])
    assert cam.in_frustum(centre).all()
    assert 1.0 < cam.max_normalized_radius < 1.1  # d/dr r(1 + k1 r^2 + k2 r^4) = 0 at r = 1.035
    assert PinholeCamera(640, 480, K).max_normalized_radius == np.inf


def test_in_fov_keeps_every_visible_point_of_a_mild_lens(rng):
    cam = PinholeCamera(640, 480, K, "plumb_bob", PLUMB_BOB)
    p = _points_in_view(rng, 2000, half_fov=1.0)
    uv, z = cam.project(p)
    # Every point OpenCV puts in the image must pass the FOV test unless it is a fold-back beyond the bound.
    visible = cam.in_image(uv) & (np.hypot(p[:, 0], p[:, 1]) / p[:, 2] < 0.9)
    assert cam.in_fov(p)[visible].all()


# ------------------------------------------------------------------------------------------------ resize and crop
def _blob_image(w: int, h: int, u: float, v: float, sigma: float = 3.0) -> np.ndarray:
    uu, vv = np.meshgrid(np.arange(w), np.arange(h))
    return np.exp(-((uu - u) ** 2 + (vv - v) ** 2) / (2 * sigma**2)).astype(np.float32)


def _centroid(img: np.ndarray) -> np.ndarray:
    vv, uu = np.mgrid[: img.shape[0], : img.shape[1]]
    return np.array([(uu * img).sum(), (vv * img).sum()]) / img.sum()


@pytest.mark.parametrize("factor,interp", [(0.5, cv2.INTER_AREA), (0.25, cv2.INTER_AREA), (2.0, cv2.INTER_LINEAR)])
def test_scaled_camera_matches_cv2_resize(rng, factor, interp):
    cam = PinholeCamera(640, 480, K, "plumb_bob", PLUMB_BOB)
    p = np.array([[0.4, -0.2, 3.0]])
    uv, _ = cam.project(p)
    img = _blob_image(640, 480, *uv[0])
    small = cv2.resize(img, None, fx=factor, fy=factor, interpolation=interp)
    cam_s = cam.scaled(factor)
    assert cam_s.size == (small.shape[1], small.shape[0])
    uv_s, _ = cam_s.project(p)
    assert np.allclose(uv_s, (uv + 0.5) * factor - 0.5, atol=1e-9)  # projecting after = resizing the projection
    assert np.abs(_centroid(small) - uv_s[0]).max() < 0.05  # and it is where cv2 put the blob


def test_resized_to_exact_size_and_anisotropic(rng):
    cam = PinholeCamera(640, 480, K)
    cam_r = cam.resized(320, 120)
    p = _points_in_view(rng, 20)
    uv, _ = cam.project(p)
    uv_r, _ = cam_r.project(p)
    assert cam_r.size == (320, 120)
    assert np.allclose(uv_r, (uv + 0.5) * [0.5, 0.25] - 0.5)


def test_cropped_camera_matches_array_crop():
    cam = PinholeCamera(640, 480, K, "equidistant", EQUIDISTANT)
    p = np.array([[-0.3, 0.25, 2.0]])
    uv, _ = cam.project(p)
    img = _blob_image(640, 480, *uv[0])
    x0, y0, w, h = 100, 50, 300, 320
    crop = img[y0:y0 + h, x0:x0 + w]
    cam_c = cam.cropped(x0, y0, w, h)
    uv_c, _ = cam_c.project(p)
    assert cam_c.size == (w, h)
    assert np.allclose(uv_c, uv - [x0, y0])
    assert np.abs(_centroid(crop) - uv_c[0]).max() < 1e-3


def test_undistorted_keeps_K_and_drops_distortion():
    cam = PinholeCamera(640, 480, K, "plumb_bob", PLUMB_BOB)
    und = cam.undistorted()
    assert und.distortion_model == "none" and np.array_equal(und.K, cam.K) and und.size == cam.size


@pytest.mark.parametrize("kwargs,match", [
    (dict(K=np.diag([0.0, 500.0, 1.0])), "fx and fy"),
    (dict(K=np.diag([500.0, -1.0, 1.0])), "fx and fy"),
    (dict(K=np.eye(2)), r"\(3, 3\)"),
    (dict(K=K, distortion_model="division", dist=np.zeros(1)), "unknown distortion model"),
    (dict(K=K, distortion_model="plumb_bob", dist=RATIONAL), "needs 5"),
    (dict(K=K, distortion_model="equidistant", dist=np.ones(5)), "needs 4"),
    (dict(K=K, width=0), "image size"),
])
def test_invalid_cameras_are_rejected(kwargs, match):
    args = dict(width=640, height=480, K=K)
    args.update(kwargs)
    with pytest.raises(ValueError, match=match):
        PinholeCamera(**args)
