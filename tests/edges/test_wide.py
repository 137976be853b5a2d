"""The wide-basin edge search: recovers a rough guess that the edge plan alone cannot, and its calibrate wiring."""

import dataclasses

import numpy as np
import pytest
from edge_toy import toy_frame

from calib_app.calibrate.config import CalibrateConfig
from calib_app.edges.refine import retrieve_and_refine
from calib_app.edges.scorer import EdgeScorer
from calib_app.edges.wide import WideConfig, nearest_of_the_best, rotation_schedule, wide_search
from calib_app.geometry.metrics import rre_geodesic_deg, rte_m
from calib_app.retrieval.sampling import offsets_to_T

SMALL = WideConfig(trans_counts=3, trans_range_m=0.4, top_k=2, rounds=1)  # 27 starts: enough for the toy rig


@pytest.fixture(scope="module")
def rough():
    frame, T_gt = toy_frame()
    scorer = EdgeScorer()
    T0 = offsets_to_T(np.array([[np.radians(6), np.radians(-7), np.radians(5), 0.25, -0.2, 0.3]]))[0] @ T_gt
    return frame, T_gt, scorer, scorer.prepare(frame), T0


def test_wide_search_recovers_a_rough_guess_that_the_edge_plan_cannot(rough):
    frame, T_gt, scorer, prepared, T0 = rough
    res = wide_search(scorer, prepared, T0, SMALL)
    assert rre_geodesic_deg(res.T_cam_lidar, T_gt) < 0.6 and rte_m(res.T_cam_lidar, T_gt) < 0.05
    fine = retrieve_and_refine(scorer, None, T0, None, prepared=prepared).T_cam_lidar
    assert rre_geodesic_deg(fine, T_gt) > 3.0  # the plain plan stays lost from this start
    assert res.starts.shape == (27, 4, 4) and res.rotated.shape == (27, 4, 4) and res.refined.shape == (2, 4, 4)
    best = res.refined_scores.max()
    assert res.refined_scores[res.chosen] >= best * (1 - SMALL.tie_rel) and res.summary()["tied"] == res.tied >= 1
    np.testing.assert_array_equal(res.starts[13], T0)  # the grid's centre is the guess itself


def test_self_scores_rank_the_truth_above_a_rough_guess(rough):
    _, T_gt, scorer, prepared, T0 = rough
    s = scorer.self_scores(prepared, np.stack([T_gt, T0]))
    assert s[0] > s[1] + 0.2


def test_among_tied_hypotheses_the_one_nearest_the_guess_is_chosen():
    T0 = offsets_to_T(np.array([[0.0, 0.0, 0.0, 0.1, 0.0, 0.0]]))[0]
    T = offsets_to_T(np.array([[0.0, 0.0, 0.0, 0.6, 0.0, 0.0],     # far from the guess, the best score
                               [0.0, 0.0, 0.0, 0.2, 0.0, 0.0],     # 0.1 m from it, 0.1% lower: tied
                               [0.0, 0.0, 0.0, 0.1, 0.0, 0.0],     # the guess itself, 2% lower: not tied
                               [0.0, 0.3, 0.0, 0.1, 0.0, 0.0]]))   # 0.3 rad turned at the guess's position: tied
    scores = np.array([0.5000, 0.4995, 0.49, 0.4999])
    assert nearest_of_the_best(scores, T, T0, 0.0025) == (1, 3)
    assert nearest_of_the_best(scores, T, T0, 0.0) == (0, 1)  # no tie band: the best score alone
    assert nearest_of_the_best(scores, T, T0, 0.05) == (2, 4)
    with pytest.raises(ValueError):
        WideConfig(tie_rel=1.0)


def test_rotation_schedule_and_config_checks():
    sched = rotation_schedule(11.0)
    assert [lv.n_candidates for lv in sched.levels] == [729, 343, 125]
    assert sched.levels[0].rot_range_deg == (11.0, 11.0, 11.0) and sched.levels[0].trans_counts == (1, 1, 1)
    with pytest.raises(ValueError):
        WideConfig(trans_counts=4)
    assert WideConfig.from_yaml(SMALL.to_yaml()) == SMALL


