"""The app in a real headless Chromium: the demo, Run, stepping iterations, nudging, Undo, Accept, Save, two tabs, and
a restart with --session. Small scene (<= 20k points, 620x188) so SwiftShader keeps up."""

from __future__ import annotations

import json
import time
from pathlib import Path

import app_browser as ab
import numpy as np
import pytest

from calib_app.geometry.se3 import invert, rot_y
from calib_app.io.calibration import read_calibration

pytestmark = [pytest.mark.browser, pytest.mark.slow]


@pytest.fixture(scope="module")
def root(tmp_path_factory) -> Path:
    return tmp_path_factory.mktemp("browser_sessions")


@pytest.fixture(scope="module")
def demo(root):
    app = ab.AppProcess(["demo", "--small", "--max-points", "20000"], root)
    yield app
    app.stop()


def state(root: Path) -> dict:
    return json.loads((root / "demo" / "session.json").read_text())


def wait_for(pred, timeout: float = 30.0, what: str = "condition"):
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        v = pred()
        if v is not None and v is not False and not (isinstance(v, (list, dict, str)) and not v):
            return v
        time.sleep(0.1)
    raise TimeoutError(f"{what} not reached in {timeout} s")


def wait_T_change(page, T_old: np.ndarray, timeout: float = 30.0) -> np.ndarray:
    return wait_for(lambda: (lambda T: T if not np.array_equal(T, T_old) else None)(ab.result_T(page)), timeout,
                    "a new T_cam_lidar in the Result panel")


