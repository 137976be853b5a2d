"""Point-to-line LM after the grid, and the whole edge method from a perturbed start."""

import numpy as np

from calib_app.edges.refine import RefineConfig, edge_match_maps, refine_point_to_line, retrieve_and_refine
from calib_app.edges.scorer import edge_alignment
from calib_app.geometry.metrics import rre_geodesic_deg, rte_m
from calib_app.retrieval.sampling import offsets_to_T


def perturbed(T_gt, rot_deg, trans_m, seed=0):
    rng = np.random.default_rng(seed)
    d = rng.choice([-1.0, 1.0], 6) * np.array([np.radians(rot_deg)] * 3 + [trans_m] * 3)
    return offsets_to_T(d[None])[0] @ T_gt


def test_lm_reduces_a_small_error(toy):
    _, T_gt, scorer, prepared = toy
    T0 = perturbed(T_gt, 0.4, 0.04)  # about 0.7 deg and 7 cm
    res = refine_point_to_line(scorer, prepared, T0)
    assert res.guard["kept"]
    assert rre_geodesic_deg(res.T_cam_lidar, T_gt) < 0.4 * rre_geodesic_deg(T0, T_gt)
    assert rte_m(res.T_cam_lidar, T_gt) < 0.6 * rte_m(T0, T_gt)  # the toy's few horizontal outlines: ~3 cm floor
    assert res.rounds and all(r["matches"] >= 12 for r in res.rounds)


def test_lm_stays_inside_its_box(toy):
    _, T_gt, scorer, prepared = toy
    T0 = perturbed(T_gt, 0.4, 0.04)
    res = refine_point_to_line(scorer, prepared, T0, RefineConfig(max_rot_deg=0.05, max_trans_m=0.01))
    assert rre_geodesic_deg(res.T_refined, T0) <= np.sqrt(3) * 0.05 + 1e-6
    assert rte_m(res.T_refined, T0) <= np.sqrt(3) * 0.01 + 0.003  # + the lever arm of the rotation


def test_guard_never_ends_below_the_start(toy):
    _, T_gt, scorer, prepared = toy
    for seed in range(3):
        T0 = perturbed(T_gt, 0.3, 0.03, seed)
        res = refine_point_to_line(scorer, prepared, T0)
        state = scorer.anchored(prepared, T0)
        s = edge_alignment(state.camera, state.distance, *scorer.anchor_arrays(state),
                           np.stack([res.T_cam_lidar, T0]), RefineConfig().guard_sigma_px)
        assert s[0] >= s[1] - 1e-9
        assert res.guard["kept"] == (not np.array_equal(res.T_cam_lidar, T0) or res.guard["refined_score"] ==
                                     res.guard["start_score"])


def test_match_maps_point_at_edges(toy):
    _, _, _, prepared = toy
    maps = edge_match_maps(prepared)
    H, W = prepared.distance.shape[1:]
    assert maps.nearest.shape == (2, H, W, 2) and maps.normal.shape == (2, H, W, 2)
    ys, xs = np.nonzero(prepared.distance[0] == 0)
    # on an edge pixel the nearest edge is itself (up to the sub-pixel shift) and the normal is a unit vector
    np.testing.assert_allclose(maps.nearest[0, ys, xs], np.stack([xs, ys], 1), atol=0.75)
    np.testing.assert_allclose(np.linalg.norm(maps.normal[0, ys, xs], axis=1), 1.0, atol=1e-3)


def test_edge_method_from_a_kitti_sized_perturbation(toy):
    _, T_gt, scorer, prepared = toy
    T0 = perturbed(T_gt, 1.5, 0.08, seed=3)  # 2.6 deg, 14 cm
    out = retrieve_and_refine(scorer, None, T0, prepared=prepared)
    assert rre_geodesic_deg(out.T_cam_lidar, T_gt) < 0.4
    assert rte_m(out.T_cam_lidar, T_gt) < 0.04
    assert out.refine is not None and len(out.trace.iterations) == 3
    skip = retrieve_and_refine(scorer, None, T0, prepared=prepared, refine=RefineConfig(gates_px=()))
    assert skip.refine is None and np.array_equal(skip.T_cam_lidar, skip.trace.T_final)


def test_sample_bilinear_takes_more_positions_than_cv2_remap_width():
    """An HD camera has more than 32767 edge pixels: the sub-pixel lookup must not hit cv2.remap's map limit."""
    from calib_app.edges.refine import sample_bilinear

    H, W = 1200, 1920
    yy, xx = np.mgrid[0:H, 0:W].astype(np.float32)
    image = 2.0 * xx + 3.0 * yy  # bilinear interpolation reproduces a linear ramp exactly
    rng = np.random.default_rng(0)
    k = 70001
    x = rng.uniform(0, W - 1, k).astype(np.float32)
    y = rng.uniform(0, H - 1, k).astype(np.float32)
    out = sample_bilinear(image, x, y)
    assert out.shape == (k,)
    np.testing.assert_allclose(out, 2.0 * x + 3.0 * y, rtol=0, atol=0.05)
    assert sample_bilinear(image, x[:0], y[:0]).shape == (0,)


def test_edge_match_maps_on_a_1920x1200_image_with_many_edge_pixels():
    """The whole lookup runs on an HD image whose edge set exceeds 32767 pixels (it used to raise in cv2.remap)."""
    import cv2

    from calib_app.edges.refine import edge_match_maps
    from calib_app.edges.scorer import EdgeScorer
    from calib_app.geometry.camera import PinholeCamera
    from calib_app.retrieval.frames import Frame

    H, W = 1200, 1920
    rng = np.random.default_rng(1)
    img = (rng.random((H // 8, W // 8)) > 0.5).astype(np.uint8) * 255
    img = cv2.resize(img, (W, H), interpolation=cv2.INTER_NEAREST)
    image = np.repeat(img[..., None], 3, axis=2)
    pts = rng.uniform([-20, -20, -2], [20, 20, 2], (5000, 3)).astype(np.float32)
    cam = PinholeCamera(width=W, height=H, K=np.array([[1000.0, 0, W / 2], [0, 1000.0, H / 2], [0, 0, 1]]))
    frame = Frame(image=image, points=pts, camera=cam, intensity=np.ones(len(pts), np.float32))
    prepared = EdgeScorer().prepare(frame)
    assert int((prepared.distance == 0).sum()) > 32767
    maps = edge_match_maps(prepared)
    assert maps.nearest.shape[1:] == (H, W, 2)
    assert np.isfinite(maps.nearest).all()