def test_calibrate_search_wide_needs_an_init_and_the_edge_scorer(rough):
    from calib_app.calibrate import calibrate_frame
    from calib_app.errors import InputError

    frame, _, _, _, T0 = rough
    with pytest.raises(InputError, match="--search wide"):
        calibrate_frame(frame, None, CalibrateConfig(method="edge", search="wide"))
    with pytest.raises(InputError, match="--search"):
        calibrate_frame(frame, T0, CalibrateConfig(method="edge", search="sideways"))


def test_auto_without_an_init_runs_the_wide_search_after_the_global_stage_by_default(rough, monkeypatch):
    from calib_app.calibrate import calibrate_frame

    frame, _, _, _, T0 = rough
    seen = []

    def spy(scorer, prepared, T_init, config=WideConfig(), progress=None):
        seen.append(np.array(T_init))
        res = wide_search(scorer, prepared, T_init, config, progress=progress)
        seen.append(res.T_cam_lidar)
        return res

    monkeypatch.setattr("calib_app.calibrate.stage.wide_search", spy)
    ticks = []
    config = CalibrateConfig(method="auto", global_search=True, wide=SMALL, heading_flip=False, n_iterations=1,
                             hypotheses=1)
    res = calibrate_frame(frame, T0, config, progress=lambda d, n: ticks.append((d, n)))
    glob, fine = res.stages
    assert (glob.stage.role, fine.stage.role) == ("global", "fine")
    np.testing.assert_array_equal(glob.trace.T_init, T0)
    np.testing.assert_array_equal(seen[0], glob.trace.T_final)  # the wide search starts where the global one ended
    np.testing.assert_array_equal(fine.trace.T_init, seen[1])  # and the fine stage where the wide one ended
    assert res.method == "mafreei2p-edge+wide+edge+refine" and res.wide is not None
    done = [d for d, _ in ticks]
    assert done == sorted(done) and ticks[-1][0] == ticks[-1][1]  # progress runs once through all of it

    plain = calibrate_frame(frame, T0, CalibrateConfig(method="auto", global_search=True, search="fine",
                                                       n_iterations=1, hypotheses=1))
    assert plain.wide is None and plain.method == "mafreei2p-edge+edge+refine" and len(seen) == 2


def test_auto_without_an_init_also_tries_the_default_start_and_keeps_the_better(rough, monkeypatch):
    """No guess: besides the global stage's path, the wide search from T_CAM_LIDAR_AXES (camera along LiDAR +x); the
    result the edge scorer rates best (self-score) is kept and says which it was."""
    from calib_app.calibrate import T_CAM_LIDAR_AXES, calibrate_frame
    from calib_app.geometry.se3 import apply, invert
    from calib_app.retrieval.frames import Frame

    frame, T_gt, scorer, _, _ = rough
    # the same scene seen from a LiDAR mounted as the default start assumes, 5 deg / 25 cm off it
    offset = np.array([[np.radians(2), np.radians(-4), np.radians(3), 0.15, -0.1, 0.2]])
    T_new = offsets_to_T(offset)[0] @ T_CAM_LIDAR_AXES
    points = apply(invert(T_new) @ T_gt, np.asarray(frame.points, dtype=np.float64)).astype(np.float32)
    seen = Frame(points=points, image=frame.image, camera=frame.camera, intensity=frame.intensity)
    starts = []

    def spy(scorer, prepared, T_init, config=WideConfig(), progress=None):
        starts.append(np.array(T_init))
        return wide_search(scorer, prepared, T_init, SMALL, progress=progress)

    monkeypatch.setattr("calib_app.calibrate.stage.wide_search", spy)
    ticks = []
    res = calibrate_frame(seen, None, CalibrateConfig(method="auto", n_iterations=1, hypotheses=1, heading_flip=False),
                          progress=lambda d, n: ticks.append((d, n)))
    assert len(starts) == 2 and np.array_equal(starts[1], T_CAM_LIDAR_AXES)  # the global path's, then the start's
    choice = res.start_choice
    s = choice["edge_self_scores"]
    assert choice["kept"] == ("start" if s["start"] > s["global"] else "global")
    # one coarse global level (n_iterations=1) is lost here; the start's path (its plan cut to one level too)
    # moves from 5 deg / 28 cm towards the truth
    assert rte_m(np.array(choice["other_T_cam_lidar"]), T_new) > 1.0 and choice["kept"] == "start"
    assert rre_geodesic_deg(T_CAM_LIDAR_AXES, T_new) > 4.5 and rte_m(T_CAM_LIDAR_AXES, T_new) > 0.25
    assert rre_geodesic_deg(res.T_cam_lidar, T_new) < 1.0 and rte_m(res.T_cam_lidar, T_new) < 0.15
    assert res.T_init is None and np.array_equal(res.T_start, T_CAM_LIDAR_AXES)
    done = [d for d, _ in ticks]
    assert done == sorted(done) and ticks[-1][0] == ticks[-1][1]  # one progress bar through both paths
    plain = calibrate_frame(seen, None, CalibrateConfig(method="auto", n_iterations=1, hypotheses=1,
                                                        start_hypothesis=False, heading_flip=False))
    assert plain.start_choice is None and len(starts) == 3


