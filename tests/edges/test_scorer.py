"""The edge scorer: peaks at the truth, fixed anchor denominator, out-of-view points ignored, engine interface."""

from types import SimpleNamespace

import cv2
import numpy as np
import pytest

from calib_app.edges.lidar_edges import LidarEdges
from calib_app.edges.scorer import EdgeScorer, EdgeScorerConfig, edge_alignment, fine_schedule
from calib_app.geometry.metrics import rre_geodesic_deg
from calib_app.retrieval.frames import Frame
from calib_app.retrieval.sampling import offsets_to_T
from calib_app.retrieval.scorers import SearchLevel, build_scorer
from calib_app.retrieval.solver import retrieve


def axis_sweep(T_gt, axis, span, n=11):
    d = np.zeros((n, 6))
    d[:, axis] = np.linspace(-span, span, n)
    return offsets_to_T(d) @ T_gt


@pytest.mark.parametrize("axis", range(6))
def test_score_is_maximal_near_the_truth(toy, axis):
    _, T_gt, scorer, prepared = toy
    state = scorer.with_sigma(scorer.anchored(prepared, T_gt), 2.0)
    span = np.radians(1.0) if axis < 3 else 0.10
    s = scorer.score(state, axis_sweep(T_gt, axis, span))  # steps of 0.2 deg / 2 cm
    assert abs(int(np.argmax(s)) - 5) <= 1
    assert s[5] > max(s[0], s[-1]) + 0.05  # a clear peak, not a plateau


def test_points_out_of_view_do_not_change_the_score(toy):
    frame, T_gt, scorer, prepared = toy
    cands = axis_sweep(T_gt, 1, np.radians(1.0), 5)
    base = scorer.score(scorer.anchored(prepared, T_gt), cands)
    # the same scan plus a second sweep behind the sensor (outlines included) that the camera never sees
    behind = frame.points * np.array([-1.0, 1.0, 1.0], np.float32)
    more = Frame(points=np.concatenate([frame.points, behind]), image=frame.image, camera=frame.camera,
                 intensity=np.concatenate([frame.intensity, frame.intensity]))
    prep2 = scorer.prepare(more)
    assert len(prep2.edges) > len(prepared.edges)
    state2 = scorer.anchored(prep2, T_gt)
    assert state2.n_anchor == scorer.anchored(prepared, T_gt).n_anchor
    np.testing.assert_allclose(scorer.score(state2, cands), base, atol=1e-6)


def test_denominator_is_the_fixed_anchor_set(toy):
    _, T_gt, scorer, prepared = toy
    state = scorer.anchored(prepared, T_gt)
    pts, w, maps, slack = scorer.anchor_arrays(state)
    zero = np.zeros_like(state.distance)  # an edge everywhere: every point in view scores 1
    cam = state.camera
    # turn the camera 20 deg: part of the anchor set leaves the image and scores 0, the denominator stays
    T_turn = offsets_to_T(np.array([[0.0, np.radians(20.0), 0, 0, 0, 0]]))[0] @ T_gt
    s = edge_alignment(cam, zero, pts, w, maps, slack, np.stack([T_gt, T_turn]), 2.0)
    uv, z = cam.project((T_turn[:3, :3] @ pts.T).T + T_turn[:3, 3])
    inside = cam.in_image(uv) & (uv[:, 0] <= cam.width - 1) & (uv[:, 1] <= cam.height - 1) & (z > 0.1)
    assert 0.05 < inside.mean() < 0.95
    assert s[0] == pytest.approx(1.0)
    assert s[1] == pytest.approx(w[inside].sum() / w.sum(), abs=1e-5)
    # all points out of view: 0, not a division by the number of visible points
    T_back = offsets_to_T(np.array([[0.0, np.pi, 0, 0, 0, 0]]))[0] @ T_gt
    assert edge_alignment(cam, zero, pts, w, maps, slack, T_back[None], 2.0)[0] == 0.0


def test_anchor_set_is_visible_one_per_pixel(toy):
    _, T_gt, scorer, prepared = toy
    state = scorer.anchored(prepared, T_gt)
    pts = state.edges.points[state.anchor]
    uv, z = state.camera.project((T_gt[:3, :3] @ pts.T).T + T_gt[:3, 3])
    assert np.all(z > 0) and np.all(state.camera.in_image(uv, margin=1.0))
    pix = np.rint(uv[:, 1]) * state.camera.width + np.rint(uv[:, 0])
    assert len(np.unique(pix)) == len(pix)
    assert 0 < state.n_anchor < len(prepared.edges)


