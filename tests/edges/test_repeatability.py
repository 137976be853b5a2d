"""Restarted refinements near a result: tight where the outlines pin the pose, loose where they do not."""

import dataclasses

import numpy as np
import pytest

from calib_app.edges.repeatability import Repeatability, RepeatabilityConfig, camera_axis_offsets, repeatability
from calib_app.retrieval.sampling import offsets_to_T


def test_restarts_agree_where_near_and_far_outlines_pin_every_axis(toy):
    _, T_gt, scorer, prepared = toy
    rep = repeatability(scorer, prepared, T_gt)
    assert rep.ends.shape == (8, 4, 4)
    assert np.all(rep.trans_m < 0.006) and np.all(rep.rot_deg < 0.05)  # starts: +-4 cm, +-0.3 deg
    assert rep.loose_axes == [] and rep.note() is None


def test_restarts_scatter_when_only_a_far_wall_is_left(toy):
    frame, T_gt, scorer, prepared = toy
    far = frame.points[:, 0] > 25.0  # the wall 30 m ahead: every outline at one depth, translation barely observable
    wall = dataclasses.replace(frame, points=frame.points[far],
                               intensity=None if frame.intensity is None else frame.intensity[far],
                               ring=None if frame.ring is None else frame.ring[far])
    full = repeatability(scorer, prepared, T_gt)
    rep = repeatability(scorer, scorer.prepare(wall), T_gt)
    assert rep.trans_m[2] > 0.01 and rep.trans_m[2] > 4 * full.trans_m[2]  # along the optical axis
    assert rep.trans_m.max() > 0.015
    assert "tz" in rep.loose_axes
    note = rep.note()
    assert "tz" in note and "cm" in note and "--cloud" in note


def test_same_seed_same_ends_and_zero_restarts_is_off(toy):
    _, T_gt, scorer, prepared = toy
    cfg = RepeatabilityConfig(restarts=3, seed=5)
    a, b = repeatability(scorer, prepared, T_gt, cfg), repeatability(scorer, prepared, T_gt, cfg)
    np.testing.assert_array_equal(a.ends, b.ends)
    assert repeatability(scorer, prepared, T_gt, RepeatabilityConfig(restarts=0)) is None
    js = a.to_json()
    assert js["restarts"] == 3 and len(js["rot_deg"]) == 3 and len(js["trans_m"]) == 3


@pytest.mark.parametrize("bad", [{"restarts": 1}, {"restarts": -2}, {"trans_m": 0.0}, {"rot_deg": float("nan")}])
def test_bad_configs_are_refused(bad):
    with pytest.raises(ValueError):
        RepeatabilityConfig(**bad)


def test_camera_axis_offsets_read_back_a_known_offset():
    T = offsets_to_T(np.array([[0.3, -0.2, 0.1, 1.0, 2.0, 3.0]]))[0]
    T_ref = offsets_to_T(np.array([[0.1, 0.0, 0.0, 0.5, 0.0, 0.0]]))[0]
    d = offsets_to_T(np.array([[0.0, 0.0, 0.0, 0.01, -0.02, 0.03]]))[0]
    off = camera_axis_offsets(d @ T_ref, T_ref)
    np.testing.assert_allclose(off, [0, 0, 0, 0.01, -0.02, 0.03], atol=1e-12)
    r = offsets_to_T(np.array([[0.0, 0.0, np.radians(0.5), 0.0, 0.0, 0.0]]))[0]
    np.testing.assert_allclose(camera_axis_offsets(r @ T, T), [0, 0, 0.5, 0, 0, 0], atol=1e-9)


def test_loose_axes_follow_the_thresholds():
    cfg = RepeatabilityConfig(note_trans_m=0.01, note_rot_deg=0.1)
    rep = Repeatability(rot_deg=np.array([0.05, 0.2, 0.0]), trans_m=np.array([0.002, 0.0, 0.03]),
                        ends=np.tile(np.eye(4), (8, 1, 1)), config=cfg)
    assert rep.loose_axes == ["tz", "ry"]


def test_a_result_left_in_a_side_valley_gives_way_to_a_better_restart(toy):
    from calib_app.edges.repeatability import best_of_restarts
    from calib_app.geometry.metrics import rte_m

    _, T_gt, scorer, prepared = toy
    T_off = offsets_to_T(np.array([[0.0, 0.0, 0.0, 0.03, -0.02, 0.03]]))[0] @ T_gt  # as if a run stopped 4.7 cm off
    rep = repeatability(scorer, prepared, T_off)
    k, scores = best_of_restarts(scorer, prepared, T_off, rep)
    assert len(scores) == 9 and k > 0 and scores[k] == max(scores) > scores[0]
    assert rte_m(rep.ends[k - 1], T_gt) < rte_m(T_off, T_gt) - 0.01  # 4.7 -> 2.9 cm (the toy: ~3 cm floor)
    assert best_of_restarts(scorer, prepared, T_off, rep, accept=lambda T: False)[0] == 0  # the guard says no
    k_gt, s_gt = best_of_restarts(scorer, prepared, T_gt, repeatability(scorer, prepared, T_gt))
    assert k_gt == 0 or s_gt[k_gt] > s_gt[0]