def test_the_default_grid_is_wider_after_a_global_stage(rough, monkeypatch):
    """Without wide_config, the search after a global stage gets after_global_config()'s 5^3 grid over +-0.825 m;
    around a user's rough guess the module default's 5^3 over +-0.55 m (the spy runs the small grid for speed)."""
    from calib_app.calibrate import calibrate_frame
    from calib_app.edges.wide import after_global_config

    frame, _, _, _, T0 = rough
    configs = []

    def spy(scorer, prepared, T_init, config=WideConfig(), progress=None):
        configs.append(config)
        return wide_search(scorer, prepared, T_init, SMALL)

    monkeypatch.setattr("calib_app.calibrate.stage.wide_search", spy)
    calibrate_frame(frame, T0, CalibrateConfig(method="auto", global_search=True, n_iterations=1, hypotheses=1,
                                               heading_flip=False))
    calibrate_frame(frame, T0, CalibrateConfig(method="edge", search="wide", n_iterations=1))
    assert configs == [after_global_config(), WideConfig()]
    assert (configs[0].trans_counts, configs[0].trans_range_m) == (5, 0.825)
    assert configs[0].trans_range_m > WideConfig().trans_range_m  # wider than around a user's guess


def test_auto_with_a_global_stage_also_tries_the_camera_turned_round(rough, monkeypatch):
    """After the global path (global stage, wide search, edge plan) auto runs the wide search and the edge plan from
    its result turned 180 deg about the camera's y axis, and keeps the one the edge scorer rates best."""
    import calib_app.calibrate as calibrate_module
    from calib_app.calibrate import calibrate_frame, turned_round
    from calib_app.retrieval.schedule import Level, Schedule

    _, T_gt, _, _, _ = rough
    frame, _ = toy_frame(full_circle=True)  # the scan covers the scene behind too
    # a start the wide search recovers and within 4 deg of the truth (a global result's fine stages may not turn
    # the camera further: calibrate's guard)
    T0 = offsets_to_T(np.array([[np.radians(1.5), np.radians(-2), np.radians(1.5), 0.25, -0.2, 0.3]]))[0] @ T_gt
    starts = []

    def spy(scorer, prepared, T_init, config=WideConfig(), progress=None):
        starts.append(np.array(T_init))
        return wide_search(scorer, prepared, T_init, SMALL, progress=progress)

    plan = calibrate_module.plan_stages

    def global_stage_stays(*args, **kwargs):  # the global stage keeps its start: where the path ends is set here
        stages = plan(*args, **kwargs)
        still = Schedule(name="still", levels=(Level(), Level()))
        return [dataclasses.replace(s, schedule=still) if s.role == "global" else s for s in stages]

    monkeypatch.setattr("calib_app.calibrate.stage.wide_search", spy)
    monkeypatch.setattr("calib_app.calibrate.once.plan_stages", global_stage_stays)
    for T_start, kept in ((T0, "found"), (turned_round(T0), "turned")):
        starts.clear()
        ticks = []
        res = calibrate_frame(frame, T_start, CalibrateConfig(method="auto", global_search=True, n_iterations=1,
                                                              hypotheses=1), progress=lambda d, n: ticks.append((d, n)))
        choice = res.heading_choice
        assert choice["kept"] == kept and len(starts) == 2
        s = choice["edge_self_scores"]
        assert s[kept] > s[{"found": "turned", "turned": "found"}[kept]]
        # the second path starts from the first one's result turned round: same centre, looking the other way
        found = res.T_cam_lidar if kept == "found" else np.array(choice["other_T_cam_lidar"])
        np.testing.assert_allclose(starts[1], turned_round(found), atol=1e-12)
        centre = lambda T: -T[:3, :3].T @ T[:3, 3]  # noqa: E731
        np.testing.assert_allclose(centre(starts[1]), centre(found), atol=1e-9)
        assert rre_geodesic_deg(starts[1], found) == pytest.approx(180.0, abs=1e-6)
        assert rre_geodesic_deg(res.T_cam_lidar, T_gt) < 1.0 and rte_m(res.T_cam_lidar, T_gt) < 0.1
        np.testing.assert_array_equal(res.T_init, T_start)
        np.testing.assert_array_equal(res.T_start, T_start)
        # a kept turned path begins with the global stage it was turned from: as many iterations as the found path
        assert [r.stage.role for r in res.stages] == ["global", "fine"] and res.iteration_poses().shape == (2, 4, 4)
        if kept == "turned":
            np.testing.assert_allclose(res.T_guard, turned_round(found), atol=1e-12)  # the turned path's reference
            assert res.method == "mafreei2p-edge+wide+edge+refine"
        done = [d for d, _ in ticks]
        assert done == sorted(done) and ticks[-1][0] == ticks[-1][1]  # one progress bar through both paths
    # without a wide search there is no second path
    plain = calibrate_frame(frame, T0, CalibrateConfig(method="auto", global_search=True, search="fine",
                                                       n_iterations=1, hypotheses=1))
    assert plain.heading_choice is None and len(starts) == 2
    # a scan of the view ahead only (a forward-looking LiDAR): behind, the scores are flat; the found path is kept
    ahead, _, _, _, _ = rough
    res = calibrate_frame(ahead, T0, CalibrateConfig(method="auto", global_search=True, n_iterations=1, hypotheses=1))
    assert res.heading_choice == {"kept": "found", "edge_self_scores": None, "other_T_cam_lidar": None}
    assert rre_geodesic_deg(res.T_cam_lidar, T_gt) < 1.0 and len(starts) == 4


