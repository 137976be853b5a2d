"""calib_app.calibrate and ``calib-app calibrate``: stage plans, the network's view, end-to-end runs on a synthetic
frame (files in, calibration YAML / trace / JSON out), the never-worse guard, and bad inputs (exit 2, nothing
written).

End-to-end runs that must *recover* the truth use a stand-in scorer registered as ``edge`` (minus the mean 3-D
distance of the scan's points to where the true extrinsic puts them): it isolates the job's wiring (files, frames,
starting poses, schedules, composition of stages, outputs) from the quality of the training-free scorer, which its
own tests and the KITTI study measure. The real edge and learned scorers run through the same command below.
"""

from __future__ import annotations

import argparse
import json
import textwrap
from pathlib import Path

import numpy as np
import pytest
import torch

from calib_app.calibrate import (
    T_CAM_LIDAR_AXES,
    PointsInStartFrame,
    default_fine_schedule,
    default_search,
    learned_frame,
    plan_stages,
    undistorted_image,
)
from calib_app.calibrate.config import CalibrateConfig
from calib_app.cli import main
from calib_app.edges import scorer as _registers_edge  # noqa: F401  the real "edge" first, so that the
from calib_app.errors import InputError
from calib_app.geometry.camera import PinholeCamera
from calib_app.geometry.metrics import rre_geodesic_deg, rte_m
from calib_app.geometry.se3 import T_from_xyz_rpy, apply, invert, make_T, rot_z
from calib_app.io.calibration import read_calibration
from calib_app.io.clouds import Cloud, write_cloud
from calib_app.io.images import write_image
from calib_app.retrieval import scorers as scorer_registry  # stand-ins patched over it below are not replaced
from calib_app.retrieval.tail_consensus import end_spread, mean_pose
from calib_app.retrieval.trace import Trace

YAW = np.radians(100.0)  # the synthetic LiDAR is mounted turned by 100 deg about its z axis


# --------------------------------------------------------------------------------------------------------- inputs
def _camera_info(cam: PinholeCamera) -> str:
    K = cam.K.reshape(-1).tolist()
    return textwrap.dedent(f"""\
        image_width: {cam.width}
        image_height: {cam.height}
        camera_matrix: {{rows: 3, cols: 3, data: {K}}}
        distortion_model: plumb_bob
        distortion_coefficients: {{rows: 1, cols: 5, data: [0, 0, 0, 0, 0]}}
        """)


def _matrix_text(T: np.ndarray) -> str:
    return "\n".join(" ".join(repr(float(x)) for x in row) for row in T) + "\n"


@pytest.fixture(scope="module")
def synth(tmp_path_factory) -> dict:
    """One simulated frame (calib_app.synth, half KITTI size, every other LiDAR column) written as files, with the
    LiDAR turned by YAW about its z axis (so a global search has something to find)."""
    from calib_app.synth.generate import make_demo_frame
    from calib_app.synth.sensors import CAMERAS, LIDARS

    d = tmp_path_factory.mktemp("synth")
    f = make_demo_frame(0, lidar=LIDARS["hdl64"].reduced(1, 2), camera=CAMERAS["kitti"].resized(620, 188))
    R = make_T(rot_z(YAW), np.zeros(3))  # p_old = R p_new
    points = apply(invert(R), f.points).astype(np.float32)
    T_true = f.T_cam_lidar @ R
    write_cloud(d / "scan.bin", Cloud(points, f.intensity))
    write_image(d / "image.png", f.image)
    (d / "camera_info.yaml").write_text(_camera_info(f.camera))
    rng = np.random.default_rng(7)
    T_init = T_from_xyz_rpy(rng.uniform(-0.05, 0.05, 3), np.radians(rng.uniform(-2, 2, 3))) @ T_true
    (d / "init.txt").write_text(_matrix_text(T_init))
    return {"dir": d, "cloud": d / "scan.bin", "image": d / "image.png", "intrinsics": d / "camera_info.yaml",
            "init": d / "init.txt", "T_true": T_true, "T_init": T_init, "points": points, "camera": f.camera}


def _argv(s: dict, out: Path, *extra: str, init: bool = True) -> list[str]:
    argv = ["calibrate", "--cloud", str(s["cloud"]), "--image", str(s["image"]), "--intrinsics", str(s["intrinsics"]),
            "--out", str(out)]
    if init:
        argv += ["--init", str(s["init"])]
    return argv + list(extra)


class TruthDistance:
    """Stand-in scorer: minus the mean distance (m) between T_cand p and T_true p over a subset of the scan."""

    name = "edge"

    def __init__(self, T_true: np.ndarray):
        self.T_true = T_true

    def prepare(self, frame):
        p = np.asarray(frame.points[::40], dtype=np.float64)
        return p, apply(self.T_true, p)

    def score(self, prepared, T_cand, level=None):
        p, target = prepared
        return -np.linalg.norm(apply(np.asarray(T_cand), p) - target, axis=-1).mean(axis=-1)


@pytest.fixture
def truth_scorer(synth, monkeypatch):
    monkeypatch.setitem(scorer_registry._REGISTRY, "edge", lambda **kw: TruthDistance(synth["T_true"]))


@pytest.fixture
def no_shipped_checkpoint(monkeypatch, tmp_path):
    monkeypatch.setattr("calib_app.calibrate.inputs.SHIPPED_CHECKPOINT", tmp_path / "absent" / "mafree_small_real.pt")


# ---------------------------------------------------------------------------------------------------------- plans
def test_plans_follow_the_method_table():
    def names(method, has_init, has_model):
        return [(s.scorer, s.schedule.name, s.role) for s in plan_stages(method, has_init, has_model)]

    edge_fine = default_fine_schedule("edge").name  # the edge scorer's own plan when it has one
    assert names("auto", False, True) == [("learned", "paper", "global"), ("edge", edge_fine, "fine")]
    assert names("auto", False, False) == [("edge", "paper", "global"), ("edge", edge_fine, "fine")]
    assert names("auto", True, True) == [("edge", edge_fine, "fine")]
    assert default_search("auto", has_init=False) == "wide"  # the global stage leaves ~0.6 m: the wide basin
    assert [default_search(m, h) for m, h in [("auto", True), ("edge", False), ("learned", False)]] == ["fine"] * 3
    # a guess and several frames: the coupled search (one frame pins the translation too weakly for it)
    assert default_search("auto", True, n_frames=4) == "coupled" and default_search("edge", True, 4) == "fine"
    assert default_search("auto", False, n_frames=4) == "wide"
    assert names("edge", True, False) == [("edge", edge_fine, "fine")]
    assert names("edge", False, False) == [("edge", "paper", "global")]
    assert names("learned", True, True) == [("learned", "fine", "fine")]
    assert names("distance", False, True) == [("distance", "paper", "global")]
    assert [s.schedule.name for s in plan_stages("auto", False, True, "fine")] == ["paper", "fine"]
    assert [s.schedule.name for s in plan_stages("edge", True, False, "paper")] == ["paper"]


