"""Sessions of many frames and cameras (calib_app.session_rig through the app's controller and commands), the
Overlay view's zoom mapping, Pick points with Solve, and the report, on a real rig
(../shared/data/real/tri_dgp_scene_01: 3 frames, 3 cameras) and on the demo frame's files."""

from __future__ import annotations

import json
import time

import numpy as np
import pytest
from raw_ws import RawClient

from calib_app.app import render
from calib_app.app.controller import SessionController, load_scene
from calib_app.app.launch import create_rig_session, file_frames, rig_frames
from calib_app.errors import InputError
from calib_app.geometry.se3 import make_T, rot_y
from calib_app.session_state import check_state
from calib_app.sessions import LAST_GOOD_FILE, Session

TRI = "tri_dgp_scene_01"


@pytest.fixture
def tri(real_rigs, sessions_root):
    frames, cams = rig_frames(real_rigs / TRI)
    inits = {c: make_T(rot_y(np.radians(1.0)), np.zeros(3)) @ np.asarray(frames[0]["views"][c]["T_gt"])
             for c in cams}
    return create_rig_session("tri", frames, cams, T_inits=inits, root=sessions_root, source=str(real_rigs / TRI))


def _app(session):
    from calib_app.app.server import CalibApp

    session.claim()
    return CalibApp(SessionController.open(session), host="127.0.0.1", port=0)


def test_a_rig_session_holds_every_frame_and_camera_each_camera_its_own_extrinsic(tri, sessions_root) -> None:
    ctl = SessionController.open(tri)
    assert ctl.cameras() == ["CAMERA_01", "CAMERA_05", "CAMERA_06"] and ctl.frame_labels() == ["0: 000", "1: 001",
                                                                                              "2: 002"]
    ctl.nudge("yaw", +1)
    ctl.flush()
    T01 = ctl.T_current.copy()
    assert ctl.show_view(1, "CAMERA_05")
    ctl5 = SessionController(tri, load_scene(tri))
    assert (ctl5.camera_name(), ctl5.frame_label()) == ("CAMERA_05", "1: 001")
    assert not np.allclose(ctl5.T_current, T01)  # its own extrinsic
    assert ctl5.scene.image.shape[:2] == (1216, 1936)
    ctl5.show_view(2, "CAMERA_01")
    again = Session.open("tri", sessions_root)
    check_state(json.loads((again.path / "session.json").read_text()), "session.json")
    ctl1 = SessionController.open(again)
    assert (ctl1.camera_name(), ctl1.frame_label()) == ("CAMERA_01", "2: 002")
    np.testing.assert_allclose(ctl1.T_current, T01)  # one extrinsic for every frame of a camera
    lines = [json.loads(x) for x in (again.path / "history.jsonl").read_text().splitlines()]
    assert {x.get("camera") for x in lines if x["event"] == "nudge"} == {"CAMERA_01"}
    assert again.calibration_path.name == "calibration_CAMERA_01.yaml"


def _nudge_then_show(session, frame: int, camera: str):
    """Nudge the shown camera (CAMERA_01) by one yaw step, then show (frame, camera): (its T_current, the new
    view's controller)."""
    ctl = SessionController.open(session)
    ctl.nudge("yaw", +1)
    ctl.flush()
    T = ctl.T_current.copy()
    ctl.show_view(frame, camera)
    return T, SessionController(session, load_scene(session))


def test_a_lost_session_json_comes_back_whole_from_the_history(tri, sessions_root) -> None:
    """Every view, each camera's own edits and picks, and the view last shown: all are in history.jsonl."""
    T01, ctl5 = _nudge_then_show(tri, 1, "CAMERA_05")
    ctl5.add_pick((100.0, 200.0), (5.0, 1.0, 0.5))
    ctl5.add_pick((300.0, 400.0), (6.0, 1.0, 0.5))
    ctl5.remove_pick(0)
    ctl5.nudge("x", -1)
    ctl5.flush()
    T05 = ctl5.T_current.copy()
    before = json.loads((tri.path / "session.json").read_text())
    tri.release()
    (tri.path / "session.json").unlink()
    (tri.path / LAST_GOOD_FILE).unlink(missing_ok=True)
    again = Session.open("tri", sessions_root)
    assert "rebuilt" in again.notes[0]
    st = again.state
    check_state(json.loads((again.path / "session.json").read_text()), "session.json")
    assert st["rig"]["frames"] == before["rig"]["frames"] and st["rig"]["cameras"] == before["rig"]["cameras"]
    assert (st["rig"]["frame"], st["rig"]["camera"]) == (1, "CAMERA_05") and st["inputs"] == before["inputs"]
    assert st["picks"] == [{"frame": "001", "uv": [300.0, 400.0], "xyz": [6.0, 1.0, 0.5]}]
    np.testing.assert_allclose(st["T_current"], T05)
    np.testing.assert_allclose(st["rig"]["per_camera"]["CAMERA_01"]["T_current"], T01)
    np.testing.assert_allclose(st["rig"]["per_camera"]["CAMERA_06"]["T_current"],
                               before["rig"]["per_camera"]["CAMERA_06"]["T_current"])


