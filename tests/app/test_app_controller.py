"""The app's state and operations without a browser: runs, iterations, nudges with undo / redo, accept, save, and
reopening a session exactly as it was."""

from __future__ import annotations

import json

import numpy as np
import pytest

from calib_app.app import engine
from calib_app.app.controller import SessionController, camera_frame_error
from calib_app.app.state import apply_nudge
from calib_app.calibrate.config import CalibrateConfig
from calib_app.geometry.se3 import invert, rot_y
from calib_app.io.calibration import read_calibration
from calib_app.sessions import Session


def run_once(ctl: SessionController, method: str = "oracle", schedule: str = "fine") -> str:
    calls = []
    trace, seconds = ctl.run_retrieval(method, schedule, progress=lambda i, n: calls.append((i, n)))
    assert calls == [(i, 9) for i in range(1, 10)]
    return ctl.finish_run(trace, method, schedule, seconds)


def test_new_session_starts_at_the_initial_guess(new_session) -> None:
    ctl = SessionController.open(new_session())
    np.testing.assert_array_equal(ctl.T_current, ctl.scene.T_init)
    assert ctl.trace is None and ctl.n_iterations == 0 and ctl.iteration_info() is None
    err = ctl.error()
    assert err["rre_deg"] > 1.0 and err["rte_m"] > 0.05  # the demo's perturbation


def test_run_then_iterations(new_session, oracle) -> None:
    ctl = SessionController.open(new_session())
    e0 = ctl.error()
    run_id = run_once(ctl)
    assert run_id == "run_001" and ctl.n_iterations == 9 and ctl.iteration == 9
    assert (ctl.session.path / "traces" / "run_001.npz").is_file()
    assert (ctl.session.path / "traces" / "run_001.json").is_file()
    e1 = ctl.error()
    assert e1["rre_deg"] < e0["rre_deg"] / 5 and e1["rte_m"] < e0["rte_m"] / 5  # the oracle converges
    np.testing.assert_array_equal(ctl.T_current, ctl.T_estimate)
    np.testing.assert_array_equal(ctl.pose_at(0), ctl.scene.T_init)
    info1, info9 = ctl.iteration_info(1), ctl.iteration_info(9)
    assert info1["n_candidates"] == 729 and "±5°" in info1["ranges_text"] and "±0.05°" in info9["ranges_text"]
    assert info9["error"]["rre_deg"] < info1["error"]["rre_deg"]
    ctl.select_iteration(3)
    assert ctl.iteration == 3 and Session.open(ctl.session.name, ctl.session.path.parent).state["view"] == \
        {"run": "run_001", "iteration": 3}
    assert ctl.select_iteration(99) == 9 and ctl.select_iteration(-4) == 0
    # the estimate went through the undo stack: one Undo gives the initial guess back
    assert ctl.undo()
    np.testing.assert_array_equal(ctl.T_current, ctl.scene.T_init)


def test_heatmaps_and_grid_arrays(new_session, oracle) -> None:
    ctl = SessionController.open(new_session())
    run_once(ctl)
    a = engine.iteration_arrays(ctl.trace, 0)
    assert a["T_candidates"].shape == (729, 4, 4) and a["scores"].shape == (729,)
    assert a["chosen"] == int(np.nanargmax(a["scores"]))
    imgs0 = engine.heatmap_images(ctl.trace, 0, "rx-ry")
    imgs8 = engine.heatmap_images(ctl.trace, 8, "rx-ry")
    for k in ("translation", "rotation", "pair"):
        assert imgs0[k].dtype == np.uint8 and imgs0[k].ndim == 3
        assert not np.array_equal(imgs0[k], imgs8[k])


def test_nudge_undo_redo_reset_persist(new_session) -> None:
    ctl = SessionController.open(new_session())
    T0 = ctl.T_current.copy()
    ctl.set_steps(rotation_step_deg=0.2, translation_step_m=0.05)
    T1 = ctl.nudge("yaw", +1)
    np.testing.assert_allclose(T1 @ invert(T0), np.block([[rot_y(np.radians(0.2)), np.zeros((3, 1))],
                                                          [np.zeros((1, 3)), np.ones((1, 1))]]), atol=1e-14)
    T2 = ctl.nudge("z", -1)
    np.testing.assert_array_equal(T2, apply_nudge(T1, "z", -0.05))
    assert ctl.undo()
    np.testing.assert_array_equal(ctl.T_current, T1)
    assert ctl.redo() and ctl.undo()
    events = [(e["event"], e.get("axis"), e.get("amount")) for e in ctl.session.history()]
    assert events[1:] == [("nudge", "yaw", 0.2), ("nudge", "z", -0.05), ("undo", None, None), ("redo", None, None),
                          ("undo", None, None)]
    assert ctl.session.history()[-1]["T_cam_lidar"] == T1.tolist()
    # reopening gives the same extrinsic, stacks and steps
    again = SessionController.open(Session.open(ctl.session.name, ctl.session.path.parent))
    np.testing.assert_array_equal(again.T_current, T1)
    assert len(again.editor.undo_stack) == 1 and len(again.editor.redo_stack) == 1
    assert again.rotation_step_deg == 0.2 and again.translation_step_m == 0.05
    assert again.redo()
    np.testing.assert_array_equal(again.T_current, T2)
    assert again.reset_to_estimate()  # no run yet: back to the initial guess
    np.testing.assert_array_equal(again.T_current, T0)
    assert not again.reset_to_estimate()
    with pytest.raises(ValueError):
        again.nudge("yaw", 2)


