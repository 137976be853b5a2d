"""The coupled search (calib_app.edges.coupled): a guess several degrees and tens of cm off brought into the edge
scorer's basin, its grids, and its calibrate wiring (with the held-out guard refitting it)."""

import numpy as np
import pytest
from edge_toy import toy_frame

from calib_app.calibrate.config import CalibrateConfig, check_search
from calib_app.calibrate.evidence import apply_evidence
from calib_app.calibrate.once import calibrate_once
from calib_app.edges import coupled as cs
from calib_app.edges.coupled import PAIRS, CoupledConfig, coupled_search, pair_grid, rotation_grid
from calib_app.edges.multi_frame import MultiFrameEdgeScorer
from calib_app.edges.refine import retrieve_and_refine
from calib_app.edges.scorer import EdgeScorer
from calib_app.errors import InputError
from calib_app.geometry.metrics import rre_geodesic_deg, rte_m
from calib_app.retrieval.frames import MultiFrame
from calib_app.retrieval.sampling import offsets_to_T


@pytest.fixture(scope="module")
def off():
    """The toy rig with a guess 4-5 deg and 15-22 cm off per axis (beyond the edge plan's basin)."""
    frame, T_gt = toy_frame()
    scorer = EdgeScorer()
    T0 = offsets_to_T(np.array([[np.radians(4.5), np.radians(-4.0), np.radians(4.0), 0.2, -0.15, 0.22]]))[0] @ T_gt
    return frame, T_gt, scorer, scorer.prepare(frame), T0


def test_the_coupled_search_recovers_a_guess_that_the_edge_plan_cannot(off):
    _, T_gt, scorer, prepared, T0 = off
    res = coupled_search(scorer, prepared, T0)
    assert rre_geodesic_deg(res.T_cam_lidar, T_gt) < 1.0 and rte_m(res.T_cam_lidar, T_gt) < 0.1  # in the basin
    then = retrieve_and_refine(scorer, None, res.T_cam_lidar, None, prepared=prepared).T_cam_lidar
    assert rre_geodesic_deg(then, T_gt) < 0.3 and rte_m(then, T_gt) < 0.04  # the edge plan finishes from there
    plain = retrieve_and_refine(scorer, None, T0, None, prepared=prepared).T_cam_lidar
    assert rre_geodesic_deg(plain, T_gt) > 3.0 and rte_m(plain, T_gt) > 0.2  # the plan alone stays off
    c = CoupledConfig()
    assert res.path.shape == (c.n_grids, 4, 4) and res.scores.shape == (c.n_grids,)
    assert res.summary()["grids"] == c.n_grids and res.candidates > 0


def test_the_truth_as_start_stays_near(off):
    _, T_gt, scorer, prepared, _ = off
    res = coupled_search(scorer, prepared, T_gt)
    assert rre_geodesic_deg(res.T_cam_lidar, T_gt) < 0.2 and rte_m(res.T_cam_lidar, T_gt) < 0.03


def test_the_grids_hold_the_zero_offset_and_move_only_their_axes():
    g = rotation_grid(1.0, 0.5)  # 5 values per axis
    assert g.shape == (125, 6) and not g[:, 3:].any() and (~g.any(axis=1)).sum() == 1
    np.testing.assert_allclose(np.degrees(g[:, :3]).max(axis=0), 1.0)
    for ra, ta in PAIRS:
        p = pair_grid(ra, ta, (0.5, 0.25, 0.1, 0.05))
        assert p.shape == (5 * 5, 6) and (~p.any(axis=1)).sum() == 1
        moved = np.flatnonzero(np.abs(p).max(axis=0) > 0)
        assert moved.tolist() == [ra, 3 + ta]


def test_the_rotation_grid_is_also_scored_at_shifted_translations():
    g = rotation_grid(1.0, 0.5, shift_m=0.2)  # 125 rotations at 5 translations
    assert g.shape == (5 * 125, 6) and (~g.any(axis=1)).sum() == 1 and not g[:, 5].any()
    shifts = {tuple(t) for t in np.round(g[:, 3:5], 6)}
    assert shifts == {(0.0, 0.0), (0.2, 0.0), (-0.2, 0.0), (0.0, 0.2), (0.0, -0.2)}
    for t in shifts:  # every rotation at every translation
        block = g[np.all(np.isclose(g[:, 3:5], t), axis=1)]
        np.testing.assert_array_equal(block[:, :3], rotation_grid(1.0, 0.5)[:, :3])