def test_the_fine_stage_takes_the_edge_methods_own_schedule():
    from calib_app.edges.scorer import fine_schedule

    assert default_fine_schedule("edge").name == fine_schedule().name == "edge-fine"
    assert default_fine_schedule("edge").n_iterations == fine_schedule().n_iterations
    assert default_fine_schedule("learned").name == "fine"  # the engine's 6-DoF fine schedule
    with pytest.raises(InputError, match="unknown --method 'magic'"):
        plan_stages("magic", True, True)
    with pytest.raises(InputError, match="needs a model checkpoint"):
        plan_stages("learned", True, False)


def test_global_start_looks_along_lidar_x_with_z_up():
    p_cam = apply(T_CAM_LIDAR_AXES, np.array([[10.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]))
    assert np.allclose(p_cam, [[0, 0, 10], [-1, 0, 0], [0, -1, 0]])  # forward, left -> -x, up -> -y


# ------------------------------------------------------------------------------------------------- network's view
def test_learned_frame_matches_the_protocol_sizes_and_undistorts():
    from calib_app.data.protocol import protocol_config
    from calib_app.retrieval.frames import Frame

    rng = np.random.default_rng(0)
    K = np.array([[500.0, 0, 511.5], [0, 500.0, 159.5], [0, 0, 1]])
    cam = PinholeCamera(1024, 320, K, "plumb_bob", [-0.2, 0.05, 0, 0, 0])
    image = rng.integers(0, 255, (320, 1024, 3), dtype=np.uint8)
    frame = Frame(rng.uniform(-20, 20, (5000, 3)).astype(np.float32), image, cam, rng.uniform(0, 1, 5000))
    data = protocol_config("paper", "small", num_points=3000)
    view = learned_frame(frame, data)
    assert view.image.shape == (80, 256, 3) and (view.camera.width, view.camera.height) == (256, 80)
    assert not view.camera.is_distorted and np.allclose(view.camera.K[0, 0], 125.0)
    assert view.points.shape == (3000, 3) and view.intensity.shape == (3000,)
    und, ucam = undistorted_image(image, cam)
    assert not ucam.is_distorted and np.array_equal(ucam.K, K) and not np.array_equal(und, image)
    same, scam = undistorted_image(image, ucam)
    assert same is image and scam is ucam


def test_points_reach_the_network_in_the_start_camera_frame():
    seen = {}

    def features(image, points):
        seen["points"] = points
        return {}

    T = T_from_xyz_rpy(np.array([0.1, -0.2, 0.3]), np.radians([5.0, -3.0, 90.0]))
    p = torch.tensor([[1.0, 2.0, 3.0], [-4.0, 0.5, 10.0]])
    PointsInStartFrame(features, T)(torch.zeros(1, 3, 16, 16), p)
    assert np.allclose(seen["points"].numpy(), apply(T, p.numpy()), atol=1e-5)
    assert seen["points"].dtype == torch.float32


def test_fine_stages_level_the_points_the_network_reads():
    """A start guess tilted 8 deg: with ``level`` the network reads a level ground (its height along camera y the
    same everywhere), and the distances between points are kept; without it the ground slopes by metres."""
    seen = {}

    def features(image, points):
        seen["points"] = points.numpy().astype(np.float64)
        return {}

    rng = np.random.default_rng(0)
    # LiDAR frame (x forward, z up): ground 1.7 m below the sensor and a wall
    ground = np.column_stack([rng.uniform(2, 40, 3000), rng.uniform(-15, 15, 3000), np.full(3000, -1.7)])
    wall = np.column_stack([rng.uniform(2, 40, 2000), np.full(2000, 6.0), rng.uniform(-1.7, 4, 2000)])
    p = torch.tensor(np.vstack([ground, wall]), dtype=torch.float32)
    T_tilted = T_from_xyz_rpy(np.array([0.1, -0.2, 0.3]), np.radians([8.0, 0.0, 0.0])) @ T_CAM_LIDAR_AXES
    image = torch.zeros(1, 3, 16, 16)
    PointsInStartFrame(features, T_tilted)(image, p)
    assert np.ptp(seen["points"][:3000, 1]) > 4.0  # 8 deg over 38 m of ground
    PointsInStartFrame(features, T_tilted, level=True)(image, p)
    q = seen["points"]
    assert np.ptp(q[:3000, 1]) < 0.05
    start = apply(T_tilted, p.numpy().astype(np.float64))
    np.testing.assert_allclose(np.linalg.norm(q[:50] - q[50:100], axis=1),
                               np.linalg.norm(start[:50] - start[50:100], axis=1), atol=1e-3)


# --------------------------------------------------------------------------------------------------- end to end
def test_fine_retrieval_recovers_a_small_perturbation(synth, truth_scorer, tmp_path, capsys):
    out = tmp_path / "new" / "dir" / "calib.yaml"  # parent folders are created
    trace = tmp_path / "run" / "trace.npz"
    assert main(_argv(synth, out, "--method", "edge", "--schedule", "fine", "--trace", str(trace), "--json")) == 0
    res = json.loads(capsys.readouterr().out)
    T = np.array(res["T_cam_lidar"])
    T_true, T_init = synth["T_true"], synth["T_init"]
    assert rre_geodesic_deg(T_init, T_true) > 1.0 and rte_m(T_init, T_true) > 0.03
    assert rre_geodesic_deg(T, T_true) < 0.1 and rte_m(T, T_true) < 0.005
    assert res["method"] == "mafreei2p-edge" and res["iterations"] == 9 and not res["reverted"]
    assert res["score"] >= res["start_score"] and np.allclose(res["T_init"], T_init)
    assert res["paths"]["out"] == str(out) and res["paths"]["trace"] == str(trace)
    assert res["stages"] == [{"scorer": "edge", "role": "fine", "schedule": "fine",
                              "iterations": [0, 9], "seconds": res["stages"][0]["seconds"],
                              "guard": res["stages"][0]["guard"]}]
    assert set(res["timings"]) >= {"prepare_s", "retrieve_s", "total_s"}
    cal = read_calibration(out)
    assert np.array_equal(cal.T_cam_lidar, T) and cal.method == "mafreei2p-edge" and cal.score == res["score"]
    assert cal.provenance["inputs"] == {"cloud": str(synth["cloud"]), "image": str(synth["image"]),
                                        "intrinsics": str(synth["intrinsics"]), "init": str(synth["init"])}
    assert cal.camera.width == 620 and np.allclose(cal.camera.K, synth["camera"].K)
    tr = Trace.load(trace)
    assert tr.n_iterations == 9 and np.array_equal(tr.T_final, T) and np.allclose(tr.T_init, T_init)
    summary = json.loads(trace.with_suffix(".json").read_text())
    assert summary["stages"][0]["iterations"] == [0, 9] and summary["n_iterations"] == 9
    assert sorted(p.name for p in trace.parent.iterdir()) == ["trace.json", "trace.npz"]  # no temp files left


@pytest.mark.slow
def test_auto_without_init_runs_global_then_fine_into_one_trace(synth, truth_scorer, no_shipped_checkpoint,
                                                                  tmp_path, capsys):
    out, trace = tmp_path / "calib.yaml", tmp_path / "trace.npz"
    argv = _argv(synth, out, "--trace", str(trace), "--schedule", "fine", "--search", "fine", init=False)
    assert main(argv) == 0  # (--search fine: the stages alone; the default adds the wide search, test_wide.py)
    text = capsys.readouterr().out
    assert "edge paper (9 it), edge fine (9 it)" in text and f"wrote {trace}" in text
    cal = read_calibration(out)
    T_true = synth["T_true"]
    assert rre_geodesic_deg(T_CAM_LIDAR_AXES, T_true) > 90  # the start is far off
    assert rre_geodesic_deg(cal.T_cam_lidar, T_true) < 0.1 and rte_m(cal.T_cam_lidar, T_true) < 0.005
    assert cal.method == "mafreei2p-edge+edge" and "init" not in cal.provenance["inputs"]
    assert [s["schedule"] for s in cal.provenance["stages"]] == ["paper", "fine"]
    tr = Trace.load(trace)
    assert tr.n_iterations == 18 and tr.schedule.name == "paper+fine" and tr.method == "edge+edge"
    assert np.array_equal(tr.T_init, T_CAM_LIDAR_AXES) and np.array_equal(tr.T_final, cal.T_cam_lidar)
    assert tr.iterations[9].level.rot_counts == (3, 3, 3)  # the fine stage starts at iteration 9
    # ... from the global stage's tail consensus: the mean of its end and 6 reruns of its last levels, near its end
    assert cal.provenance["stages"][0]["tail_restarts"] == 6 and "tail_restarts" not in cal.provenance["stages"][1]
    assert cal.provenance["stages"][0]["tail_from_level"] == 4
    assert cal.provenance["stages"][0]["tail_spread_m"] == pytest.approx(end_spread(np.array(tr.consensus["ends"])))
    assert rte_m(tr.iterations[9].T_center, tr.iterations[8].T_chosen) < 0.2
    cons = tr.consensus  # the merged, saved trace keeps it, placed after the global stage's 9 iterations
    assert cons["after_iteration"] == 9 and len(cons["ends"]) == 7
    np.testing.assert_allclose(tr.iterations[9].T_center, mean_pose(np.array(cons["ends"])), atol=1e-9)


@pytest.mark.slow
def test_auto_without_init_over_several_frames_finds_a_start_on_the_first_then_uses_all(
        synth, truth_scorer, no_shipped_checkpoint, tmp_path, capsys):
    out = tmp_path / "calib.yaml"
    argv = ["calibrate", "--cloud", str(synth["cloud"]), str(synth["cloud"]), "--image", str(synth["image"]),
            str(synth["image"]), "--intrinsics", str(synth["intrinsics"]), "--search", "fine", "--restarts", "0",
            "--guard-steps", "0", "--out", str(out)]
    assert main(argv) == 0
    err = capsys.readouterr().err
    assert "without --init, the start was found on the first frame" in err
    cal = read_calibration(out)
    T_true = synth["T_true"]
    fs = cal.provenance["found_start"]
    found = np.array(fs["T_cam_lidar"])
    assert fs["frame"] == 0 and "edge" in fs["method"]
    assert rre_geodesic_deg(T_CAM_LIDAR_AXES, T_true) > 90 and rre_geodesic_deg(found, T_true) < 1.0
    # of its candidates the self-score over both frames keeps the first frame's result, not the default start
    assert fs["kept"] == "result" and fs["self_scores"]["result"] > fs["self_scores"]["default_start"]
    np.testing.assert_allclose(cal.provenance["T_start"], found)  # the several-frame path started there
    # the edge path over both frames (the real edge scorer) moved it nearer
    assert rre_geodesic_deg(cal.T_cam_lidar, T_true) < 0.3 and rte_m(cal.T_cam_lidar, T_true) < rte_m(found, T_true)
    assert cal.method.endswith("+refine") and not np.allclose(cal.T_cam_lidar, found)
    assert cal.provenance["inputs"]["cloud"] == [str(synth["cloud"])] * 2


def test_the_start_candidates_of_a_no_guess_run():
    from calib_app.calibrate import CalibrationResult
    from calib_app.calibrate.pipeline import start_candidates

    T = T_from_xyz_rpy(np.array([0.3, -0.1, 2.0]), np.radians([1.0, 2.0, 3.0])) @ T_CAM_LIDAR_AXES
    other = T_from_xyz_rpy(np.array([-1.0, 0.0, 0.5]), np.radians([0.0, 90.0, 0.0])) @ T_CAM_LIDAR_AXES
    res = CalibrationResult(T_cam_lidar=T, T_start=np.eye(4), T_init=None, score=1.0, start_score=0.0,
                            reverted=False, stages=[], start_choice={"kept": "global", "other_T_cam_lidar":
                                                                     other.tolist()})
    names, cands = start_candidates(res)
    assert names == ["result", "start_path", "result_at_origin", "start_path_at_origin", "default_start"]
    np.testing.assert_allclose(cands[0], T)
    np.testing.assert_allclose(cands[1], other)
    for k in (2, 3):  # the same rotation, the camera centre at the LiDAR origin
        np.testing.assert_allclose(cands[k][:3, :3], cands[k - 2][:3, :3])
        assert not cands[k][:3, 3].any()
    np.testing.assert_array_equal(cands[4], T_CAM_LIDAR_AXES)
    res.start_choice = None
    assert start_candidates(res)[0] == ["result", "result_at_origin", "default_start"]


class PrefersStartAtTheEnd:
    """Pulls towards a far pose during the search, but prefers the start at the last level: must be reverted."""

    name = "edge"

    def __init__(self, T_far, T_start):
        self.T_far, self.T_start = T_far, T_start

    def prepare(self, frame):
        return np.asarray(frame.points[::200], dtype=np.float64)

    def score(self, p, T_cand, level=None):
        last = level is not None and level.iteration == level.n_iterations - 1
        target = apply(self.T_start if last else self.T_far, p)
        return -np.linalg.norm(apply(np.asarray(T_cand), p) - target, axis=-1).mean(axis=-1)


def test_a_result_scoring_below_the_start_returns_the_start_and_says_so(synth, monkeypatch, tmp_path, capsys):
    T_far = T_from_xyz_rpy(np.array([0.2, 0.0, 0.0]), np.radians([0.0, 3.0, 0.0])) @ synth["T_init"]
    monkeypatch.setitem(scorer_registry._REGISTRY, "edge", lambda **kw: PrefersStartAtTheEnd(T_far, synth["T_init"]))
    out = tmp_path / "calib.yaml"
    assert main(_argv(synth, out, "--method", "edge", "--json")) == 0
    cap = capsys.readouterr()
    res = json.loads(cap.out)
    assert res["reverted"] and np.allclose(res["T_cam_lidar"], synth["T_init"], rtol=0, atol=1e-12)
    assert res["score"] == res["start_score"] and res["found_score"] < res["start_score"]
    assert "kept the starting T_cam_lidar" in cap.err
    cal = read_calibration(out)
    assert np.allclose(cal.T_cam_lidar, synth["T_init"]) and cal.provenance["reverted"] is True


def test_after_a_global_stage_the_guard_compares_with_its_result(synth, monkeypatch, no_shipped_checkpoint):
    """The edge scorer judges poses on the points visible from the guard's reference, so after a global stage the
    reference is that stage's result, not a start 90 deg away (a fine-only plan keeps the start)."""
    from calib_app.calibrate import calibrate_frame, load_inputs

    calls = []

    class Recording(TruthDistance):
        def score(self, prepared, T_cand, level=None):
            calls.append((np.array(T_cand), level))
            return super().score(prepared, T_cand, level)

    monkeypatch.setitem(scorer_registry._REGISTRY, "edge", lambda **kw: Recording(synth["T_true"]))
    frame = load_inputs(synth["cloud"], synth["image"], synth["intrinsics"]).frame()
    res = calibrate_frame(frame, None, CalibrateConfig(method="auto", search="fine", n_iterations=2, hypotheses=1,
                                                       refine=False))
    glob = res.stages[0].trace.T_final
    assert res.stages[0].stage.role == "global" and rre_geodesic_deg(glob, T_CAM_LIDAR_AXES) > 30
    T_cand, level = calls[-1]  # the guard's call: (result, reference) at the fine stage's last level
    assert T_cand.shape == (2, 4, 4) and np.array_equal(T_cand[0], res.T_cam_lidar)
    assert np.array_equal(T_cand[1], glob) and np.array_equal(level.T_center, glob)
    assert np.array_equal(res.T_guard, glob) and res.to_json()["T_guard"] == glob.tolist()
    fine = calibrate_frame(frame, synth["T_init"], CalibrateConfig(method="edge", n_iterations=2, refine=False))
    assert fine.T_guard is None and np.array_equal(calls[-1][0][1], synth["T_init"])


class GlobalThenElsewhere(TruthDistance):
    """Leads the global (paper-level) search to T_true and the fine stage to T_other."""

    def __init__(self, T_true, T_other):
        super().__init__(T_true)
        self.T_other = T_other

    def score(self, prepared, T_cand, level=None):
        p, _ = prepared
        target = self.T_true if level is not None and level.rot_range_deg[0] == 0 else self.T_other  # paper: yaw only
        return -np.linalg.norm(apply(np.asarray(T_cand), p) - apply(target, p), axis=-1).mean(axis=-1)


def test_fine_stages_that_turn_far_from_the_global_result_are_not_kept(synth, monkeypatch, no_shipped_checkpoint):
    import calib_app.calibrate as calibrate_module

    T_other = T_from_xyz_rpy(np.zeros(3), np.radians([0.0, 2.5, 0.0])) @ synth["T_true"]
    monkeypatch.setitem(scorer_registry._REGISTRY, "edge", lambda **kw: GlobalThenElsewhere(synth["T_true"], T_other))
    frame = calibrate_module.load_inputs(synth["cloud"], synth["image"], synth["intrinsics"]).frame()
    import calib_app.calibrate.guard as guard_module

    run = CalibrateConfig(method="auto", search="fine", hypotheses=1, refine=False)
    free = calibrate_module.calibrate_frame(frame, None, run)  # 2.5 deg is inside the 4 deg trust region
    assert not free.reverted and free.guard_note == "" and rre_geodesic_deg(free.T_cam_lidar, T_other) < 0.3
    monkeypatch.setattr(guard_module, "GLOBAL_TRUST_ROT_DEG", 1.0)
    held = calibrate_module.calibrate_frame(frame, None, run)
    assert held.reverted and np.array_equal(held.T_cam_lidar, held.T_guard)
    assert np.array_equal(held.T_guard, held.stages[0].trace.T_final)
    # (the paper schedule turns about yaw only, so the global result keeps the rig's small tilt: < 1 deg)
    assert rre_geodesic_deg(held.T_cam_lidar, synth["T_true"]) < 1.0 and "turned the camera 2." in held.guard_note


def test_flat_scores_fail_with_exit_1_and_write_nothing(synth, tmp_path, capsys):
    """The real edge scorer with the camera turned to face a side of the scan where no point lies: no signal."""
    d = tmp_path / "inputs"
    d.mkdir()
    front = synth["points"][apply(synth["T_true"], synth["points"])[:, 2] > 0]  # only points in front of the camera
    write_cloud(d / "front.bin", Cloud(front))
    backwards = make_T(np.diag([-1.0, 1.0, -1.0]), np.zeros(3)) @ synth["T_true"]  # 180 deg about camera y
    (d / "init.txt").write_text(_matrix_text(backwards))
    s = {**synth, "cloud": d / "front.bin", "init": d / "init.txt"}
    out = tmp_path / "out" / "calib.yaml"
    assert main(_argv(s, out, "--method", "edge", "--trace", str(tmp_path / "out" / "t.npz"))) == 1
    err = capsys.readouterr().err
    assert "failed: every candidate scored the same" in err and "nothing was written" in err
    assert not out.parent.exists()


def test_auto_with_init_runs_the_real_edge_scorer_and_refinement(synth, tmp_path, capsys):
    """The real training-free path (no accuracy asserted here: the KITTI study in docs/benchmarks.md measures it)."""
    import importlib.util

    out = tmp_path / "calib.yaml"
    assert main(_argv(synth, out, "--json")) == 0
    cap = capsys.readouterr()
    res = json.loads(cap.out)
    has_refine = importlib.util.find_spec("calib_app.edges.refine") is not None
    assert res["method"] == ("mafreei2p-edge+refine" if has_refine else "mafreei2p-edge")
    assert (res["refine"] is not None) == has_refine
    assert res["score"] >= res["start_score"] and res["stages"][0]["scorer"] == "edge"
    assert read_calibration(out).method == res["method"]
    rep = res["repeatability"]  # restarted refinements near the result (retrieval/repeatability.py)
    assert rep["restarts"] == 8 and len(rep["rot_deg"]) == 3 and len(rep["trans_m"]) == 3
    assert all(np.isfinite(rep["trans_m"])) and read_calibration(out).provenance["repeatability"] == rep
    assert bool(rep["loose_axes"]) == bool(res["note"]) and (res["note"] in cap.err)
    # the best-rated of the result and the restarts is kept, and it still passes the run's guard
    assert len(rep["self_scores"]) == 9 and 0 <= rep["kept"] <= 8
    assert rep["self_scores"][rep["kept"]] == max(rep["self_scores"]) or rep["kept"] == 0
    assert res["score"] >= res["start_score"]
    assert main(_argv(synth, out, "--json", "--restarts", "0")) == 0
    assert json.loads(capsys.readouterr().out)["repeatability"] is None


def test_several_frames_run_together_and_a_frame_twice_gives_the_frame_alone(synth, tmp_path, capsys):
    """Several --cloud/--image pairs: one extrinsic scored on all (retrieval.multi_frame). The same frame twice
    doubles every sum, which is exact, so the result is bit-identical to the frame alone."""
    one, two = tmp_path / "one.yaml", tmp_path / "two.yaml"
    assert main(_argv(synth, one, "--method", "edge")) == 0
    capsys.readouterr()
    pairs = ["--cloud", str(synth["cloud"]), str(synth["cloud"]), "--image", str(synth["image"]), str(synth["image"])]
    assert main(_argv(synth, two, "--method", "edge", "--ego-speed", "auto", "--json", *pairs)) == 0
    assert json.loads(capsys.readouterr().out)["paths"]["cloud"] == [str(synth["cloud"])] * 2
    a, b = read_calibration(one), read_calibration(two)
    assert b.provenance["inputs"]["cloud"] == [str(synth["cloud"])] * 2
    assert b.provenance["inputs"]["image"] == [str(synth["image"])] * 2
    assert b.provenance["ego_speed_mps"] is not None and len(b.provenance["ego_speed_scores"]) == 5
    # with auto ego speed the chosen speed may differ; compare the static run exactly
    # the held-out guard holds out whole frames of several (tiles of one), so compare the plans without it
    assert main(_argv(synth, one, "--method", "edge", "--guard-steps", "0")) == 0
    a = read_calibration(one)
    assert main(_argv(synth, two, "--method", "edge", "--guard-steps", "0", *pairs)) == 0
    np.testing.assert_array_equal(read_calibration(two).T_cam_lidar, a.T_cam_lidar)
    assert not np.array_equal(a.T_cam_lidar, synth["T_init"])  # the run did move


def test_a_firing_order_pcd_with_its_ring_field_calibrates_as_the_bin(synth, tmp_path):
    """The frame's scan as a ROS driver writes it (column by column, a ring field): --method edge reads the rings
    from the field and ends where the ring-by-ring .bin does."""
    from calib_app.io.clouds import read_cloud
    from calib_app.io.rings import rings_from_scan_order

    c = read_cloud(synth["cloud"])
    rings = rings_from_scan_order(c.points)
    order = np.lexsort((rings, np.round(np.degrees(np.arctan2(c.points[:, 1], c.points[:, 0])) / 0.4)))
    pcd = write_cloud(tmp_path / "firing.pcd", Cloud(c.points[order], c.intensity[order], ring=rings[order]))
    a, b = tmp_path / "bin.yaml", tmp_path / "pcd.yaml"
    assert main(_argv(synth, a, "--method", "edge")) == 0
    assert main(_argv({**synth, "cloud": pcd}, b, "--method", "edge")) == 0
    Ta, Tb = read_calibration(a).T_cam_lidar, read_calibration(b).T_cam_lidar
    assert rre_geodesic_deg(Ta, Tb) < 1e-3 and rte_m(Ta, Tb) < 1e-4
    assert not np.allclose(Ta, synth["T_init"])


def test_an_unordered_cloud_without_rings_gets_a_note(synth, tmp_path, capsys, monkeypatch):
    import calib_app.io.rings as le
    from calib_app.io.clouds import read_cloud

    monkeypatch.setattr(le, "_noted", set())
    c = read_cloud(synth["cloud"])
    order = np.random.default_rng(0).permutation(len(c))
    path = write_cloud(tmp_path / "shuffled.npy", Cloud(c.points[order], c.intensity[order]))
    assert main(_argv({**synth, "cloud": path}, tmp_path / "out.yaml", "--method", "edge")) == 0
    notes = [line for line in capsys.readouterr().err.splitlines() if ": note: " in line]
    rings = [n for n in notes if n.startswith("calib-app calibrate: note: the cloud is neither in scan order")]
    assert len(rings) == 1 and all("neither in scan order" in n or "not pinned" in n for n in notes)  # + restarts


@pytest.fixture(scope="module")
def demo_full(tmp_path_factory) -> dict:
    """The simulator's demo frame 0 at full KITTI size, as files."""
    from calib_app.synth.generate import make_demo_frame

    d = tmp_path_factory.mktemp("demo_full")
    f = make_demo_frame(0)
    write_cloud(d / "scan.bin", Cloud(f.points, f.intensity))
    write_image(d / "image.png", f.image)
    (d / "camera_info.yaml").write_text(_camera_info(f.camera))
    return {"cloud": d / "scan.bin", "image": d / "image.png", "intrinsics": d / "camera_info.yaml",
            "T_true": f.T_cam_lidar}


@pytest.mark.slow
def test_wide_search_recovers_a_rough_guess_with_the_real_edge_scorer(demo_full, tmp_path, capsys):
    from calib_app.retrieval.sampling import offsets_to_T

    # a +-10 deg / +-0.5 m per-axis start drawn with seed (0, 0): 10.5 deg / 70 cm from the truth
    offsets = np.random.default_rng([0, 0]).uniform(-1.0, 1.0, (1, 6)) * np.array([np.radians(10.0)] * 3 + [0.5] * 3)
    rough = offsets_to_T(offsets)[0] @ demo_full["T_true"]
    assert rre_geodesic_deg(rough, demo_full["T_true"]) > 10.0 and rte_m(rough, demo_full["T_true"]) > 0.6
    (tmp_path / "rough.txt").write_text(_matrix_text(rough))
    out = tmp_path / "calib.yaml"
    argv = _argv(demo_full, out, "--search", "wide", "--method", "edge", "--json", init=False)
    assert main(argv + ["--init", str(tmp_path / "rough.txt")]) == 0
    res = json.loads(capsys.readouterr().out)
    assert res["method"] == "mafreei2p-wide+edge+refine" and res["wide"]["starts"] == 125
    cal = read_calibration(out)
    assert rre_geodesic_deg(cal.T_cam_lidar, demo_full["T_true"]) < 0.3
    assert rte_m(cal.T_cam_lidar, demo_full["T_true"]) < 0.03
    assert cal.provenance["wide"]["top_k"] == 5


@pytest.mark.slow
def test_learned_method_runs_from_a_checkpoint(synth, checkpoint, tmp_path, capsys):
    """A random small network: no accuracy expected, but the whole learned path runs and the guard holds."""
    sched = tmp_path / "two_levels.yaml"
    level = "- {{rot_range_deg: [{r}, {r}, {r}], rot_counts: [3, 3, 3], trans_range_m: [{t}, {t}, {t}], " \
            "trans_counts: [3, 3, 3]}}\n"
    sched.write_text("name: two\nlevels:\n" + level.format(r=2.0, t=0.1) + level.format(r=1.0, t=0.05))
    out = tmp_path / "calib.yaml"
    assert main(_argv(synth, out, "--method", "learned", "--checkpoint", str(checkpoint), "--schedule", str(sched),
                      "--json")) == 0
    captured = capsys.readouterr()
    res = json.loads(captured.out)
    assert "note: --method learned refines with the network" in captured.err  # a guess is better served by edge
    assert res["method"] == "mafreei2p-learned" and res["iterations"] == 2 and res["stages"][0]["schedule"] == "two"
    assert res["score"] >= res["start_score"]
    assert res["paths"]["checkpoint"] == str(checkpoint)
    assert read_calibration(out).provenance["inputs"]["checkpoint"] == str(checkpoint)


# ----------------------------------------------------------------------------------------------------- bad inputs
def _garbage(p: Path) -> None:
    p.write_bytes(b"not a torch file at all")


def _pickled_object(p: Path) -> None:
    torch.save({"format": "calib_app.mafree/1", "model": argparse.Namespace(a=1)}, p)  # weights_only refuses it


def _foreign_dict(p: Path) -> None:
    torch.save({"format": "someone-else/3", "weights": torch.zeros(2)}, p)


BAD = {  # name: (extra argv builder, file that must be named, problem text)
    "missing cloud": (lambda s, t: ["--cloud", str(t / "nope.bin")], "nope.bin", "no such file"),
    "unknown method": (lambda s, t: ["--method", "magic"], None, "unknown --method 'magic'"),
    "learned without checkpoint": (lambda s, t: ["--method", "learned"], None, "needs a model checkpoint"),
    "checkpoint missing": (lambda s, t: ["--method", "learned", "--checkpoint", str(t / "x.pt")], "x.pt",
                           "no such checkpoint file"),
    "checkpoint garbage": ("garbage", "bad.pt", "not a loadable torch checkpoint"),
    "checkpoint with objects": ("pickled", "bad.pt", "not a loadable torch checkpoint"),
    "checkpoint of another tool": ("foreign", "bad.pt", "not a MaFreeI2P checkpoint"),
    "schedule missing": (lambda s, t: ["--schedule", str(t / "s.yaml")], "s.yaml", "no such schedule file"),
    "schedule malformed": ("sched_yaml", "sched.yaml", "malformed YAML"),
    "schedule even counts": ("sched_even", "sched.yaml", "must be an odd integer"),
    "init not rigid": ("init_scaled", "init.txt", "T_cam_lidar is not a rigid transform"),
    "out not yaml": (lambda s, t: ["--out", str(t / "out" / "calib.txt")], "calib.txt", "--out must end in .yaml"),
    "out under a file": ("out_under_file", "calib.yaml", "is a file, not a folder"),
    "trace not npz": (lambda s, t: ["--trace", str(t / "out" / "trace.json")], "trace.json",
                      "--trace must end in .npz"),
    "wide search with a network": (lambda s, t: ["--search", "wide", "--method", "learned"], None,
                                   "--search wide refines a rough pose with the edge scorer"),
    "coupled search with a network": (lambda s, t: ["--search", "coupled", "--method", "learned"], None,
                                      "--search coupled brings a guess several degrees off"),
    "no hypotheses": (lambda s, t: ["--hypotheses", "0"], None, "--hypotheses: must be >= 1, got 0"),
    "negative tail restarts": (lambda s, t: ["--tail-restarts", "-1"], None, "--tail-restarts: must be >= 0, got -1"),
    "tail from level 0": (lambda s, t: ["--tail-from-level", "0"], None,
                          "--tail-from-level: must be >= 1 (level 0 is the global first look), got 0"),
    "three tail views": (lambda s, t: ["--tail-views", "3"], None, "--tail-views: must be 1, 2 or 4, got 3"),
    "one restart": (lambda s, t: ["--restarts", "1"], None, "--restarts: restarts must be 0 (off) or >= 2, got 1"),
    "ego speed not a speed": (lambda s, t: ["--ego-speed", "fast"], None, "--ego-speed: expected 'auto' or a speed"),
    "two clouds, one image": (lambda s, t: ["--cloud", str(s["cloud"]), str(s["cloud"])], None,
                              "give one --image per --cloud (got 2 clouds and 1 images)"),
    "two frames, learned": (lambda s, t: ["--cloud", str(s["cloud"]), str(s["cloud"]), "--image", str(s["image"]),
                                          str(s["image"]), "--method", "learned"], None,
                            "several frames are scored by the edge scorer only"),
    "second image missing": (lambda s, t: ["--cloud", str(s["cloud"]), str(s["cloud"]), "--image", str(s["image"]),
                                           str(t / "gone.png")], "gone.png", "no such file"),
}


def _bad_args(kind, s: dict, t: Path) -> list[str]:
    if callable(kind):
        return kind(s, t)
    if kind in ("garbage", "pickled", "foreign"):
        {"garbage": _garbage, "pickled": _pickled_object, "foreign": _foreign_dict}[kind](t / "bad.pt")
        return ["--method", "learned", "--checkpoint", str(t / "bad.pt")]
    if kind == "sched_yaml":
        (t / "sched.yaml").write_text("levels: [{rot_range_deg: [1, 2\n")
        return ["--schedule", str(t / "sched.yaml")]
    if kind == "sched_even":
        (t / "sched.yaml").write_text("levels:\n- {rot_range_deg: [1, 1, 1], rot_counts: [2, 3, 3]}\n")
        return ["--schedule", str(t / "sched.yaml")]
    if kind == "init_scaled":
        (t / "init.txt").write_text(_matrix_text(np.diag([2.0, 1.0, 1.0, 1.0])))
        return ["--init", str(t / "init.txt")]
    if kind == "out_under_file":
        (t / "file").write_text("x")
        return ["--out", str(t / "file" / "calib.yaml")]
    raise AssertionError(kind)


@pytest.mark.parametrize("case", list(BAD))
def test_bad_input_exits_2_with_one_line_and_writes_nothing(synth, no_shipped_checkpoint, tmp_path, capsys, case):
    kind, named, problem = BAD[case]
    out = tmp_path / "out" / "calib.yaml"
    argv = _argv(synth, out, "--trace", str(tmp_path / "out" / "trace.npz")) + _bad_args(kind, synth, tmp_path)
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1 and err.startswith("calib-app calibrate: error: "), err
    assert problem in err
    if named is not None:
        assert named in err.split(": error: ", 1)[1].split(": ")[0]  # the message starts with the file's path
    assert not (tmp_path / "out").exists()


def test_keep_best_restart_takes_a_better_end_only_when_the_guard_allows(synth, monkeypatch):
    """keep_best_restart on a run's result: the best self-score wins, unless the run's start guard refuses it."""
    import dataclasses

    import calib_app.calibrate as cal
    from calib_app.edges.repeatability import RepeatabilityConfig, repeatability
    from calib_app.retrieval.sampling import offsets_to_T

    inputs = cal.load_inputs(synth["cloud"], synth["image"], synth["intrinsics"], synth["init"])
    result = cal.calibrate_frame(inputs.frame(), inputs.T_init, CalibrateConfig(method="edge"))
    T_off = offsets_to_T(np.array([[0.0, 0.0, 0.0, 0.03, 0.0, 0.03]]))[0] @ result.T_cam_lidar
    result.T_cam_lidar = T_off  # as if the run had stopped 4 cm short
    rep = repeatability(*result.edge_state, T_off, RepeatabilityConfig())
    refused = dataclasses.replace(result)
    monkeypatch.setattr("calib_app.calibrate.restarts.start_guard", lambda *a, **k: (lambda T: False))
    cal.keep_best_restart(refused, rep)
    assert refused.repeatability["kept"] == 0 and np.array_equal(refused.T_cam_lidar, T_off)
    monkeypatch.undo()
    cal.keep_best_restart(result, rep)
    k = result.repeatability["kept"]
    assert k > 0 and np.array_equal(result.T_cam_lidar, rep.ends[k - 1])
    assert result.repeatability["self_scores"][k] > result.repeatability["self_scores"][0]


def test_a_learned_global_stage_spreads_its_tail_over_phase_views(synth, checkpoint):
    """tail_views=2 (GLOBAL_TAIL_VIEWS) wraps the network scorer in PhaseViewScorer: the reruns alternate with the
    shifted image, the stage summary and the trace say so, and the result differs from the one-view run (same
    starts, other scores)."""
    import calib_app.calibrate as cal

    inputs = cal.load_inputs(synth["cloud"], synth["image"], synth["intrinsics"], None)
    model = cal.load_learned_model(checkpoint)
    def run(views=None):
        tail = cal.TailSettings(restarts=2) if views is None else cal.TailSettings(restarts=2, views=views)
        return cal.calibrate_frame(inputs.frame(), None, CalibrateConfig(method="learned", hypotheses=1, tail=tail,
                                                                         refine=False), model)

    one = run(views=1)
    two = run()  # the default: 2 views
    assert cal.GLOBAL_TAIL_VIEWS == 2
    assert one.stage_summary()[0]["tail_views"] == 1 and two.stage_summary()[0]["tail_views"] == 2
    assert "views" not in one.stages[0].trace.consensus and two.stages[0].trace.consensus["views"] == 2
    ends1, ends2 = (np.array(r.stages[0].trace.consensus["ends"]) for r in (one, two))
    np.testing.assert_array_equal(ends1[0], ends2[0])  # the winning path read view 0 both times
    assert not np.allclose(ends1[1], ends2[1])  # rerun 1 read the shifted view
    with pytest.raises(InputError, match="--tail-views: must be 1, 2 or 4, got 3"):
        run(views=3)


def test_eval_on_a_kitti_object_frame_runs_calibrate_with_its_restarts(kitti_frame, tmp_path, capsys):
    """The perturbation study is ``calib-app eval --protocol calib`` on KITTI object-layout folders: calibrate's
    own function from seeded starts, calibrate's default restarts unless told."""
    folder = kitti_frame.cloud.parent.parent
    base = ["eval", "--protocol", "calib", "--data", str(folder), "--seeds", "1", "--levels", "2,10", "--no-progress"]
    assert main(base + ["--restarts", "0", "--out", str(tmp_path / "plan")]) == 0
    assert main(base + ["--out", str(tmp_path / "default")]) == 0
    (a,), (b,) = (json.loads((tmp_path / d / "calib_bench.json").read_text())["runs"] for d in ("plan", "default"))
    assert a["start_trans_cm"] == b["start_trans_cm"] > 0  # the same seeded start
    assert a["restarts"] == 0 and b["restarts"] == 8  # calibrate's default restarts ran
    assert not a["worse"] and not b["worse"] and b["guard"] in ("result", "rotation", "start")  # calibrate's guard
    capsys.readouterr()
    broken = tmp_path / "broken" / "000000"
    (broken / "calib").mkdir(parents=True)
    (broken / "calib" / "000000.txt").write_text(kitti_frame.calib.read_text())
    assert main(["eval", "--protocol", "calib", "--data", str(broken), "--no-progress"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "000000.png: missing" in err[0]


def test_several_frames_take_one_ego_speed_each(synth, tmp_path, capsys, monkeypatch):
    """--ego-speed 0,6 with two frames: the first frame's cloud as read, the second de-skewed for 6 m/s."""
    import calib_app.calibrate as cal
    from calib_app.io.deskew import deskew
    from calib_app.retrieval.frames import MultiFrame

    seen, real = [], cal.calibrate_frame
    monkeypatch.setattr("calib_app.calibrate.pipeline.calibrate_frame",
                        lambda frame, *a, **k: seen.append(frame) or real(frame, *a, **k))
    out = tmp_path / "two.yaml"
    pairs = ["--cloud", str(synth["cloud"]), str(synth["cloud"]), "--image", str(synth["image"]), str(synth["image"])]
    assert main(_argv(synth, out, "--method", "edge", "--ego-speed", "0, 6", "--restarts", "0", *pairs)) == 0
    assert "clouds de-skewed for 0, 6 m/s" in capsys.readouterr().out
    (frame,) = seen
    assert isinstance(frame, MultiFrame) and len(frame) == 2
    raw = frame.frames[0].points
    np.testing.assert_array_equal(frame.frames[1].points, deskew(raw, 6.0))
    assert not np.array_equal(frame.frames[1].points, raw)
    assert read_calibration(out).provenance["ego_speed_mps"] == [0.0, 6.0]
    for speeds, text in (("1,2,3", "3 comma-separated speeds for 2 frame(s)"), ("auto,3", "give it alone"),
                         ("3,fast", "expected 'auto' or a speed")):
        assert main(_argv(synth, tmp_path / "bad.yaml", "--method", "edge", "--ego-speed", speeds, *pairs)) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and text in err[0] and "--ego-speed" in err[0]
    assert not (tmp_path / "bad.yaml").exists()


def test_calibrate_says_when_it_kept_the_camera_turned_round(synth, monkeypatch, tmp_path, capsys):
    """auto after a global stage: a note on stderr when the turned-round path was kept; the JSON has the choice."""
    import calib_app.calibrate as calibrate_module
    from calib_app.calibrate import CalibrationResult

    choice = {"kept": "turned", "edge_self_scores": {"found": 0.21, "turned": 0.76}, "other_T_cam_lidar": None}

    def fake_run(*args, **kwargs):
        res = CalibrationResult(T_cam_lidar=synth["T_true"], T_start=np.eye(4), T_init=None, score=1.0,
                                start_score=0.0, reverted=False, stages=[], timings={"total_s": 1.0},
                                heading_choice=choice)
        return res, {"out": str(tmp_path / "c.yaml"), "trace": None, "trace_json": None}

    monkeypatch.setattr(calibrate_module, "run_calibrate", fake_run)
    assert main(_argv(synth, tmp_path / "c.yaml", "--json", init=False)) == 0
    cap = capsys.readouterr()
    assert "note: the global stage ended with the camera looking the wrong way; kept the camera turned round " \
           "(edge self-scores turned 0.760, found 0.210)" in cap.err
    assert json.loads(cap.out)["heading_choice"] == choice
    # decided by the intensity: the note says so, with both votes
    choice.update(decided_by="intensity", intensity_scores={"found": 0.0092, "turned": 0.0187})
    assert main(_argv(synth, tmp_path / "c.yaml", "--json", init=False)) == 0
    assert "kept the camera turned round (decided by the LiDAR intensity against the image, 1 - NID turned 0.0187, " \
           "found 0.0092; edge self-scores turned 0.760, found 0.210)" in capsys.readouterr().err
    choice["kept"] = "found"
    assert main(_argv(synth, tmp_path / "c.yaml", "--json", init=False)) == 0
    assert "turned round" not in capsys.readouterr().err  # nothing to say when the found one was kept


def test_the_held_out_guard_decides_last_and_reports_per_axis_uncertainty(synth, tmp_path, capsys):
    """calibrate --init ends with the held-out guard (calib_app.edges.evidence): its decision, the test and the
    per-axis uncertainty go into the JSON and the YAML provenance; --guard-steps 0 turns it off."""
    out = tmp_path / "calib.yaml"
    assert main(_argv(synth, out, "--json", "--restarts", "0")) == 0
    cap = capsys.readouterr()
    res = json.loads(cap.out)
    ev = res["evidence"]
    assert ev["kept"] in ("result", "rotation", "start") and ev["reason"]
    assert read_calibration(out).provenance["evidence"]["kept"] == ev["kept"]
    assert len(ev["uncertainty"]["rot_deg"]) == 3 and ev["uncertainty"]["units"] >= 4
    if ev["kept"] == "start":
        assert res["reverted"] and np.allclose(res["T_cam_lidar"], res["T_start"]) and ev["reason"] in cap.err
    assert main(_argv(synth, out, "--json", "--restarts", "0", "--guard-steps", "0")) == 0
    assert json.loads(capsys.readouterr().out)["evidence"] is None
    assert main(_argv(synth, out, "--guard-steps", "-1")) == 2
    assert "--guard-steps must be >= 0" in capsys.readouterr().err