def test_accept_and_save_write_the_yaml(new_session, oracle) -> None:
    ctl = SessionController.open(new_session())
    run_once(ctl)
    ctl.nudge("pitch", +1)
    acc = ctl.accept()
    np.testing.assert_array_equal(np.array(acc["T_cam_lidar"]), ctl.T_current)
    ctl.nudge("pitch", +1)  # after accepting: Save writes the accepted extrinsic, not this one
    path = ctl.save_calibration()
    assert path == ctl.session.path / "calibration.yaml"
    calib = read_calibration(path)
    np.testing.assert_array_equal(calib.T_cam_lidar, np.array(acc["T_cam_lidar"]))
    assert calib.method == "mafreei2p-oracle+manual" and calib.camera.size == ctl.scene.camera.size
    assert calib.provenance["session"] == ctl.session.name and calib.provenance["run"] == "run_001"
    events = [e["event"] for e in ctl.session.history()]
    assert events[-3:] == ["accept", "nudge", "save"]
    state = json.loads((ctl.session.path / "session.json").read_text())
    assert state["saved"]["path"] == str(path) and state["accepted"]["T_cam_lidar"] == acc["T_cam_lidar"]


def test_reopen_restores_run_iteration_and_nudge(new_session, oracle) -> None:
    ctl = SessionController.open(new_session())
    run_once(ctl)
    run_once(ctl)
    ctl.select_run("run_001")
    ctl.select_iteration(4)
    ctl.nudge("roll", -1)
    again = SessionController.open(Session.open(ctl.session.name, ctl.session.path.parent))
    assert again.run_id == "run_001" and again.iteration == 4 and again.runs() == ["run_001", "run_002"]
    np.testing.assert_array_equal(again.T_current, ctl.T_current)
    np.testing.assert_array_equal(again.trace.T_final, ctl.trace.T_final)


def test_camera_frame_error_reads_as_the_fixing_nudge(demo_inputs) -> None:
    T_gt = demo_inputs.matrix("T_gt")
    err = camera_frame_error(apply_nudge(T_gt, "yaw", -0.3), T_gt)  # pressing Yaw + 0.3 fixes it
    assert err["yaw_deg"] == pytest.approx(0.3, abs=1e-9) and abs(err["pitch_deg"]) < 1e-9
    err = camera_frame_error(apply_nudge(T_gt, "x", 0.02), T_gt)
    assert err["x_m"] == pytest.approx(-0.02, abs=1e-12) and err["rte_m"] == pytest.approx(0.02, abs=1e-12)


def test_session_from_real_kitti_files(kitti_frame, sessions_root) -> None:
    from calib_app.app.launch import create_session_from_files
    from calib_app.errors import InputError

    f = kitti_frame
    s = create_session_from_files("kitti", cloud=f.cloud, image=f.image, intrinsics=f.calib, init=f.calib, gt=f.calib,
                                  method="edge", root=sessions_root)
    assert s.state["schedule"] == "fine" and s.state["inputs"]["cloud"] == str(f.cloud.resolve())
    ctl = SessionController.open(Session.open("kitti", sessions_root))
    assert len(ctl.scene.points) == 115384 and ctl.scene.camera.size == (1224, 370)
    assert ctl.error()["rte_m"] == 0.0 and ctl.error()["rre_deg"] < 1e-6
    with pytest.raises(InputError, match="already exists"):
        create_session_from_files("kitti", cloud=f.cloud, image=f.image, intrinsics=f.calib, root=sessions_root)
    g = create_session_from_files("kitti_global", cloud=f.cloud, image=f.image, intrinsics=f.calib,
                                  root=sessions_root)
    assert g.state["schedule"] == "paper" and g.state["T_init"] is None
    start = SessionController.open(g).T_current
    np.testing.assert_array_equal(start, engine.start_pose(SessionController.open(g).scene))
    assert start[2, 0] == 1.0  # the global search starts looking along the LiDAR's +x axis