def test_each_frame_is_moved_to_its_image_time_so_the_static_extrinsic_fits(tri, real_rigs) -> None:
    """TRI DGP's T_cam_lidar.txt = static @ motion: the session's points are the scan moved by motion, so the static
    extrinsic (the session's reference) projects them where the image's own reference projects the raw scan."""
    from calib_app.io.rig import load_view, read_rig

    st = tri.state
    i = next(k for k, f in enumerate(st["rig"]["frames"]) if f["views"]["CAMERA_01"].get("motion") is not None)
    scene = load_scene(tri, i, "CAMERA_01")
    rig = read_rig(real_rigs / TRI)
    lv = load_view(rig.frames[i], "CAMERA_01")
    T_ref, T_static = lv.view.T_cam_lidar, scene.T_gt
    p_raw = lv.cloud.points[:500].astype(np.float64)
    a = p_raw @ T_ref[:3, :3].T + T_ref[:3, 3]
    b = scene.points[:500].astype(np.float64) @ T_static[:3, :3].T + T_static[:3, 3]
    np.testing.assert_allclose(a, b, atol=1e-3)


def test_frames_from_files_need_one_image_per_cloud(demo_inputs, sessions_root) -> None:
    inp = demo_inputs.state["inputs"]
    frames = file_frames([inp["cloud"], inp["cloud"]], [inp["image"], inp["image"]], [inp["intrinsics"]])
    s = create_rig_session("two", frames, ["camera"], root=sessions_root)
    assert [f["name"][:3] for f in s.state["rig"]["frames"]] == ["000", "001"]
    with pytest.raises(InputError, match="one --image per --cloud"):
        file_frames([inp["cloud"]] * 2, [inp["image"]], [inp["intrinsics"]])


def test_a_rig_camera_that_is_not_there_is_named(real_rigs) -> None:
    with pytest.raises(InputError, match="no camera 'NOPE'"):
        rig_frames(real_rigs / TRI, ["NOPE"])


def test_zoom_window_maps_view_pixels_back_to_the_image_pixels_it_shows() -> None:
    rng = np.random.default_rng(0)
    img = rng.integers(0, 255, (1216, 1936, 3)).astype(np.uint8)
    fit, m1 = render.zoom_window(img, 1100, 800, 1.0)
    assert fit.shape == (800, 1100, 3) and m1.oy > 0  # letterboxed: the whole image fits
    assert m1.to_image(0.5, 0.01) is None  # in the black band
    wrong = 0
    for zoom, cx, cy in ((4, 0.3, 0.7), (32, 0.99, 0.01)):
        view, m = render.zoom_window(img, 1100, 800, zoom, cx, cy)
        assert m.sx == pytest.approx(zoom * m1.sx, rel=0.02)
        for x, y in rng.integers(0, 800, (300, 2)):
            u, v = m.to_image((x + 0.5) / 1100, (y + 0.5) / 800)
            wrong += not np.array_equal(view[y, x], img[int(round(v)), int(round(u))])
    assert wrong <= 3  # of 600 (a pixel edge hit exactly)


def test_nearest_on_ray_takes_the_front_point_under_the_click() -> None:
    pts = np.array([[10.0, 0.0, 0.0], [5.0, 0.01, 0.0], [5.0, 1.0, 0.0], [-3.0, 0.0, 0.0]])
    assert render.nearest_on_ray(pts, np.zeros(3), np.array([1.0, 0.0, 0.0])) == 1
    assert render.nearest_on_ray(pts, np.zeros(3), np.array([0.0, 0.0, 1.0])) is None


def test_picks_solve_report_and_reopen_in_the_app(tri, sessions_root) -> None:
    app = _app(tri)
    try:
        g = app.gui
        g.dd_camera.value = "CAMERA_05"
        app.submit(app.cmd.show_view)
        assert app.wait_idle(60)  # the camera's switch sets the frame list; then pick the frame, as a user would
        g.dd_frame.value = "2: 002"
        app.submit(app.cmd.show_view)
        assert app.wait_idle(60)
        assert (app.ctl.camera_name(), app.ctl.frame_label()) == ("CAMERA_05", "2: 002")
        assert g.dd_frame.value == "2: 002" and g.dd_camera.value == "CAMERA_05"
        sc = app.ctl.scene
        T = sc.T_gt
        p = sc.points[::401]
        pc = p @ T[:3, :3].T + T[:3, 3]
        uv, _ = sc.camera.project(pc)
        W, H = sc.camera.width, sc.camera.height
        ok = (pc[:, 2] > 3) & (uv[:, 0] > 0) & (uv[:, 0] < W) & (uv[:, 1] > 0) & (uv[:, 1] < H)
        for k in np.flatnonzero(ok)[np.linspace(0, ok.sum() - 1, 5).astype(int)]:
            app.ctl.add_pick(tuple(uv[k]), tuple(p[k]))
        g.dd_pick.options = ["pair 1", "pair 2", "pair 3", "pair 4", "pair 5"]
        g.dd_pick.value = "pair 5"
        app.submit(app.cmd.unpick)
        app.submit(app.cmd.solve, None)
        assert app.wait_idle(60)
        assert len(app.ctl.picks) == 4
        np.testing.assert_allclose(app.ctl.T_current, T, atol=1e-3)  # exact pairs: PnP finds the reference
        np.testing.assert_allclose(np.asarray(app.ctl.session.state["T_init"]), app.ctl.T_current)
        assert "reprojection" in g.md_picks.content and "Solved" in g.md_picks.content
        app.submit(app.cmd.report, None)
        assert app.wait_idle(300)
    finally:
        app.stop()
    html = (tri.path / "report.html").read_text()
    assert html.count('class="overlay-result"') == 9 and html.count('class="overlay-start"') == 9
    assert html.count("data:image/jpeg;base64,") == 27 and "http" not in html.split("<body>")[1].split("written")[0]
    ctl = SessionController.open(Session.open("tri", sessions_root))
    assert (ctl.camera_name(), ctl.frame_label(), len(ctl.picks)) == ("CAMERA_05", "2: 002", 4)


