"""CalibApp in-process (a real viser server on a free port, no browser): commands, redraws, Run in a worker."""

from __future__ import annotations

import time

import numpy as np
import pytest

from calib_app.app.controller import SessionController
from calib_app.app.state import apply_nudge


@pytest.fixture
def app(new_session, oracle):
    from calib_app.app.server import CalibApp

    session = new_session()
    session.claim()
    a = CalibApp(SessionController.open(session), host="127.0.0.1", port=0)
    yield a
    a.stop()


def wait_run(app, timeout: float = 60.0) -> None:
    end = time.monotonic() + timeout
    while app.running and time.monotonic() < end:
        time.sleep(0.05)
    assert not app.running
    assert app.wait_idle(30)


def test_serves_on_a_free_local_port(app) -> None:
    assert app.url.startswith("http://localhost:") and app.port > 0
    assert "T_cam_lidar" in app.gui.md_result.content and "not accepted yet" in app.gui.md_result.content


def test_nudge_button_redraws_overlay_and_moves_the_gizmo(app) -> None:
    T0 = app.ctl.T_current.copy()
    before = app.gui.img_overlay.image.copy()
    app.gui.dd_rstep.value = "0.5"                 # as a browser would: the callback queues the step change
    app._on_nudge("yaw", "Yaw +")
    assert app.wait_idle(30)
    np.testing.assert_allclose(app.ctl.T_current, apply_nudge(T0, "yaw", 0.5), atol=1e-14)
    assert not np.array_equal(app.gui.img_overlay.image, before)
    wxyz, pos = np.asarray(app.views.gizmo.wxyz), np.asarray(app.views.gizmo.position)
    np.testing.assert_allclose(pos, np.linalg.inv(app.ctl.T_current)[:3, 3], atol=1e-9)
    assert abs(np.linalg.norm(wxyz) - 1) < 1e-9
    assert app.timings["nudge_to_overlay"] > 0
    app.submit(app.cmd.edit, "undo")
    assert app.wait_idle(30)
    np.testing.assert_array_equal(app.ctl.T_current, T0)


def test_second_run_press_is_ignored_while_running(app) -> None:
    app.gui.dd_method.options = ("oracle", *app.gui.dd_method.options)
    app.gui.dd_method.value = "oracle"
    app._on_run()
    app._on_run()  # while the first is still going
    assert app.ignored_run_presses == 1
    wait_run(app)
    assert app.ctl.runs() == ["run_001"]
    assert app.gui.sl_iter.max == 9 and app.gui.sl_iter.value == 9
    assert "iteration 9 / 9" in app.gui.md_iter.content
    assert app.gui.dd_trace.value == "run_001"
    hm9 = app.gui.img_trans.image.copy()
    app.submit(app.cmd.iteration, 1)
    assert app.wait_idle(30)
    assert "iteration 1 / 9" in app.gui.md_iter.content and not np.array_equal(app.gui.img_trans.image, hm9)
    app._on_run()  # a second run once the first is done is fine
    wait_run(app)
    assert app.ctl.runs() == ["run_001", "run_002"]


def test_gizmo_drag_previews_then_commits_one_undo_step(app) -> None:
    T0 = app.ctl.T_current.copy()
    T_new = apply_nudge(T0, "x", 0.1)
    app.submit(app.cmd.gizmo, T_new, False)  # drag in progress: overlay only
    assert app.wait_idle(30)
    np.testing.assert_array_equal(app.ctl.T_current, T0)
    app.submit(app.cmd.gizmo, T_new, True)   # release
    assert app.wait_idle(30)
    np.testing.assert_allclose(app.ctl.T_current, T_new, atol=1e-12)
    assert app.ctl.session.history()[-1]["source"] == "gizmo"
    assert app.ctl.undo()
    np.testing.assert_array_equal(app.ctl.T_current, T0)


def test_accept_and_save(app) -> None:
    app.submit(app.cmd.accept)
    app.submit(app.cmd.save, None)
    assert app.wait_idle(30)
    path = app.ctl.session.path / "calibration.yaml"
    assert path.is_file() and str(path) in app.gui.md_saved.content and "accepted" in app.gui.md_result.content


def test_check_repeatability_reports_the_spread_and_goes_into_the_saved_yaml(app) -> None:
    from calib_app.io.calibration import read_calibration

    assert "not checked" in app.gui.md_check.content
    app._on_check()
    end = time.monotonic() + 120
    while app.checking and time.monotonic() < end:
        time.sleep(0.05)
    assert not app.checking and app.wait_idle(30)
    check = app.ctl.session.state["repeatability"]
    np.testing.assert_array_equal(check["T_cam_lidar"], app.ctl.T_current)
    assert check["restarts"] == 8 and len(check["trans_m"]) == 3 and np.all(np.isfinite(check["trans_m"]))
    assert "spread tx ty tz" in app.gui.md_check.content
    assert ("loose" in app.gui.md_check.content) == bool(check["loose_axes"])
    assert [e for e in app.ctl.session.history() if e["event"] == "repeatability"][-1]["time"] == check["time"]
    app.submit(app.cmd.save, None)
    assert app.wait_idle(30)
    assert read_calibration(app.ctl.session.calibration_path).provenance["repeatability"]["time"] == check["time"]
    app._on_nudge("yaw", "Yaw +")  # the check was at the old extrinsic: it no longer applies
    assert app.wait_idle(30)
    assert "another extrinsic" in app.gui.md_check.content
    app.submit(app.cmd.save, None)
    assert app.wait_idle(30)
    assert read_calibration(app.ctl.session.calibration_path).provenance["repeatability"] is None


