"""A real rig in headless Chromium (../shared/data/real/tri_dgp_scene_01: 3 frames, cameras CAMERA_01 and CAMERA_05,
~40k points a scan, 1936x1216 images): the Overlay view at full size and its zoom, the Frame and Camera selectors,
four picked 2D-3D pairs by real clicks in the image and in the 3D view plus Solve, a nudge hotkey, Export report,
and reopening the session. The tests run in order on one app and one page (each step starts where the last left)."""

from __future__ import annotations

import json
import re
import time

import app_browser as ab
import cv2
import numpy as np
import pytest

from calib_app.app import render
from calib_app.app.controller import SessionController, load_scene
from calib_app.app.launch import create_rig_session, rig_frames
from calib_app.app.server import CalibApp
from calib_app.app.state import apply_nudge
from calib_app.geometry.metrics import rre_geodesic_deg, rte_m
from calib_app.geometry.se3 import invert, make_T, rot_y
from calib_app.sessions import Session

pytestmark = [pytest.mark.browser, pytest.mark.slow]

RIG, CAMERAS = "tri_dgp_scene_01", ["CAMERA_01", "CAMERA_05"]
VIEWPORT = (1920, 1200)
START_OFF_DEG = 1.0   # each camera starts this far (yaw) from the rig's reference


@pytest.fixture(scope="module")
def rig(real_rigs, tmp_path_factory):
    """The session (created once) and a dict the tests share: the running app and its page."""
    root = tmp_path_factory.mktemp("rig_sessions")
    frames, cams = rig_frames(real_rigs / RIG, CAMERAS)
    off = make_T(rot_y(np.radians(START_OFF_DEG)), np.zeros(3))
    inits = {c: off @ np.asarray(frames[0]["views"][c]["T_gt"]) for c in cams}
    session = create_rig_session("tri", frames, cams, T_inits=inits, root=root, source=str(real_rigs / RIG))
    shared = {"root": root, "session": session}
    yield shared
    if "app" in shared:
        shared["app"].stop()


def _open(browser, shared, session):
    session.claim()
    app = CalibApp(SessionController.open(session), host="127.0.0.1", port=0)
    shared["app"] = app
    shared["page"] = ab.open_app(browser, app.url, *VIEWPORT)
    return app, shared["page"]


def _state(shared) -> dict:
    return json.loads((shared["root"] / "tri" / "session.json").read_text())


def _wait(pred, timeout: float = 30.0, what: str = "condition"):
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        v = pred()
        if v is not None and v is not False:
            return v
        time.sleep(0.05)
    raise TimeoutError(f"{what} not reached in {timeout} s")


def _canvas(page):
    return page.locator("canvas").first


def _shot(page) -> np.ndarray:
    return ab.screenshot_array(_canvas(page))


def _expected_view(app, size: tuple[int, int], zoom: float = 1.0, cx: float = 0.5, cy: float = 0.5):
    """What the Overlay view must show, made here from the session's files: the overlay at the image's resolution
    (the panel's defaults: depth colours, point size 2, blend 0.8) at the shown T, fitted and zoomed into size."""
    st = app.ctl.session.state
    frame, camera = st["rig"]["frame"], st["rig"]["camera"]
    sc = load_scene(Session.open("tri", app.ctl.session.path.parent), frame, camera)
    full = render.overlay_dots(sc.image, sc.points, sc.camera, np.asarray(st["T_current"]), color="depth",
                               intensity=sc.intensity, radius=2, alpha=0.8)
    return render.zoom_window(full, size[0], size[1], zoom, cx, cy)


def _mean_diff(a: np.ndarray, b: np.ndarray) -> float:
    """Mean absolute difference (of 255) of two pictures of the view seen at a quarter of their size (JPEG and
    the browser's texture sampling move single pixels, not the picture), leaving out the top 160 rows and the
    bottom 60, where the browser's software-WebGL notice and viser's axes widget may lie over the view."""
    a, b = a[160:-60], b[160:-60]
    h, w = a.shape[0] // 4, a.shape[1] // 4
    a4, b4 = (cv2.resize(x, (w, h), interpolation=cv2.INTER_AREA).astype(np.int16) for x in (a, b))
    return float(np.abs(a4 - b4).mean())


