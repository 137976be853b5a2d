"""Pictures and scene geometry of the app (numpy / cv2 only)."""

from __future__ import annotations

import numpy as np
import pytest

from calib_app.app import render
from calib_app.geometry.camera import PinholeCamera
from calib_app.geometry.se3 import T_from_xyz_rpy, invert, quat_to_matrix
from calib_app.retrieval.sampling import sample_candidates
from calib_app.retrieval.schedule import load_schedule


@pytest.fixture
def T_cam_lidar() -> np.ndarray:
    return T_from_xyz_rpy(np.array([0.06, -0.08, -0.27]), np.radians([-90.5, 0.3, -89.0]))


def test_cloud_colours_and_subsampling(rng) -> None:
    pts = rng.normal(size=(5000, 3)).astype(np.float32) * 10
    inten = rng.uniform(0, 1, 5000).astype(np.float32)
    for mode in render.CLOUD_COLOURINGS:
        c = render.cloud_colors(pts, inten, mode)
        assert c.shape == (5000, 3) and c.dtype == np.uint8 and len(np.unique(c, axis=0)) > 50
    assert np.all(render.cloud_colors(pts, None, "intensity") == render.cloud_colors(pts[:1], None, "intensity"))
    with pytest.raises(ValueError):
        render.cloud_colors(pts, inten, "rainbow")
    idx = render.subsample_for_display(250_000)
    assert len(idx) == render.MAX_DISPLAY_POINTS and np.all(np.diff(idx) > 0)
    assert np.array_equal(idx, render.subsample_for_display(250_000))
    assert np.array_equal(render.subsample_for_display(10), np.arange(10))


def test_frustum_pose_is_the_camera_in_the_lidar_frame(T_cam_lidar) -> None:
    wxyz, pos = render.camera_pose_in_lidar(T_cam_lidar)
    R = quat_to_matrix(np.array([wxyz[1], wxyz[2], wxyz[3], wxyz[0]]))
    np.testing.assert_allclose(R, invert(T_cam_lidar)[:3, :3], atol=1e-12)
    np.testing.assert_allclose(pos, invert(T_cam_lidar)[:3, 3], atol=1e-12)
    cam = PinholeCamera(1000, 500, np.array([[500.0, 0, 499.5], [0, 500.0, 249.5], [0, 0, 1]]))
    fov, aspect = render.frustum_fov_aspect(cam)
    assert fov == pytest.approx(2 * np.arctan(0.5)) and aspect == 2.0


def test_candidates_and_sampling_region(T_cam_lidar) -> None:
    grid = sample_candidates(T_cam_lidar, load_schedule("paper").levels[0])
    pos = render.candidate_positions(grid.T)
    np.testing.assert_allclose(pos, invert(grid.T)[:, :3, 3], atol=1e-9)
    np.testing.assert_allclose(render.candidate_axes(grid.T), invert(grid.T)[:, :3, 2], atol=1e-12)
    seg = render.sampling_region_segments(grid.T_center, grid.T)
    assert seg.shape[1:] == (2, 3) and seg.dtype == np.float32
    box = seg[:12].reshape(-1, 3)
    box_c = box @ T_cam_lidar[:3, :3].T + T_cam_lidar[:3, 3]      # box corners in the centre camera frame
    pos_c = pos @ T_cam_lidar[:3, :3].T + T_cam_lidar[:3, 3]
    assert np.all(pos_c.min(0) >= box_c.min(0) - 1e-4) and np.all(pos_c.max(0) <= box_c.max(0) + 1e-4)
    # the paper grid spans +-10 m in camera x and z (at the extreme angles the centres move further)
    assert np.ptp(box_c[:, 0]) >= 20 - 1e-6 and np.ptp(box_c[:, 2]) >= 20 - 1e-6
    assert seg.shape[0] == 12 + 9  # 9 distinct yaw angles in the fan


def test_heatmap_marks_the_chosen_cell_and_greys_nan() -> None:
    v = np.arange(81, dtype=float).reshape(9, 9)
    v[0, 0] = np.nan
    img = render.draw_heatmap(v, (4, 6), title="t", row_label="tx (m)", col_label="tz (m)",
                              row_ticks=(-1, 1), col_ticks=(-1, 1), cell_px=20)
    assert img.dtype == np.uint8 and img.ndim == 3
    top, left = 40, 52
    cell = img[top + 4 * 20:top + 5 * 20, left + 6 * 20:left + 7 * 20]
    assert (cell == 255).all(axis=2).sum() > 20                        # white outline on the chosen cell
    assert np.all(img[top + 8, left + 8] == (60, 60, 60))              # the NaN cell
    other = render.draw_heatmap(v, (2, 2), cell_px=20)
    assert not np.array_equal(img[top:, left:left + 180], other[top:, left:left + 180])
    curve = render.draw_score_curve(np.linspace(-160, 160, 9), np.sin(np.arange(9.0)), 3, title="s")
    assert curve.shape == (170, 300, 3)
    with pytest.raises(ValueError):
        render.draw_heatmap(np.zeros(5))