@pytest.mark.slow
def test_learned_method_runs_with_a_checkpoint(new_session, tmp_path, monkeypatch) -> None:
    """With a checkpoint in place (random weights here: only the plumbing is tested) the app offers and runs the
    learned method through the calibrate job, and scores the live pose with it."""
    import torch

    from calib_app.mafree.model.mafree import CHECKPOINT_FORMAT, build_model

    model = build_model("small")
    ckpt = tmp_path / "ckpt.pt"
    torch.save({"format": CHECKPOINT_FORMAT, "model_config": model.cfg.to_dict(), "model": model.state_dict()}, ckpt)
    monkeypatch.setattr("calib_app.calibrate.inputs.SHIPPED_CHECKPOINT", ckpt)
    # learned is offered, but a session with an initial guess still defaults to edge (it refines a guess best)
    assert "learned" in engine.available_methods() and "auto" in engine.available_methods()
    assert engine.default_method(True) == "edge" and engine.default_method(False) == "learned"
    ctl = SessionController.open(new_session())
    trace, seconds = ctl.run_retrieval("learned", "fine")
    assert trace.method == "learned" and trace.n_iterations == 9
    assert ctl.finish_run(trace, "learned", "fine", seconds) == "run_001"
    s = engine.score_pose("learned", ctl.scene, ctl.T_current, ctl.T_estimate)
    assert np.isfinite(s)


def test_edge_fine_is_the_calibrate_plan(new_session) -> None:
    """Schedule ``fine`` with ``edge`` runs what `calib-app calibrate --method edge --init` runs: the edge scorer's
    own rotation-first schedule, then point-to-line refinement, the restarts and the held-out guard (the result is
    not the last grid choice)."""
    from calib_app.calibrate import apply_evidence, apply_restarts, calibrate_frame
    from calib_app.edges.evidence import EvidenceConfig
    from calib_app.edges.scorer import fine_schedule

    ctl = SessionController.open(new_session(method=None))
    assert ctl.method == "edge"  # a session with an initial guess defaults to edge
    trace, _ = ctl.run_retrieval("edge", "fine")
    assert trace.schedule.name == fine_schedule().name and trace.n_iterations == fine_schedule().n_iterations
    cli = calibrate_frame(engine.make_frame(ctl.scene), ctl.scene.T_init, CalibrateConfig(method="edge"))
    apply_restarts(cli)  # what run_calibrate does next (--restarts 8), then its guard
    T_plan = cli.T_cam_lidar.copy()
    apply_evidence(cli, EvidenceConfig(), [engine.make_frame(ctl.scene)])
    assert cli.refine is not None and cli.repeatability["restarts"] == 8
    assert not np.array_equal(T_plan, trace.iterations[-1].T_chosen)  # the refinement moved off the last grid choice
    np.testing.assert_allclose(engine.final_pose(trace), cli.T_cam_lidar, atol=1e-9)
    # this small frame has too few outlines for the held-out test to support the move: the start is kept, and the
    # run says why (a kept result needs no word)
    assert cli.evidence["kept"] == "start" and trace.guard["verdict"] == cli.evidence["reason"]
    np.testing.assert_array_equal(engine.final_pose(trace), ctl.scene.T_init)
    # a rotation-only level has a 1x1 translation grid; the app's picture shows its angle grid instead (9x9, 5x5)
    assert trace.heatmap_translation(0).scores.shape == (1, 1) and trace.heatmap_translation(0).values[0].size == 1
    first, last = (engine.heatmap_images(trace, i)["translation"] for i in (0, trace.n_iterations - 1))
    assert first.shape != last.shape or not np.array_equal(first, last)


def test_wide_and_coupled_searches_are_offered_for_the_edge_scorer_only(new_session) -> None:
    assert {"wide", "coupled"} <= set(engine.available_schedules())
    ctl = SessionController.open(new_session(method=None))
    for schedule in ("wide", "coupled"):
        with pytest.raises(ValueError, match=f"{schedule} search runs the edge scorer"):
            engine.run("distance", schedule, ctl.scene, ctl.scene.T_init)


