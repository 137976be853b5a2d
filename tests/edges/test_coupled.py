"""The coupled search (calib_app.edges.coupled): a guess several degrees and tens of cm off brought into the edge
scorer's basin, its grids, and its calibrate wiring (with the held-out guard refitting it)."""

import numpy as np
import pytest
from edge_toy import toy_frame

from calib_app.calibrate.config import CalibrateConfig, check_search
from calib_app.calibrate.evidence import apply_evidence
from calib_app.calibrate.once import calibrate_once
from calib_app.edges.coupled import PAIRS, CoupledConfig, coupled_search, pair_grid, rotation_grid
from calib_app.edges.refine import retrieve_and_refine
from calib_app.edges.scorer import EdgeScorer
from calib_app.errors import InputError
from calib_app.geometry.metrics import rre_geodesic_deg, rte_m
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


@pytest.mark.parametrize("bad", [dict(rot_range_deg=0.0), dict(rot_step_deg=-1.0), dict(sigma_px=0.0),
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