def _wait_view(page, expected: np.ndarray, timeout: float = 30.0) -> np.ndarray:
    """The canvas once it shows ``expected`` (``_mean_diff`` < 4 of 255; ~1.5 measured when it does, while a
    switch of frame or zoom changes it by far more), else TimeoutError with the last difference."""
    end, d = time.monotonic() + timeout, None
    while time.monotonic() < end:
        shot = _shot(page)
        if shot.shape == expected.shape:
            d = _mean_diff(shot, expected)
            if d < 4.0:
                return shot
        time.sleep(0.2)
    raise TimeoutError(f"the Overlay view did not show the expected picture in {timeout} s (mean diff {d})")


def test_the_overlay_view_is_the_full_size_overlay_and_zoom_magnifies_it(browser, rig) -> None:
    app, page = _open(browser, rig, rig["session"])
    page.get_by_role("checkbox", name="Overlay view").check()
    box = _canvas(page).bounding_box()
    size = (int(box["width"]), int(box["height"]))
    _wait(lambda: app.canvas_size == size, 30, "the browser's canvas size at the server")
    view, vmap = _expected_view(app, size)
    shot = _wait_view(page, view)
    cols = np.flatnonzero(shot.max(axis=(0, 2)) > 40)      # the image's columns (the rest is letterbox black)
    assert cols[-1] - cols[0] + 1 >= 1000 and vmap.sx == pytest.approx(size[0] / 1936, rel=1e-3)
    assert app.views.last_view.shape[:2] == (size[1], size[0]) and app.views.view_map == vmap  # drawn at that size
    # the panel's thumbnail is 365 px wide: the view draws the image at 1000+ px from the full-size overlay
    ab.set_slider(page, "Zoom", 4)
    zoomed, zmap = _expected_view(app, size, 4.0)
    shot4 = _wait_view(page, zoomed)
    assert zmap.sx == pytest.approx(4 * vmap.sx, rel=1e-3) and ab.changed_fraction(shot, shot4) > 0.3
    ab.set_slider(page, "Zoom", 1)
    _wait_view(page, view)
    rig["size"] = size


def test_frame_and_camera_switch_what_is_drawn(rig) -> None:
    app, page, size = rig["app"], rig["page"], rig["size"]
    before = _shot(page)
    ab.select(page, "Frame", "1: 001")
    _wait(lambda: _state(rig)["rig"]["frame"] == 1, 30, "frame 1 shown")
    assert app.wait_idle(30)
    f1 = _wait_view(page, _expected_view(app, size)[0])
    assert ab.changed_fraction(before, f1) > 0.05
    ab.select(page, "Camera", "CAMERA_05")
    _wait(lambda: _state(rig)["rig"]["camera"] == "CAMERA_05", 30, "CAMERA_05 shown")
    assert app.wait_idle(30)
    st = _state(rig)
    assert st["rig"]["frame"] == 1  # the frame stays, the camera changes
    assert st["T_current"] != st["rig"]["per_camera"]["CAMERA_01"]["T_current"]  # each camera its own extrinsic
    c5 = _wait_view(page, _expected_view(app, size)[0])
    assert ab.changed_fraction(f1, c5) > 0.3
    assert page.get_by_role("combobox", name="Camera").input_value() == "CAMERA_05"


