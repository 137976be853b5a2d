"""Sweep de-skew: the time model, the point motion, and picking the ego speed by the edge score."""

import numpy as np
import pytest

from calib_app.calibrate.config import CalibrateConfig
from calib_app.cli import main
from calib_app.edges.pick import pick_by_edge_score
from calib_app.edges.scorer import EdgeScorer
from calib_app.io.deskew import AUTO_SPEEDS_MPS, deskew, parse_frame_speeds, parse_speeds, sweep_time_offsets
from calib_app.retrieval.frames import Frame, deskewed_frame, deskewed_frames


def test_time_offsets_follow_the_spin():
    p = np.array([[10.0, 0.0, 0.0], [0.0, 10.0, 0.0], [0.0, -10.0, 0.0], [-10.0, 1e-9, 0.0]])  # ahead, left, right
    cw = sweep_time_offsets(p, 10.0, clockwise=True)
    np.testing.assert_allclose(cw[:3], [0.0, -0.025, 0.025], atol=1e-12)  # clockwise: the left is swept first
    np.testing.assert_allclose(sweep_time_offsets(p, 10.0, clockwise=False)[:3], [0.0, 0.025, -0.025], atol=1e-12)
    assert abs(cw[3]) == pytest.approx(0.05)  # straight behind: half a sweep away
    with pytest.raises(ValueError):
        sweep_time_offsets(p, 0.0)


def test_deskew_moves_points_along_the_travel_direction():
    p = np.array([[10.0, 0.0, 1.0], [0.0, 10.0, -1.0], [0.0, -10.0, 0.5]], np.float32)
    q = deskew(p, 8.0)  # 8 m/s forward, 10 Hz clockwise
    np.testing.assert_allclose(q[:, 0] - p[:, 0], [0.0, 8.0 * -0.025, 8.0 * 0.025], atol=1e-6)
    np.testing.assert_array_equal(q[:, 1:], p[:, 1:])
    np.testing.assert_array_equal(deskew(p, 0.0), p)


def test_parse_speeds():
    assert parse_speeds(None) == (0.0,) and parse_speeds("0") == (0.0,) and parse_speeds("7.5") == (7.5,)
    assert parse_speeds("auto") == AUTO_SPEEDS_MPS
    for bad in ("fast", "nan", "100"):
        with pytest.raises(ValueError):
            parse_speeds(bad)


def test_parse_frame_speeds_gives_one_setting_with_a_speed_per_frame():
    assert parse_frame_speeds("9", 2) == (9.0,) and parse_frame_speeds("auto", 3) == AUTO_SPEEDS_MPS
    assert parse_frame_speeds("9, 7.5", 2) == ((9.0, 7.5),) and parse_frame_speeds(None, 2) == (0.0,)
    for bad, n in (("9,7.5", 1), ("1,2,3", 2), ("auto,3", 2), ("3,nan", 2)):
        with pytest.raises(ValueError):
            parse_frame_speeds(bad, n)


def test_deskewed_frames_moves_each_frame_by_its_own_speed():
    from calib_app.geometry.camera import PinholeCamera
    from calib_app.retrieval.frames import MultiFrame

    rng = np.random.default_rng(0)
    camera = PinholeCamera(6, 4, np.array([[5.0, 0, 3], [0, 5.0, 2], [0, 0, 1]]))
    f = Frame(points=rng.normal(size=(50, 3)).astype(np.float32) * 10, image=np.zeros((4, 6, 3), np.uint8),
              camera=camera)
    both = deskewed_frames(MultiFrame((f, f)), (0.0, 6.0))
    np.testing.assert_array_equal(both.frames[0].points, f.points)
    np.testing.assert_array_equal(both.frames[1].points, deskew(f.points, 6.0))
    alike = deskewed_frames(MultiFrame((f, f)), 6.0)
    assert all(np.array_equal(g.points, deskew(f.points, 6.0)) for g in alike.frames)
    np.testing.assert_array_equal(deskewed_frames(f, (6.0,)).points, deskew(f.points, 6.0))
    with pytest.raises(ValueError, match="2 speeds for 1 frame"):
        deskewed_frames(f, (1.0, 2.0))


@pytest.fixture(scope="module")
def skewed_demo():
    from calib_app.synth.generate import make_demo_frame

    f = make_demo_frame(seed=0)
    # what a rig driving at 9 m/s would have measured: the inverse of deskew
    measured = deskew(f.points, -9.0)
    return Frame(points=measured, image=f.image, camera=f.camera, intensity=f.intensity), f.T_cam_lidar


def test_the_edge_score_picks_the_speed_that_undoes_the_skew(skewed_demo):
    frame, T_gt = skewed_demo
    scorer = EdgeScorer()
    speeds = (0.0, 9.0, 18.0)
    prepared = [scorer.prepare(deskewed_frame(frame, v)) for v in speeds]
    best, scores = pick_by_edge_score(scorer, [(p, T_gt) for p in prepared])
    assert speeds[best] == 9.0, scores
    assert scores[1] > scores[0] + 0.01


def test_cli_rejects_a_bad_ego_speed(tmp_path, capsys):
    rc = main(["calibrate", "--cloud", str(tmp_path / "c.bin"), "--image", str(tmp_path / "i.png"), "--intrinsics",
               str(tmp_path / "k.txt"), "--out", str(tmp_path / "o.yaml"), "--ego-speed", "fast"])
    assert rc == 2
    err = capsys.readouterr().err
    assert "--ego-speed" in err and "fast" in err and "Traceback" not in err
    assert not (tmp_path / "o.yaml").exists()


def test_calibrate_moving_keeps_the_best_speed_and_reports_it(skewed_demo):
    from calib_app.calibrate import calibrate_moving
    from calib_app.geometry.metrics import rte_m

    frame, T_gt = skewed_demo
    T_init = T_gt.copy()
    T_init[:3, 3] += [0.03, -0.02, 0.04]
    res = calibrate_moving(frame, T_init, speeds=(0.0, 9.0), config=CalibrateConfig(method="edge"))
    assert res.ego_speed_mps == 9.0 and set(res.ego_speed_scores) == {"0.0", "9.0"}
    assert res.to_json()["ego_speed_mps"] == 9.0
    assert rte_m(res.T_cam_lidar, T_gt) < rte_m(T_init, T_gt)