def test_demo_session_end_to_end(browser, demo, root):
    page = ab.open_app(browser, demo.url)
    canvas = page.locator("canvas").first
    # --- first render: the 3D view and the overlay are not blank
    wait_for(lambda: ab.coloured_fraction(ab.screenshot_array(canvas)) > 0.02, 60, "coloured pixels in the 3D view")
    overlay = ab.screenshot_array(ab.image(page, "Overlay image"))
    assert ab.coloured_fraction(overlay) > 0.05
    assert "method edge (" in demo.log()  # the demo says which method it uses (edge: it has an initial guess)

    # --- Run (pressed twice: the second press is ignored), then wait for completion
    ab.button(page, "Run").click()
    ab.button(page, "Run").click()
    ab.wait_text(page, r"^done", 120)
    st = state(root)
    from calib_app.edges.scorer import fine_schedule

    assert [r["id"] for r in st["runs"]] == ["run_001"]
    assert st["runs"][0]["n_iterations"] == fine_schedule().n_iterations  # edge's own plan, as `calibrate --init`
    assert (root / "demo" / "traces" / "run_001.npz").is_file()
    n = st["runs"][0]["n_iterations"]

    # --- move Iteration: the heatmap and the sample grid change
    src = ab.image_src(page, "Translation heatmap")
    ab.set_slider(page, "Iteration", 1)
    ab.wait_text(page, rf"^iteration 1 / {n}")
    ab.wait_image_change(page, "Translation heatmap", src)
    time.sleep(1.5)  # let SwiftShader draw the new sample grid
    heat1, scene1 = ab.screenshot_array(ab.image(page, "Translation heatmap")), ab.screenshot_array(canvas)
    src = ab.image_src(page, "Translation heatmap")
    ab.set_slider(page, "Iteration", n)
    ab.wait_text(page, rf"^iteration {n} / {n}")
    ab.wait_image_change(page, "Translation heatmap", src)
    time.sleep(1.5)
    heat_n, scene_n = ab.screenshot_array(ab.image(page, "Translation heatmap")), ab.screenshot_array(canvas)
    assert ab.coloured_fraction(heat1) > 0.2 and ab.coloured_fraction(heat_n) > 0.2
    assert ab.changed_fraction(heat1, heat_n) > 0.05
    assert ab.changed_fraction(scene1, scene_n) > 0.0005  # the sampling region shrinks (a small part of the view)
    assert state(root)["view"] == {"run": "run_001", "iteration": n}

    # --- nudge yaw by 0.5 deg: T changes by exactly T_delta = Ry(0.5 deg)
    ab.select(page, "Rotation step (deg)", "0.5")
    wait_for(lambda: state(root)["extra"].get("rotation_step_deg") == 0.5, 10, "the step saved")
    T_before, T_before_exact = ab.result_T(page), np.array(state(root)["T_current"])
    ab.button(page, "Yaw +").click()
    T_after = wait_T_change(page, T_before)
    R = np.eye(4)
    R[:3, :3] = rot_y(np.radians(0.5))
    np.testing.assert_allclose(T_after, R @ T_before, atol=2e-6)  # the display has 6 decimals
    T_after_exact = np.array(wait_for(lambda: state(root)["T_current"] != T_before_exact.tolist()
                                      and state(root)["T_current"], 10, "the nudge saved"))
    np.testing.assert_allclose(T_after_exact @ invert(T_before_exact), R, atol=1e-12)

    # --- Undo gives the old T back
    ab.button(page, "Undo").click()
    T_undone = wait_T_change(page, T_after)
    np.testing.assert_array_equal(T_undone, T_before)
    wait_for(lambda: np.array_equal(np.array(state(root)["T_current"]), T_before_exact), 10, "the undo saved")

    # --- Check repeatability: the edge method restarted near the shown T; its spread is shown and kept
    ab.button(page, "Check repeatability").click()
    ab.wait_text(page, r"^repeatability \(8 restarts", timeout=120)
    wait_for(lambda: (state(root)["repeatability"] or {}).get("T_cam_lidar") == T_before_exact.tolist(), 10,
             "the check saved")

    # --- Accept, then Save: the YAML on disk holds the accepted T, and the browser gets it as a download
    ab.button(page, "Accept").click()
    ab.wait_text(page, r"^accepted \d")
    with page.expect_download(timeout=30_000) as dl:
        ab.button(page, "Save").click()
    ab.wait_text(page, r"^saved to")
    yaml_path = root / "demo" / "calibration.yaml"
    assert dl.value.suggested_filename == "calibration.yaml"
    assert Path(dl.value.path()).read_bytes() == yaml_path.read_bytes()
    calib = read_calibration(yaml_path)
    np.testing.assert_array_equal(calib.T_cam_lidar, T_before_exact)
    st = state(root)
    assert st["accepted"]["T_cam_lidar"] == T_before_exact.tolist() and st["saved"]["path"] == str(yaml_path)
    events = [json.loads(line)["event"] for line in (root / "demo" / "history.jsonl").read_text().splitlines()]
    assert events[-6:] == ["estimate", "nudge", "undo", "repeatability", "accept", "save"]
    assert events.count("run") == 1
    assert calib.provenance["repeatability"]["time"] == st["repeatability"]["time"]  # checked at the saved T

    # --- a second tab sees the same state and can drive it
    page2 = ab.open_app(browser, demo.url)
    np.testing.assert_array_equal(ab.result_T(page2), T_before)
    ab.button(page2, "X +").click()
    T_x = wait_T_change(page, T_before)  # seen in the first tab
    assert T_x[0, 3] == pytest.approx(T_before[0, 3] + 0.01, abs=2e-6)
    np.testing.assert_array_equal(ab.result_T(page2), T_x)
    page2.close()
    k_mid = n - 1  # neither the start nor the last iteration
    ab.set_slider(page, "Iteration", k_mid)
    ab.wait_text(page, rf"^iteration {k_mid} / {n}")
    shown = {"T": ab.result_T(page), "iteration": ab.row_input(page, "Iteration").input_value()}
    page.close()

    # --- restart with --session: the same extrinsic, iteration and run come back
    exact = np.array(wait_for(lambda: state(root)["view"]["iteration"] == k_mid and state(root)["T_current"], 10))
    assert demo.stop() == 0
    again = ab.AppProcess(["serve", "--session", "demo"], root)
    try:
        page = ab.open_app(browser, again.url)
        ab.wait_text(page, rf"^iteration {k_mid} / {n}")
        np.testing.assert_array_equal(ab.result_T(page), shown["T"])
        assert ab.row_input(page, "Iteration").input_value() == shown["iteration"] == str(k_mid)
        np.testing.assert_array_equal(np.array(state(root)["T_current"]), exact)
        ab.wait_text(page, r"^accepted \d{4}-")
        wait_for(lambda: ab.coloured_fraction(ab.screenshot_array(page.locator("canvas").first)) > 0.02, 60,
                 "coloured pixels after the restart")
        page.close()
    finally:
        again.stop()