def test_the_guard_lets_through_only_the_apps_commands_and_clicks_in_the_view(new_session, oracle) -> None:
    from types import SimpleNamespace as NS

    from calib_app.app.guard import screen_pointer

    assert screen_pointer(NS(event_type="click", screen_pos=[(0.5, 0.5)], ray_origin=(0, 0, 0),
                             ray_direction=(1, 0, 0))) is None
    for bad in (NS(event_type="click", screen_pos=[(float("nan"), 0.5)], ray_origin=None, ray_direction=None),
                NS(event_type="click", screen_pos=[(2.0, 0.5)], ray_origin=None, ray_direction=None),
                NS(event_type="click", screen_pos=[(0.5, 0.5)], ray_origin=(0, 0, 1e300), ray_direction=(1, 0, 0)),
                NS(event_type="move", screen_pos=[(0.5, 0.5)], ray_origin=None, ray_direction=None),
                NS(event_type="click", screen_pos=[], ray_origin=None, ray_direction=None)):
        assert screen_pointer(bad) is not None
    app = _app(new_session())
    try:
        c = RawClient(app.port)
        end = time.monotonic() + 10
        while not app.server.get_clients() and time.monotonic() < end:
            c.receive(0.1)
        T0 = app.ctl.T_current.copy()
        app.gui.cb_overlay_view.value = True
        app.submit(app.cmd.overlay_view)
        app.wait_idle(30)
        c.send("CommandTriggerMessage", uuid="not-a-command")
        c.send("CommandTriggerMessage", uuid=next(iter(app.server.gui._gui_input_handle_from_uuid)))
        time.sleep(0.5)
        app.wait_idle(10)
        assert np.array_equal(app.ctl.T_current, T0) and "not a command of this app" in app.rejected[-1]
        c.send("CommandTriggerMessage", uuid=str(app.gui.key_commands["D"]._impl.uuid))  # D: yaw +
        end = time.monotonic() + 10
        while np.array_equal(app.ctl.T_current, T0) and time.monotonic() < end:
            time.sleep(0.05)
        app.wait_idle(10)
        from calib_app.app.state import apply_nudge

        np.testing.assert_allclose(app.ctl.T_current, apply_nudge(T0, "yaw", app.ctl.rotation_step_deg))
        assert not app.gui.img_overlay.visible  # the panel's small copy is not drawn meanwhile: hidden, not stale
        app.gui.cb_overlay_view.value = False
        app.submit(app.cmd.overlay_view)
        app.wait_idle(10)
        panel = app.gui.img_overlay.image.copy()
        app.ctl.nudge("yaw", -1)
        app.submit(app.cmd.overlay_view)  # any redraw of the overlay now draws the panel's copy at the new pose
        app.wait_idle(10)
        assert app.gui.img_overlay.visible and not np.array_equal(app.gui.img_overlay.image, panel)
        c.close()
    finally:
        app.stop()


def test_an_older_history_without_the_views_comes_back_as_the_first_view(tri, sessions_root) -> None:
    T01, ctl5 = _nudge_then_show(tri, 0, "CAMERA_05")
    ctl5.nudge("x", +1)
    ctl5.flush()
    hist = tri.path / "history.jsonl"
    lines = [json.loads(x) for x in hist.read_text().splitlines()]
    for x in lines:
        x.pop("views", None)  # the rig event as it was written before it held the views
    hist.write_text("".join(json.dumps(x) + "\n" for x in lines))
    (tri.path / "session.json").write_text("{ torn")
    (tri.path / "session.json.bak").unlink(missing_ok=True)
    again = Session.open("tri", sessions_root)
    assert again.state["extra"].get("rebuilt_from_history") and "rig" not in again.state
    np.testing.assert_allclose(np.asarray(again.state["T_current"]), T01)  # CAMERA_01's, not CAMERA_05's nudge
