"""Tail consensus: the mean pose, the seeded starts, the reruns averaged with the result, and retrieve's use of it."""

import numpy as np
import pytest

from calib_app.geometry.metrics import rte_m
from calib_app.geometry.se3 import T_from_xyz_rpy, invert, make_T, rot_y
from calib_app.retrieval.sampling import offsets_to_T
from calib_app.retrieval.schedule import paper_schedule
from calib_app.retrieval.solver import iterations_run, retrieve, tail_consensus
from calib_app.retrieval.tail_consensus import TailConfig, end_spread, mean_pose, tail_iterations, tail_starts
from calib_app.retrieval.trace import Trace

T_GT = T_from_xyz_rpy([0.05, -0.08, -0.27], [-1.58, 0.01, -1.57])


def centre(T):
    return invert(T)[:3, 3]


class BumpyScorer:
    """Minus the squared camera-centre distance to the truth on the ground, plus ripples of 0.4 m wavelength whose
    maxima sit 0.2 m to either side of the truth on both ground axes: four equal peaks around it, and the late levels
    end on whichever one their grid reaches, so the end depends on the start (path noise)."""

    name = "bumpy"

    def prepare(self, frame):
        return "no state"

    def score(self, prepared, T_cand, level=None):
        D = T_cand @ invert(T_GT)  # (M, 4, 4): the candidates' offsets from the truth in the camera frame
        ground = D[:, :3, 3][:, [0, 2]]
        angle = np.arccos(np.clip((np.trace(D[:, :3, :3], axis1=1, axis2=2) - 1) / 2, -1.0, 1.0))
        ripple = np.cos(2 * np.pi * (ground[:, 0] + 0.2) / 0.4) + np.cos(2 * np.pi * (ground[:, 1] + 0.2) / 0.4)
        return -0.5 * np.sum(ground ** 2, axis=1) + 0.5 * ripple - 10.0 * angle ** 2


def test_mean_pose_averages_camera_centres_and_rotations():
    T = T_from_xyz_rpy([1.0, 2.0, 3.0], [0.1, -0.2, 0.3])
    np.testing.assert_allclose(mean_pose(np.stack([T, T, T])), T, atol=1e-12)
    a, b = make_T(rot_y(0.1), [0.0, 0.0, 0.0]), make_T(rot_y(-0.1), [0.0, 0.0, 0.0])
    np.testing.assert_allclose(mean_pose(np.stack([a, b])), np.eye(4), atol=1e-12)
    c1, c2 = T @ make_T(np.eye(3), [1.0, 0.0, 0.0]), T @ make_T(np.eye(3), [3.0, 0.0, 0.0])  # same rotation
    m = mean_pose(np.stack([c1, c2]))
    np.testing.assert_allclose(centre(m), (centre(c1) + centre(c2)) / 2, atol=1e-12)
    w = mean_pose(np.stack([c1, c2]), weights=[3.0, 1.0])
    np.testing.assert_allclose(centre(w), 0.75 * centre(c1) + 0.25 * centre(c2), atol=1e-12)


def test_end_spread_is_the_rms_distance_of_the_camera_centres_from_their_mean():
    ends = np.stack([make_T(np.eye(3), [x, 0.0, 0.0]) for x in (-0.3, 0.0, 0.3)])  # centres -x: -0.3 .. 0.3 m
    assert end_spread(ends) == pytest.approx(np.sqrt(2 * 0.09 / 3))
    assert end_spread(ends[:1]) == 0.0


def test_starts_are_seeded_and_stay_on_the_searched_axes_within_half_the_level():
    sched = paper_schedule()
    cfg = TailConfig(restarts=20, from_level=4, offset_frac=0.5, seed=3)
    S = tail_starts(T_GT, sched, cfg)
    assert S.shape == (20, 4, 4)
    np.testing.assert_array_equal(S, tail_starts(T_GT, sched, cfg))
    assert not np.array_equal(S, tail_starts(T_GT, sched, TailConfig(restarts=20, seed=4)))
    lv = sched.levels[4]
    D = S @ invert(T_GT)  # the offsets in the camera frame (the engine's convention)
    assert np.all(np.abs(D[:, :3, 3][:, [0, 2]]) <= 0.5 * lv.trans_range_m[0] + 1e-9)
    np.testing.assert_allclose(D[:, 1, 3], 0.0, atol=1e-12)  # no height offset: the paper grid searches the ground
    yaw = np.degrees(np.arctan2(D[:, 0, 2], D[:, 2, 2]))
    assert np.all(np.abs(yaw) <= 0.5 * lv.rot_range_deg[1] + 1e-9) and np.ptp(yaw) > 1.0
    np.testing.assert_allclose(D[:, 1, 1], 1.0, atol=1e-12)  # rotation about camera y only