def test_a_translation_error_is_found_by_the_shifted_grid_not_made_up_by_a_rotation(off):
    """A guess 20 cm off along camera x: at its own translation the rotation grid's best turns the camera to make up
    for it; with the shifted translations it finds the truth."""
    _, T_gt, scorer, prepared, _ = off
    T0 = offsets_to_T(np.array([[0.0, 0.0, 0.0, 0.2, 0.0, 0.0]]))[0] @ T_gt
    sigma = cs.rotation_sigma(prepared, 4.0, 0.75)
    T_fixed, _ = cs.best_on_grid(scorer, prepared, T0, rotation_grid(6.0, 0.75), sigma, 2048)
    T_shift, _ = cs.best_on_grid(scorer, prepared, T0, rotation_grid(6.0, 0.75, 0.2), sigma, 2048)
    assert rre_geodesic_deg(T_fixed, T_gt) >= 0.7  # a compensating turn
    assert rre_geodesic_deg(T_shift, T_gt) < 0.1 and rte_m(T_shift, T_gt) < 0.01


def test_thinning_keeps_an_even_stride_of_each_frames_outline_points(off):
    frame, T_gt, scorer, prepared, _ = off
    state = scorer.anchored(prepared, T_gt)
    n = state.n_anchor
    assert cs.thinned(state, n) is state and cs.thinned(state, 10 * n) is state
    half = cs.thinned(state, n // 2)
    assert half.n_anchor <= n // 2 and half.n_anchor >= n // 2 - 1
    np.testing.assert_array_equal(half.anchor, state.anchor[::2])
    multi = MultiFrameEdgeScorer()
    two = multi.anchored(multi.prepare(MultiFrame((frame, frame))), T_gt)
    cut = cs.thinned(two, n)  # 2n points in all -> every second of each frame's
    assert cut.n_anchor <= n and all(np.array_equal(p.anchor, state.anchor[::2]) for p in cut.parts)
    T = offsets_to_T(np.array([[0.0, np.radians(0.3), 0.0, 0.0, 0.0, 0.0]]))[0] @ T_gt
    assert abs(multi.score(cut, T[None])[0] - multi.score(two, T[None])[0]) < 0.05  # the same score, roughly


@pytest.mark.parametrize("bad", [dict(rot_range_deg=0.0), dict(shift_m=-0.1), dict(grid_points=0),
                                 dict(rot_step_deg=-1.0), dict(sigma_px=0.0),
                                 dict(levels=((1.0, 0.1, 0.2),)), dict(levels=((1.0, 0.0, 0.2, 0.01),))])
def test_a_bad_config_is_refused(bad):
    with pytest.raises(ValueError):
        CoupledConfig(**bad)


def test_coupled_needs_a_guess_and_an_edge_plan():
    assert check_search("coupled", True, "auto") == "coupled" and check_search("coupled", True, "edge") == "coupled"
    for has_init, method in ((False, "auto"), (True, "learned")):
        with pytest.raises(InputError, match="--search coupled"):
            check_search("coupled", has_init, method)


def test_calibrate_runs_it_before_the_edge_plan_and_the_guard_refits_it(off):
    frame, T_gt, _, _, T0 = off
    res = calibrate_once(frame, T0, CalibrateConfig(method="auto", search="coupled"))
    assert "coupled" in res.method and res.coupled["grids"] == CoupledConfig().n_grids
    assert CoupledConfig.from_dict(res.coupled["config"]) == CoupledConfig()
    assert rre_geodesic_deg(res.T_cam_lidar, T_gt) < 0.3 and rte_m(res.T_cam_lidar, T_gt) < 0.04
    ev = apply_evidence(res, frames=[frame])
    assert ev["kept"] == "result", ev["reason"]  # each tile fold's own coupled search agrees with the result
    assert rre_geodesic_deg(res.T_cam_lidar, T_gt) < 0.3