def test_each_schedule_runs_calibrates_search(new_session, monkeypatch) -> None:
    """paper = calibrate without --init (its default search: the wide one after auto's global stage)."""
    import calib_app.calibrate as calibrate

    seen = []

    class Stop(Exception):
        pass

    def spy(frame, T_init, config, model=None, **kw):  # calibrate_frame(frame, T_init, CalibrateConfig, model, ...)
        seen.append((config.global_search, config.search,
                     calibrate.default_search(config.method, not config.global_search)
                     if config.search is None else config.search))
        raise Stop

    monkeypatch.setattr(engine, "calibrate_frame", spy)  # the app calls it by the name engine imported
    ctl = SessionController.open(new_session(method=None))
    for schedule in ("paper", "fine", "wide", "coupled"):
        with pytest.raises(Stop):
            engine.run("auto", schedule, ctl.scene, ctl.scene.T_init)
    assert seen == [(True, None, "wide"), (False, "fine", "fine"), (False, "wide", "wide"),
                    (False, "coupled", "coupled")]


def test_iteration_panel_names_the_hypotheses_of_a_global_search() -> None:
    from calib_app.geometry.se3 import make_T
    from calib_app.retrieval.solver import retrieve

    T_gt = make_T(rot_y(np.radians(30.0)), [1.0, 0.0, -2.0])

    class Bowl:  # minus the distance to the truth
        def prepare(self, frame):
            return {}

        def score(self, prepared, T_cand, level=None):
            return -np.linalg.norm(T_cand[:, :3, :] - T_gt[None, :3, :], axis=(1, 2))

    trace = retrieve(Bowl(), None, np.eye(4), "paper", prepared={}, hypotheses=3)
    first = engine.iteration_summary(trace, 0)
    win = 1 + [h["chosen"] for h in trace.hypotheses].index(True)
    assert first["hypotheses_text"].startswith(f"3 headings followed from here to the end; kept #{win} (")
    assert trace.hypotheses[win - 1]["final_score"] == max(h["final_score"] for h in trace.hypotheses)
    assert "hypotheses_text" not in engine.iteration_summary(trace, 1)
    single = retrieve(Bowl(), None, np.eye(4), "paper", prepared={})
    assert "hypotheses_text" not in engine.iteration_summary(single, 0)


def test_a_cloud_with_a_ring_field_reaches_the_engine_with_its_rings(new_session, tmp_path) -> None:
    """A session on a .pcd with a ring field (as ROS drivers write): the engine's frame carries those rings."""
    from calib_app.io.clouds import Cloud, read_cloud, write_cloud

    base = SessionController.open(new_session())
    c = read_cloud(base.session.state["inputs"]["cloud"])
    ring = (np.arange(len(c)) % 7).astype(np.int64)
    pcd = write_cloud(tmp_path / "ring.pcd", Cloud(c.points, c.intensity, ring=ring))
    ctl = SessionController.open(new_session("r", cloud=str(pcd)))
    frame = engine.make_frame(ctl.scene)
    np.testing.assert_array_equal(frame.ring, ring)
    assert engine.make_frame(base.scene).ring is None  # the demo's .bin: rings from the scan order


def test_a_session_of_a_moving_rig_works_on_the_deskewed_cloud(kitti_frame, sessions_root) -> None:
    from calib_app.app.launch import create_session_from_files
    from calib_app.errors import InputError
    from calib_app.io.clouds import read_cloud
    from calib_app.io.deskew import deskew

    f = kitti_frame
    s = create_session_from_files("moving", cloud=f.cloud, image=f.image, intrinsics=f.calib, init=f.calib,
                                  gt=f.calib, method="edge", root=sessions_root, ego_speed="9")
    ctl = SessionController.open(Session.open("moving", sessions_root))
    raw = read_cloud(f.cloud).points
    np.testing.assert_array_equal(ctl.scene.points, deskew(raw, 9.0))  # what is drawn, run and scored
    assert np.abs(ctl.scene.points - raw).max() > 0.4  # up to 9 m/s x 0.05 s behind the rig, where the sweep ends
    assert s.state["extra"]["deskew"] == {"ego_speed_mps": 9.0, "sweep_hz": 10.0, "clockwise": True}
    prov = read_calibration(ctl.save_calibration()).provenance
    assert prov["ego_speed_mps"] == 9.0 and prov["sweep_hz"] == 10.0 and prov["spin"] == "cw"

    still = create_session_from_files("still", cloud=f.cloud, image=f.image, intrinsics=f.calib, root=sessions_root,
                                      ego_speed="0")
    np.testing.assert_array_equal(SessionController.open(still).scene.points, raw)
    assert "deskew" not in still.state["extra"]
    assert "ego_speed_mps" not in read_calibration(SessionController.open(still).save_calibration()).provenance
    for bad, text in (("auto", "one known speed"), ("fast", "--ego-speed"), ("100", "--ego-speed")):
        with pytest.raises(InputError, match=text):
            create_session_from_files(f"bad_{bad}", cloud=f.cloud, image=f.image, intrinsics=f.calib,
                                      root=sessions_root, ego_speed=bad)
    assert not (sessions_root / "bad_auto").exists()  # checked before anything is written