def test_level_reanchors_at_the_grid_centre_and_ties_sigma_to_the_step(toy):
    _, T_gt, scorer, prepared = toy
    T0 = offsets_to_T(np.array([[0.01, -0.01, 0.005, 0.03, 0.0, 0.0]]))[0] @ T_gt
    cands = np.stack([axis_sweep(T0, 0, 0.01, 3)[0], T0, axis_sweep(T0, 0, 0.01, 3)[2]])  # centre in the middle
    coarse = SearchLevel(0, 2, (2.0, 2.0, 2.0), (1.0, 1.0, 1.0), (0.0,) * 3, (0.0,) * 3)
    fine = SearchLevel(1, 2, (0.2, 0.2, 0.2), (0.1, 0.1, 0.1), (0.0,) * 3, (0.0,) * 3)
    s_coarse = scorer.score(prepared, cands, level=coarse)
    s_fine = scorer.score(prepared, cands, level=fine)
    ref = scorer.at_scale(prepared, T0, np.radians(1.0), 0.0)
    assert ref.sigma_px == pytest.approx(360.0 * np.radians(1.0))  # one 1-deg step at f = 360 px
    np.testing.assert_allclose(s_coarse, scorer.score(ref, cands))
    assert np.all(s_fine <= s_coarse + 1e-9)  # a sharper potential never scores higher


def test_level_t_center_sets_the_anchor_whatever_the_candidate_order(toy):
    _, T_gt, scorer, prepared = toy
    T0 = offsets_to_T(np.array([[0.02, -0.01, 0.005, 0.05, 0.0, 0.0]]))[0] @ T_gt
    cands = np.stack([T0, T_gt])  # the centre first: T_cand[M // 2] would be T_gt
    step = ((0.0,) * 3, (0.1, 0.1, 0.1), (0.0,) * 3, (0.0,) * 3)
    at_T0 = scorer.score(prepared, cands, level=SearchLevel(0, 1, *step, T_center=T0))
    ref = scorer.at_scale(prepared, T0, np.radians(0.1), 0.0)
    np.testing.assert_allclose(at_T0, scorer.score(ref, cands))
    unknown = scorer.score(prepared, cands, level=SearchLevel(0, 1, *step))  # falls back to T_cand[M // 2]
    np.testing.assert_allclose(unknown, scorer.score(scorer.at_scale(prepared, T_gt, np.radians(0.1), 0.0), cands))
    assert not np.allclose(at_T0, unknown)


def test_retrieve_with_the_edge_schedule_recovers_rotation(toy):
    _, T_gt, scorer, prepared = toy
    T0 = offsets_to_T(np.array([[np.radians(1.5), np.radians(-1.2), np.radians(0.8), 0, 0, 0]]))[0] @ T_gt
    trace = retrieve(scorer, None, T0, fine_schedule(), prepared=prepared)
    assert rre_geodesic_deg(trace.T_final, T_gt) < 0.25
    assert trace.guard["final_score"] >= trace.guard["init_score"]


def test_frame_ring_field_replaces_the_scan_order(toy):
    """A frame whose cloud is in firing order but carries its ring ids scores as the ring-by-ring frame does."""
    from calib_app.io.rings import rings_from_scan_order

    frame, T_gt, scorer, prepared = toy
    rings = rings_from_scan_order(frame.points)
    az = np.arctan2(frame.points[:, 1], frame.points[:, 0])
    order = np.lexsort((rings, np.round(np.degrees(az) / 0.2)))
    shuffled = Frame(points=frame.points[order], image=frame.image, camera=frame.camera,
                     intensity=frame.intensity[order], ring=rings[order])
    other = scorer.prepare(shuffled)
    assert len(other.edges) == len(prepared.edges)
    T = np.stack([offsets_to_T(np.array([[0.5 * k, 0, 0, 0, 0.02 * k, 0]]))[0] @ T_gt for k in range(-3, 4)])
    s_ref = scorer.score(scorer.anchored(prepared, T_gt), T)
    s_got = scorer.score(scorer.anchored(other, T_gt), T)
    np.testing.assert_allclose(s_got, s_ref, atol=1e-5)
    with pytest.raises(ValueError, match="ring must be"):
        Frame(points=frame.points, image=frame.image, camera=frame.camera, ring=rings[:-1])