def test_keep_better_heading_keeps_the_pose_whose_outlines_lie_on_image_edges(rough):
    from calib_app.calibrate import CalibrationResult, keep_better_heading, turned_round

    frame, T_gt, _, _, _ = rough

    def result(T, seconds):
        return CalibrationResult(T_cam_lidar=T, T_start=T, T_init=T, score=0.0, start_score=0.0, reverted=False,
                                 stages=[], timings={"total_s": seconds})

    wrong = turned_round(T_gt)
    kept = keep_better_heading(frame, result(wrong, 1.0), result(T_gt, 2.0))  # the global path ended turned round
    assert kept.heading_choice["kept"] == "turned" and np.array_equal(kept.T_cam_lidar, T_gt)
    np.testing.assert_array_equal(kept.T_init, wrong)  # the caller's T_init, not the second path's start
    np.testing.assert_array_equal(kept.heading_choice["other_T_cam_lidar"], wrong)
    assert kept.timings["total_s"] == 3.0
    kept = keep_better_heading(frame, result(T_gt, 1.0), result(wrong, 2.0))
    assert kept.heading_choice["kept"] == "found" and np.array_equal(kept.T_cam_lidar, T_gt)
    s = kept.heading_choice["edge_self_scores"]
    assert s["found"] > s["turned"]
