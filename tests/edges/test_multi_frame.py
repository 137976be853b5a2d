"""calib_app.edges.multi_frame: the edge method on several frames of one rig.

Exact identities carry the wiring: a frame given twice scores, refines and searches exactly as the frame alone
(every sum doubles, which is exact in floating point, and the per-frame weight scaling is 1); two different frames
score the mean of their scores. The accuracy gain on real frames is measured by the KITTI study (docs/benchmarks.md)."""

import dataclasses

import numpy as np
import pytest
from edge_toy import toy_frame

from calib_app.edges.multi_frame import MultiFrameEdgeScorer, MultiFramePrepared, edge_scorer_for, frame_parts
from calib_app.edges.refine import refine_point_to_line, retrieve_and_refine
from calib_app.edges.scorer import EdgeScorer
from calib_app.geometry.se3 import T_from_xyz_rpy
from calib_app.retrieval.frames import MultiFrame, map_frames


@pytest.fixture(scope="module")
def rig():
    frame, T_gt = toy_frame()
    other = dataclasses.replace(frame, points=frame.points[::2].copy(),
                                intensity=None if frame.intensity is None else frame.intensity[::2].copy())
    return frame, other, T_gt


def _near(T_gt, k):
    rng = np.random.default_rng(k)
    return T_from_xyz_rpy(rng.uniform(-0.03, 0.03, 3), np.radians(rng.uniform(-1, 1, 3))) @ T_gt


def test_a_frame_given_twice_scores_refines_and_searches_like_the_frame_alone(rig):
    frame, _, T_gt = rig
    single, multi = EdgeScorer(), MultiFrameEdgeScorer()
    p1 = single.prepare(frame)
    p2 = multi.prepare(MultiFrame((frame, frame)))
    assert isinstance(p2, MultiFramePrepared) and len(p2.parts) == 2 and p2.n_anchor == 0
    T0 = _near(T_gt, 1)
    cands = np.stack([T0, _near(T_gt, 2), T_gt])
    np.testing.assert_array_equal(multi.score(p2, cands), single.score(p1, cands))
    np.testing.assert_array_equal(multi.self_scores(p2, cands), single.self_scores(p1, cands))
    r1 = refine_point_to_line(single, p1, T0)
    r2 = refine_point_to_line(multi, p2, T0)
    np.testing.assert_array_equal(r2.T_cam_lidar, r1.T_cam_lidar)
    assert r2.guard == r1.guard and len(r2.rounds) == len(r1.rounds)
    assert not np.array_equal(r1.T_refined, T0)  # the case does move
    a = retrieve_and_refine(single, None, T0, prepared=p1)
    b = retrieve_and_refine(multi, None, T0, prepared=p2)
    np.testing.assert_array_equal(b.T_cam_lidar, a.T_cam_lidar)


def test_two_frames_score_the_mean_of_their_scores(rig):
    frame, other, T_gt = rig
    single, multi = EdgeScorer(), MultiFrameEdgeScorer()
    cands = np.stack([_near(T_gt, k) for k in range(5)] + [T_gt])
    pa, pb = single.prepare(frame), single.prepare(other)
    pm = multi.prepare(MultiFrame((frame, other)))
    sa, sb = single.score(pa, cands), single.score(pb, cands)
    assert not np.allclose(sa, sb)  # the two frames differ
    np.testing.assert_allclose(multi.score(pm, cands), (sa + sb) / 2, rtol=0, atol=1e-12)
    np.testing.assert_allclose(multi.self_scores(pm, cands),
                               (single.self_scores(pa, cands) + single.self_scores(pb, cands)) / 2, atol=1e-12)


def test_the_joint_refinement_guard_compares_the_mean_of_the_frames_scores(rig):
    frame, other, T_gt = rig
    single, multi = EdgeScorer(), MultiFrameEdgeScorer()
    T0 = _near(T_gt, 3)
    res = refine_point_to_line(multi, multi.prepare(MultiFrame((frame, other))), T0)
    assert res.rounds and all(r["matches"] > 0 for r in res.rounds)
    alone = [refine_point_to_line(single, single.prepare(f), T0).guard["start_score"] for f in (frame, other)]
    assert res.guard["start_score"] == pytest.approx(np.mean(alone), abs=1e-12)
    base, parts = frame_parts(multi, multi.prepare(MultiFrame((frame, other))))
    assert base is multi.base and len(parts) == 2


def test_helpers_pick_the_right_scorer_and_map_over_frames(rig):
    frame, other, _ = rig
    assert type(edge_scorer_for(frame)) is EdgeScorer
    assert type(edge_scorer_for(MultiFrame((frame, other)))) is MultiFrameEdgeScorer
    mf = map_frames(MultiFrame((frame, other)), lambda f: f.points.shape[0])
    assert mf.frames == (frame.points.shape[0], other.points.shape[0])
    assert map_frames(frame, lambda f: "one") == "one"
    with pytest.raises(ValueError, match="at least one frame"):
        MultiFrame(())