def _pick_targets(scene, T_cur: np.ndarray, size: tuple[int, int], n: int = 4) -> list[int]:
    """Indices of n LiDAR points to pick, one per image quadrant: 4-40 m in front, inside the image (100 px margin)
    under the reference and inside the 3D view seen from the camera at T_cur, each the front-most point within 0.8
    deg of its ray from that camera centre (so a click on it picks it, not a point beside or in front of it)."""
    cam, T_ref = scene.camera, scene.T_gt
    p_ref = scene.points.astype(np.float64) @ T_ref[:3, :3].T + T_ref[:3, 3]
    uv, _ = cam.project(np.where(p_ref[:, 2:] > 0.1, p_ref, 1.0))
    ok = (p_ref[:, 2] > 4) & (p_ref[:, 2] < 40) & np.all((uv > 100) & (uv < np.array(cam.size) - 100), axis=1)
    xy, _ = _screen_3d(scene.points, T_cur, cam, size)
    ok &= np.all((xy > 20) & (xy < np.array(size) - 20), axis=1)
    centre = invert(T_cur)[:3, 3]
    rng, out = np.random.default_rng(0), []
    for qu in (0, 1):
        for qv in (0, 1):
            quad = ok & ((uv[:, 0] > cam.width / 2) == qu) & ((uv[:, 1] > cam.height / 2) == qv)
            for k in rng.permutation(np.flatnonzero(quad))[:2000]:
                if render.nearest_on_ray(scene.points, centre, scene.points[k] - centre, 0.8) == k:
                    out.append(int(k))
                    break
    assert len(out) == n, "no clear point to pick in some quadrant"
    return out


def _screen_3d(points: np.ndarray, T_cur: np.ndarray, cam, size: tuple[int, int]):
    """Where points (N, 3) lie in the 3D view (size px) once it looks from the camera at T_cur with the camera's
    vertical field of view (Views.look_from_camera), (N, 2) px, and their depth (N,)."""
    p = np.asarray(points, dtype=np.float64) @ T_cur[:3, :3].T + T_cur[:3, 3]
    fov, _ = render.frustum_fov_aspect(cam)
    f = (size[1] / 2) / np.tan(fov / 2)
    z = np.where(p[:, 2] > 0.1, p[:, 2], np.nan)
    return np.stack([size[0] / 2 + f * p[:, 0] / z, size[1] / 2 + f * p[:, 1] / z], axis=1), p[:, 2]


def _client_at(app, centre: np.ndarray) -> bool:
    clients = list(app.server.get_clients().values())
    return bool(clients) and all(np.linalg.norm(np.asarray(c.camera.position) - centre) < 1e-3 for c in clients)


def test_four_pairs_picked_by_clicks_and_solve_give_an_extrinsic_with_its_reprojection_errors(rig) -> None:
    app, page, size = rig["app"], rig["page"], rig["size"]
    page.get_by_text("Pick points", exact=True).first.click()  # open the folder
    page.get_by_role("checkbox", name="Pick points").check()
    st = _state(rig)
    scene = load_scene(Session.open("tri", rig["root"]), st["rig"]["frame"], st["rig"]["camera"])
    T_cur = np.asarray(st["T_current"])
    box = _canvas(page).bounding_box()
    _, vmap = render.zoom_window(np.zeros((scene.camera.height, scene.camera.width, 3), np.uint8), *size)
    T_ref = scene.T_gt
    for n, k in enumerate(_pick_targets(scene, T_cur, size), start=1):
        p = T_ref[:3, :3] @ scene.points[k] + T_ref[:3, 3]
        u, v = scene.camera.project(p[None])[0][0]
        x, y = vmap.ox + (u + 0.5 - vmap.u0) * vmap.sx, vmap.oy + (v + 0.5 - vmap.v0) * vmap.sy
        page.mouse.click(box["x"] + x, box["y"] + y)                    # the point in the image ...
        _wait(lambda: app.pick_3d, 30, "the 3D view for the pick")
        centre = invert(T_cur)[:3, 3]
        _wait(lambda: _client_at(app, centre), 30, "the 3D view at the camera")
        time.sleep(0.3)
        xy, _ = _screen_3d(scene.points[k:k + 1], T_cur, scene.camera, size)
        page.mouse.click(box["x"] + xy[0, 0], box["y"] + xy[0, 1])     # ... and the same point in the cloud
        picks = _wait(lambda: (lambda ps: ps if len(ps) == n else None)(_state(rig)["picks"]), 30, f"pick {n}")
        assert picks[-1]["xyz"] == pytest.approx(scene.points[k].tolist(), abs=1e-5)  # the point clicked
        assert np.hypot(picks[-1]["uv"][0] - u, picks[-1]["uv"][1] - v) < 2.0      # within a view pixel (1.7 px)
        _wait(lambda: not app.pick_3d and app.wait_idle(5), 30, "back to the Overlay view")
    ab.button(page, "Solve").click()
    ab.wait_text(page, r"Solved: RMS reprojection error")
    st = _state(rig)
    T = np.asarray(st["T_init"])
    assert st["T_current"] == st["T_init"] and len(st["pnp"]["errors_px"]) == 4
    text = page.get_by_text(re.compile(r"^Solved: RMS")).first.locator("xpath=../..").inner_text()
    shown = [float(x) for x in re.findall(r"reprojection ([0-9.]+) px", text)]
    assert shown == pytest.approx(st["pnp"]["errors_px"], abs=0.006) and max(shown) < 3.0
    # four clicked pairs land within 0.5 deg / 10 cm of the rig's reference (the start was 1 deg off)
    assert rre_geodesic_deg(T, T_ref) < 0.5 and rte_m(T, T_ref) < 0.10
    np.testing.assert_allclose(ab.result_T(page), T, atol=2e-6)


