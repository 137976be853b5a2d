"""The held-out guard and the per-axis uncertainty of the edge method (calib_app.edges.evidence)."""

import dataclasses

import numpy as np
import pytest

from calib_app.edges.evidence import (
    EvidenceConfig,
    axis_uncertainty,
    check_move,
    decide,
    fold_view,
    guarded_walk,
    held_out_test,
    rotation_part,
    t_statistic,
    unit_scores,
)
from calib_app.edges.multi_frame import MultiFrameEdgeScorer
from calib_app.edges.refine import retrieve_and_refine
from calib_app.geometry.metrics import rre_geodesic_deg, rte_m
from calib_app.retrieval.frames import MultiFrame
from calib_app.retrieval.sampling import offsets_to_T


def perturbed(T, rot_deg, trans_m, seed=0):
    rng = np.random.default_rng(seed)
    d = rng.choice([-1.0, 1.0], 6) * np.array([np.radians(rot_deg)] * 3 + [trans_m] * 3)
    return offsets_to_T(d[None])[0] @ T


def plan(scorer, prepared, T0):
    return retrieve_and_refine(scorer, None, T0, prepared=prepared).T_cam_lidar


def test_a_supported_move_is_kept_and_ends_nearer_the_truth(toy):
    _, T_gt, scorer, prepared = toy
    T0 = perturbed(T_gt, 1.0, 0.05, seed=3)
    T_res = plan(scorer, prepared, T0)
    T, rec = check_move(scorer, prepared, T0, T_res, plan)
    assert rec["kept"] in ("result", "rotation"), rec["reason"]
    assert rre_geodesic_deg(T, T_gt) < 0.5 * rre_geodesic_deg(T0, T_gt)
    assert rec["test"]["full"]["n"] >= EvidenceConfig().min_units


def test_the_truth_as_start_stays_put(toy):
    _, T_gt, scorer, prepared = toy
    T, rec = check_move(scorer, prepared, T_gt, plan(scorer, prepared, T_gt), plan)
    assert rre_geodesic_deg(T, T_gt) <= 0.05 and rte_m(T, T_gt) <= 0.005, rec["reason"]


def test_a_featureless_image_keeps_the_start(toy):
    frame, T_gt, scorer, _ = toy
    flat = dataclasses.replace(frame, image=np.full_like(frame.image, 128))
    prepared = scorer.prepare(flat)
    T0 = perturbed(T_gt, 1.0, 0.05)
    T, rec = check_move(scorer, prepared, T0, perturbed(T0, 0.5, 0.03, seed=1), plan)
    assert rec["kept"] == "start" and np.array_equal(T, T0)


def test_a_fit_that_wanders_off_is_rejected_on_held_out_tiles(toy):
    _, T_gt, scorer, prepared = toy
    far = offsets_to_T(np.array([[0.0, np.radians(3.0), 0.0, 0.2, 0.0, 0.0]]))[0]

    def wander(sc, pp, T0):
        return far @ T0

    T, rec = check_move(scorer, prepared, T_gt, far @ T_gt, wander)
    assert rec["kept"] == "start" and np.array_equal(T, T_gt)
    assert rec["test"]["full"]["mean"] < 0


def test_units_are_image_tiles_and_folds_alternate_frames_of_several(toy):
    frame, T_gt, scorer, prepared = toy
    S, w, folds = unit_scores(scorer, prepared, T_gt, T_gt[None])
    assert S.shape == (len(w), 1) and len(w) >= 4 and set(folds) == {0, 1} and np.all(w > 0)
    multi = MultiFrameEdgeScorer()
    mp = multi.prepare(MultiFrame((frame, frame, frame)))
    S3, w3, folds3 = unit_scores(multi, mp, T_gt, T_gt[None])
    assert S3.shape == (3 * len(w), 1) and list(folds3) == [0] * len(w) + [1] * len(w) + [0] * len(w)
    np.testing.assert_allclose(S3[:len(w), 0], S[:, 0])  # the same frame: the same tiles
    _, half = fold_view(multi, mp, 1)
    assert len(half.parts) == 1


def test_no_units_means_no_evidence(toy):
    _, T_gt, scorer, prepared = toy
    test = held_out_test(scorer, prepared, T_gt, plan, EvidenceConfig(min_points=10 ** 6))
    T, which, reason = decide(T_gt, perturbed(T_gt, 1.0, 0.05), test)
    assert which == "start" and np.array_equal(T, T_gt) and "held-out" in reason


def test_uncertainty_is_small_where_the_toy_pins_the_pose(toy):
    _, T_gt, scorer, prepared = toy
    unc = axis_uncertainty(scorer, prepared, T_gt)
    assert unc["units"] >= 4
    assert all(v is not None and 0 <= v < 0.3 for v in unc["rot_deg"])


def test_rotation_part_keeps_the_start_translation_and_its_error():
    T0 = perturbed(np.eye(4), 1.0, 0.2)
    T1 = perturbed(T0, 2.0, 0.3, seed=2)
    R = rotation_part(T1, T0)
    np.testing.assert_allclose(R[:3, 3], T0[:3, 3], atol=1e-12)
    np.testing.assert_allclose(R[:3, :3], T1[:3, :3], atol=1e-12)
    T_gt = perturbed(T0, 0.5, 0.05, seed=3)
    assert rte_m(R, T_gt) == pytest.approx(rte_m(T0, T_gt), abs=1e-9)


def test_t_statistic():
    assert t_statistic(np.array([1.0, 1.0]))["t"] == np.inf
    assert t_statistic(np.zeros(3))["t"] == 0.0
    s = t_statistic(np.array([1.0, 2.0, 3.0]))
    assert s["mean"] == pytest.approx(2.0) and s["t"] == pytest.approx(2.0 / (1.0 / np.sqrt(3))) and s["n"] == 3


def test_config_is_checked():
    with pytest.raises(ValueError):
        EvidenceConfig(tiles=(1, 1))
    with pytest.raises(ValueError):
        EvidenceConfig(agree=0.0)


def test_a_walk_of_supported_steps_never_ends_further_than_its_start(toy):
    _, T_gt, scorer, prepared = toy
    T0 = perturbed(T_gt, 2.0, 0.1, seed=5)
    T, rec = guarded_walk(scorer, prepared, T0, plan(scorer, prepared, T0), plan, EvidenceConfig(steps=3))
    assert 1 <= len(rec["steps"]) <= 3 and rec["kept"] in ("result", "rotation", "start")
    assert rre_geodesic_deg(T, T_gt) <= rre_geodesic_deg(T0, T_gt) + 0.05
    assert rte_m(T, T_gt) <= rte_m(T0, T_gt) + 0.005
    assert len(rec["moved"]["rot_deg"]) == 3