def test_edge_view_draws_both_edge_sets(T_cam_lidar) -> None:
    cam = PinholeCamera(64, 48, np.array([[50.0, 0, 31.5], [0, 50.0, 23.5], [0, 0, 1]]))
    img = np.full((48, 64, 3), 120, np.uint8)
    edges = np.zeros((48, 64), bool)
    edges[10, :] = True
    p_cam = np.array([[0.0, 0.0, 10.0]])
    p_lidar = (invert(T_cam_lidar)[:3, :3] @ p_cam.T).T + invert(T_cam_lidar)[:3, 3]
    out = render.edge_view(edges, img, p_lidar, cam, T_cam_lidar, radius=0)
    assert tuple(out[10, 5]) == (0, 230, 255) and tuple(out[24, 32]) == (255, 40, 200)
    assert tuple(out[40, 5]) == (42, 42, 42)  # the rest is darkened


def test_overlay_dots_matches_the_foundation_overlay(rng) -> None:
    from calib_app.overlay import draw_overlay, project_cloud

    cam = PinholeCamera(320, 200, np.array([[250.0, 0, 159.5], [0, 250.0, 99.5], [0, 0, 1]]))
    T = np.eye(4)
    p = np.c_[rng.uniform(-6, 6, 40), rng.uniform(-3, 3, 40), rng.uniform(4, 30, 40)]
    inten = rng.uniform(0, 1, 40)
    img = np.full((200, 320, 3), 100, np.uint8)
    for colour in ("depth", "intensity"):
        ours = render.overlay_dots(img, p, cam, T, color=colour, intensity=inten, radius=2)
        ref = draw_overlay(img, p, cam, T, color=colour, intensity=inten, radius=2)
        uv, z, idx = project_cloud(p, cam, T)
        order = np.argsort(z)
        seen = set()
        for k in order:  # the nearest point owns its centre pixel in both
            u, v = (int(x) for x in np.round(uv[k]))
            if any(abs(u - a) <= 4 and abs(v - b) <= 4 for a, b in seen):
                continue
            seen.add((u, v))
            assert np.abs(ours[v, u].astype(int) - ref[v, u]).max() <= 12, (colour, k)
        assert len(seen) > 20
    half = render.overlay_dots(img, p, cam, T, radius=2, alpha=0.5)
    full = render.overlay_dots(img, p, cam, T, radius=2, alpha=1.0)
    drawn = np.any(full != img, axis=2)
    np.testing.assert_allclose(half[drawn].astype(float), (full[drawn].astype(float) + 100) / 2, atol=1)
    assert np.array_equal(half[~drawn], img[~drawn])


def test_overlay_dots_in_a_window_is_that_part_of_the_whole_overlay(rng) -> None:
    """What the zoomed Overlay view draws (only the part it shows) is exactly that part of the full-size overlay,
    dots cut by the window's edge included."""
    cam = PinholeCamera(400, 240, np.array([[300.0, 0, 199.5], [0, 300.0, 119.5], [0, 0, 1]]))
    p = np.c_[rng.uniform(-8, 8, 3000), rng.uniform(-5, 5, 3000), rng.uniform(3, 40, 3000)]
    img = rng.integers(0, 255, (240, 400, 3)).astype(np.uint8)
    full = render.overlay_dots(img, p, cam, np.eye(4), radius=3, alpha=0.7)
    for box in ((0, 0, 400, 240), (37, 11, 190, 120), (399, 239, 400, 240)):
        a, b, c, d = box
        np.testing.assert_array_equal(render.overlay_dots(img, p, cam, np.eye(4), radius=3, alpha=0.7, window=box),
                                      full[b:d, a:c])
    for zoom, cx, cy in ((1, 0.5, 0.5), (3, 0.2, 0.9), (16, 0.7, 0.3)):
        zw = render.zoom_geometry(400, 240, 900, 500, zoom, cx, cy)
        a, b, c, d = zw.box
        view, vmap = render.zoom_window(full, 900, 500, zoom, cx, cy)
        np.testing.assert_array_equal(render.zoom_compose(full[b:d, a:c], zw), view)
        assert vmap == zw.view_map and (zoom == 1 or (c - a) * (d - b) < 400 * 240 / 4)
    with pytest.raises(ValueError, match="window"):
        render.overlay_dots(img, p, cam, np.eye(4), window=(0, 0, 401, 240))