def test_play_steps_through_every_iteration(app, monkeypatch) -> None:
    import calib_app.app.server as server

    monkeypatch.setattr(server, "PLAY_PERIOD_S", 0.05)
    app.gui.dd_method.options = ("oracle", *app.gui.dd_method.options)
    app.gui.dd_method.value = "oracle"
    app._on_run()
    wait_run(app)
    seen = []
    app.gui.sl_iter.on_update(lambda e: seen.append(int(e.target.value)))
    app._on_play()
    end = time.monotonic() + 30
    while app._playing.is_set() and time.monotonic() < end:
        time.sleep(0.05)
    assert app.wait_idle(30)
    assert seen == list(range(0, 10)) and app.ctl.iteration == 9


def test_views_redraw_on_their_controls(app) -> None:
    overlay = app.gui.img_overlay.image.copy()
    app.gui.cb_edges.value = True
    assert app.wait_idle(30)
    edges = app.gui.img_overlay.image.copy()
    assert not np.array_equal(edges, overlay)
    app.gui.cb_edges.value = False
    app.gui.sl_blend.value = 0.2
    assert app.wait_idle(30)
    shown = app.gui.img_overlay.image
    assert not np.array_equal(shown, overlay) and not np.array_equal(shown, edges)
    colours = np.asarray(app.views.cloud_handle.colors).copy()
    app.gui.dd_cloud_colour.value = "height"
    assert app.wait_idle(30)
    assert not np.array_equal(np.asarray(app.views.cloud_handle.colors), colours)
    assert app.views.cloud_handle.points.dtype == np.float32


def test_open_another_session_from_the_list(app, new_session) -> None:
    other = new_session("other")
    other_ctl = SessionController.open(other)
    other_ctl.nudge("z", +1)
    first = app.ctl.session
    app.gui.dd_session.options = ("s", "other")
    app.submit(app.cmd.open_session, "other")
    assert app.wait_idle(30)
    assert app.ctl.session.name == "other"
    np.testing.assert_array_equal(app.ctl.T_current, other_ctl.T_current)
    first.claim()  # the first session was released ...
    first.release()
    with pytest.raises(Exception, match="another calib-app server"):
        type(other).open("other", other.path.parent).claim()  # ... and the new one is held



def test_a_paper_runs_tail_consensus_is_drawn_at_its_iteration_and_survives_a_reload(app, oracle) -> None:
    from calib_app.retrieval.schedule import paper_schedule
    from calib_app.retrieval.scorers import build_scorer
    from calib_app.retrieval.solver import retrieve
    from calib_app.retrieval.tail_consensus import TailConfig

    ctl = app.ctl
    trace = retrieve(build_scorer("oracle"), None, ctl.scene.T_init, paper_schedule(), prepared="none",
                     T_gt=ctl.scene.T_gt, tail=TailConfig(restarts=3), method="oracle")
    app.submit(app.cmd.run_done, trace, "oracle", "paper", 1.0)
    assert app.wait_idle(30)
    assert ctl.iteration == 9
    text = app.gui.md_iter.content
    assert "then tail consensus: levels 5.. rerun 3× near this choice: 4 ends" in text and "error vs GT" in text
    assert "then refinement" not in text  # the consensus is the run's result here: said once
    dots = app.views._nodes["/consensus"]
    assert dots.visible and len(dots.points) == 4
    app.submit(app.cmd.iteration, 5)
    assert app.wait_idle(30)
    assert "tail consensus" not in app.gui.md_iter.content and not app.views._nodes["/consensus"].visible
    app.submit(app.cmd.iteration, 9)
    assert app.wait_idle(30)
    first = app.gui.md_iter.content
    reopened = SessionController.open(ctl.session)  # the run's trace read back from traces/run_XXX.npz
    assert reopened.run_id == ctl.run_id and reopened.trace.consensus["after_iteration"] == 9
    np.testing.assert_allclose(np.array(reopened.trace.consensus["ends"]), np.array(trace.consensus["ends"]))
    assert "4 ends" in first


def test_the_session_panel_says_whether_the_cloud_is_deskewed(new_session, oracle) -> None:
    from calib_app.app.server import CalibApp

    still = new_session("still")
    moving = new_session("moving", extra={"deskew": {"ego_speed_mps": 7.5, "sweep_hz": 20.0, "clockwise": False}})
    for session, text in ((still, "rig standing still (no de-skew)"),
                          (moving, "cloud de-skewed for 7.5 m/s (20 Hz sweep, ccw)")):
        session.claim()
        a = CalibApp(SessionController.open(session), host="127.0.0.1", port=0)
        try:
            assert text in a.gui.md_session.content
        finally:
            a.stop()