def test_a_key_press_nudges_and_redraws_the_overlay_view(rig) -> None:
    app, page, size = rig["app"], rig["page"], rig["size"]
    page.get_by_role("checkbox", name="Pick points").uncheck()
    assert app.wait_idle(30) and page.get_by_role("checkbox", name="Overlay view").is_checked()
    T0 = np.asarray(_state(rig)["T_current"])
    before = _wait_view(page, _expected_view(app, size)[0])
    box = _canvas(page).bounding_box()
    page.mouse.click(box["x"] + 40, box["y"] + 40)                     # focus on the view (not in a field)
    page.keyboard.press("d")                                           # yaw +
    T1 = np.asarray(_wait(lambda: (lambda T: T if T != T0.tolist() else None)(_state(rig)["T_current"]), 30,
                          "the nudge saved"))
    np.testing.assert_allclose(T1, apply_nudge(T0, "yaw", app.ctl.rotation_step_deg), atol=1e-12)
    after = _wait_view(page, _expected_view(app, size)[0])
    assert app.views.last_view.shape[:2] == (size[1], size[0])  # still drawn at the view's size after the picks
    assert ab.changed_fraction(before, after) > 0.002                  # the dots moved
    assert app.timings["nudge_to_overlay"] < 5.0


def test_export_report_writes_one_overlay_per_frame_and_camera(rig) -> None:
    page = rig["page"]
    ab.button(page, "Export report").click()
    ab.wait_text(page, r"^report written", 120)
    html = (rig["root"] / "tri" / "report.html").read_text()
    assert html.count('class="overlay-result"') == 3 * len(CAMERAS) == html.count('class="overlay-start"')
    assert "<script" not in html and "src=\"http" not in html         # opens without a server


def test_reopening_restores_frame_camera_and_picks(browser, rig) -> None:
    app, page = rig["app"], rig["page"]
    picks = _state(rig)["picks"]
    page.close()
    app.stop()
    del rig["app"]
    app, page = _open(browser, rig, Session.open("tri", rig["root"]))
    assert page.get_by_role("combobox", name="Frame").input_value() == "1: 001"
    assert page.get_by_role("combobox", name="Camera").input_value() == "CAMERA_05"
    assert app.ctl.picks == picks
    page.get_by_text("Pick points", exact=True).first.click()
    ab.wait_text(page, r"Solved: RMS reprojection error")
    for pk in picks:
        ab.wait_text(page, rf"frame {pk['frame']}: \({pk['uv'][0]:.1f}, {pk['uv'][1]:.1f}\) px")