def test_consensus_is_the_mean_of_the_result_and_the_reruns_and_lowers_path_noise():
    sched, scorer = paper_schedule(), BumpyScorer()
    T_init = invert(make_T(rot_y(np.radians(120.0)), [6.0, 0.0, -4.0])) @ T_GT
    errs_single, errs_mean = [], []
    for seed in range(4):
        T0 = offsets_to_T(np.array([[0, 0.02 * seed, 0, 0.3 * seed - 0.4, 0, 0.2 - 0.15 * seed]]))[0] @ T_init
        single = retrieve(scorer, None, T0, sched, prepared="no state")
        T_mean, rec = tail_consensus(scorer, "no state", sched, single.T_final, TailConfig(restarts=8, seed=seed))
        ends = np.array(rec["ends"])
        assert ends.shape == (9, 4, 4) and rec["scores"][0] is None and len(rec["scores"]) == 9
        np.testing.assert_allclose(ends[0], single.T_final)
        np.testing.assert_allclose(T_mean, mean_pose(ends), atol=1e-12)
        offsets = np.array([(E @ invert(T_GT))[:3, 3] for E in ends])
        assert np.ptp(offsets, axis=0).max() > 0.3  # the reruns end on different peaks
        errs_single.append(rte_m(single.T_final, T_GT))
        errs_mean.append(rte_m(T_mean, T_GT))
    assert np.mean(errs_mean) < 0.7 * np.mean(errs_single)


def test_off_or_too_short_returns_the_result_unchanged():
    sched, scorer = paper_schedule(), BumpyScorer()
    T, rec = tail_consensus(scorer, "no state", sched, T_GT, TailConfig(restarts=0))
    np.testing.assert_array_equal(T, T_GT)
    assert rec == {}
    short = sched.replace(levels=sched.levels[:4])
    T, rec = tail_consensus(scorer, "no state", short, T_GT, TailConfig(restarts=3, from_level=4))
    assert rec == {} and tail_iterations(short, TailConfig(from_level=4)) == 0
    with pytest.raises(ValueError):
        TailConfig(restarts=-1)
    with pytest.raises(ValueError):
        TailConfig(from_level=0)
    with pytest.raises(ValueError):
        TailConfig(offset_frac=0.0)


def test_retrieve_with_a_tail_records_it_and_counts_its_iterations():
    sched, scorer = paper_schedule(), BumpyScorer()
    T_init = invert(make_T(rot_y(np.radians(-60.0)), [-3.0, 0.0, 5.0])) @ T_GT
    tail = TailConfig(restarts=3)
    calls = []
    trace = retrieve(scorer, None, T_init, sched, prepared="no state", hypotheses=2, tail=tail,
                     progress=lambda d, n: calls.append((d, n)))
    total = iterations_run(sched, 2, tail)
    assert total == iterations_run(sched, 2) + 3 * (9 - 4)
    assert calls[-1] == (total, total) and len(calls) == total
    assert len(trace.consensus["ends"]) == 4 and len(trace.iterations) == 9
    np.testing.assert_allclose(trace.T_final, mean_pose(np.array(trace.consensus["ends"])), atol=1e-12)
    np.testing.assert_allclose(np.array(trace.consensus["ends"][0]), trace.iterations[-1].T_chosen)
    assert "consensus" in trace.summary() and trace.consensus["after_iteration"] == 9
    plain = retrieve(scorer, None, T_init, sched, prepared="no state", hypotheses=2)
    assert plain.consensus == {} and "consensus" not in plain.summary()


def test_a_saved_trace_keeps_its_consensus(tmp_path):
    sched, scorer = paper_schedule(), BumpyScorer()
    T_init = invert(make_T(rot_y(np.radians(-60.0)), [-3.0, 0.0, 5.0])) @ T_GT
    trace = retrieve(scorer, None, T_init, sched, prepared="no state", tail=TailConfig(restarts=2))
    back = Trace.load(trace.save(tmp_path / "run.npz"))
    c, b = trace.consensus, back.consensus
    assert (b["restarts"], b["from_level"], b["after_iteration"]) == (2, 4, 9)
    np.testing.assert_allclose(np.array(b["ends"]), np.array(c["ends"]), atol=0)
    assert b["scores"][0] is None and b["scores"][1:] == pytest.approx(c["scores"][1:])
    plain = retrieve(scorer, None, T_init, sched, prepared="no state")
    assert Trace.load(plain.save(tmp_path / "plain.npz")).consensus == {}