def test_registered_and_configurable():
    s = build_scorer("edge", sigma_min_px=3.0)
    assert isinstance(s, EdgeScorer) and s.config.sigma_min_px == 3.0
    cfg = EdgeScorerConfig()
    assert EdgeScorerConfig.from_yaml(cfg.to_yaml()) == cfg


def test_bad_input(toy):
    frame, T_gt, scorer, prepared = toy
    with pytest.raises(ValueError, match=r"\(M, 4, 4\)"):
        scorer.score(prepared, np.eye(3))
    with pytest.raises(ValueError, match="camera"):
        scorer.prepare(SimpleNamespace(points=frame.points, image=frame.image[:-1], camera=frame.camera))
    with pytest.raises(ValueError, match="sigma"):
        edge_alignment(frame.camera, prepared.distance, np.zeros((1, 3)), np.ones(1), None, None, T_gt[None], 0.0)
    empty = LidarEdges(*(np.zeros((0, 3), np.float32),) + tuple(np.zeros(0) for _ in range(5)))
    assert len(empty) == 0


def distorted_toy(frame: Frame, k1: float) -> Frame:
    """The toy frame as a camera with radial distortion k1 (< 0 barrel, > 0 pincushion) sees it."""
    from calib_app.geometry.camera import PinholeCamera

    cam = frame.camera
    dist = np.array([k1, 0.0, 0.0, 0.0, 0.0])
    distorted = PinholeCamera(cam.width, cam.height, cam.K, "plumb_bob", dist)
    u, v = np.meshgrid(np.arange(cam.width, dtype=np.float32), np.arange(cam.height, dtype=np.float32))
    pts = np.stack([u.ravel(), v.ravel()], axis=1)[:, None]  # each distorted pixel -> where the pinhole saw it
    und = cv2.undistortPoints(pts, cam.K, dist, P=cam.K).reshape(cam.height, cam.width, 2)
    image = cv2.remap(frame.image, und[..., 0], und[..., 1], cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
    return Frame(points=frame.points, image=image, camera=distorted, intensity=frame.intensity)


@pytest.mark.parametrize("k1", [-0.25, 0.25], ids=["barrel", "pincushion"])
def test_a_distorted_camera_is_scored_on_its_undistorted_image(toy, k1):
    from calib_app.edges.image_edges import detect_image_edges
    from calib_app.io.images import undistorted_image

    frame, T_gt, _, _ = toy
    bent = distorted_toy(frame, k1)
    scorer = EdgeScorer()
    prepared = scorer.prepare(bent)
    assert not prepared.camera.is_distorted and np.array_equal(prepared.camera.K, bent.camera.K)
    state = scorer.with_sigma(scorer.anchored(prepared, T_gt), 2.0)
    for axis in (1, 3):
        s = scorer.score(state, axis_sweep(T_gt, axis, np.radians(1.0) if axis < 3 else 0.10))
        assert abs(int(np.argmax(s)) - 5) <= 1 and s[5] > max(s[0], s[-1]) + 0.05
    # the same peak as scoring the distorted camera directly, the slow way
    direct = EdgeScorer(EdgeScorerConfig(undistort=False))
    d_prepared = direct.prepare(bent)
    assert d_prepared.camera.is_distorted
    s_direct = direct.score(direct.with_sigma(direct.anchored(d_prepared, T_gt), 2.0),
                            axis_sweep(T_gt, 1, np.radians(1.0)))
    assert abs(int(np.argmax(s_direct)) - 5) <= 1
    if k1 > 0:  # pincushion: the undistorted image's corners lie outside the image; their border is no edge
        filled, _ = undistorted_image(np.full(bent.image.shape[:2], 255, np.uint8), bent.camera)
        empty = filled < 255
        assert empty[0, 0] and empty.mean() > 0.01
        unmasked = detect_image_edges(undistorted_image(bent.image, bent.camera)[0])
        near_empty = dilated(empty, 3)
        assert unmasked[near_empty].sum() > 20 and not prepared.image_edges[near_empty].any()


def dilated(mask: np.ndarray, px: int) -> np.ndarray:
    return cv2.dilate(mask.astype(np.uint8), np.ones((2 * px + 1, 2 * px + 1), np.uint8)) > 0
