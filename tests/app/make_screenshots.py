"""The app screenshots in README.md and docs/app.md: the demo in headless Chromium after Run, at iteration 1
and at the last iteration; and a real rig (../shared/data/real/tri_dgp_scene_01, two cameras): the Overlay view, its
zoom, four picked pairs after Solve, and the exported report.

    .venv/bin/python tests/app/make_screenshots.py [--out docs/img] [--small] [--only demo|rig]

Writes app_iteration_1.png, app_iteration_last.png, app_overlay_view.jpg, app_overlay_zoom.jpg, app_picks.jpg and
app_report.jpg (PNG / JPEG, < 400 kB each) and prints what the panels showed, so the docs can quote it.
"""

from __future__ import annotations

import argparse
import re
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

import app_browser as ab  # noqa: E402
import numpy as np  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from kitti_data import REAL_RIGS  # noqa: E402

MAX_BYTES = 400_000


def save_png(rgb, path: Path) -> int:
    for width in (1400, 1200, 1000, 900):
        data = ab.png_bytes(rgb, max_width=width)
        if len(data) < MAX_BYTES:
            path.write_bytes(data)
            return len(data)
    raise RuntimeError(f"{path}: cannot get a PNG under {MAX_BYTES} bytes")


def save_jpeg(rgb, path: Path) -> int:
    """A photo-like screenshot (the Overlay view) as JPEG, 1400 px wide at most, < MAX_BYTES."""
    import cv2

    if rgb.shape[1] > 1400:
        rgb = cv2.resize(rgb, (1400, round(rgb.shape[0] * 1400 / rgb.shape[1])), interpolation=cv2.INTER_AREA)
    for quality in (88, 80, 70):
        ok, buf = cv2.imencode(".jpg", np.ascontiguousarray(rgb[:, :, ::-1]), [cv2.IMWRITE_JPEG_QUALITY, quality])
        if ok and len(buf) < MAX_BYTES:
            path.write_bytes(buf.tobytes())
            return len(buf)
    raise RuntimeError(f"{path}: cannot get a JPEG under {MAX_BYTES} bytes")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default=str(ab.REPO / "docs" / "img"))
    ap.add_argument("--small", action="store_true", help="the small demo scene (quicker)")
    ap.add_argument("--only", choices=("demo", "rig"), help="only the demo's or only the rig's screenshots")
    args = ap.parse_args()
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    if args.only != "rig":
        demo_shots(out, args.small)
    if args.only != "demo":
        rig_shots(out, REAL_RIGS / "tri_dgp_scene_01")
    return 0


def demo_shots(out: Path, small: bool) -> None:
    from playwright.sync_api import sync_playwright

    root = Path(tempfile.mkdtemp(prefix="calib-app-shots-"))
    app = ab.AppProcess(["demo"] + (["--small"] if small else []), root)
    try:
        with sync_playwright() as p:
            browser = p.chromium.launch(executable_path=ab.chromium_path(), headless=True, args=ab.CHROMIUM_ARGS)
            page = ab.open_app(browser, app.url, width=1600, height=1000)
            ab.button(page, "Run").click()
            ab.wait_text(page, r"^done", 300)
            done = page.get_by_text(re.compile(r"^done")).first.locator("xpath=..").inner_text()
            n = int(re.search(r"(\d+) iterations in", done)[1])
            for k, name in ((1, "app_iteration_1.png"), (n, "app_iteration_last.png")):
                ab.set_slider(page, "Iteration", k)
                ab.wait_text(page, rf"^iteration {k} / {n}")
                time.sleep(3.0)  # SwiftShader: let the new sample grid and images draw
                rgb = ab.screenshot_array(page)
                size = save_png(rgb, out / name)
                info = page.get_by_text(re.compile(rf"^iteration {k} / {n}")).first.locator("xpath=..").inner_text()
                print(f"{name}: {size} bytes\n  {info.replace(chr(10), chr(10) + '  ')}")
            print("log:", app.log().splitlines()[0])
            browser.close()
    finally:
        app.stop()
    from calib_app.app import engine
    from calib_app.app.controller import SessionController
    from calib_app.sessions import Session

    ctl = SessionController.open(Session.open("demo", root))
    run = ctl.session.state["runs"][-1]
    e0 = ctl.error(ctl.pose_at(0))
    print(f"start: error vs GT: RRE {e0['rre_deg']:.3f}° · RTE {100 * e0['rte_m']:.2f} cm")
    for name, T in (("ground truth", ctl.scene.T_gt), ("start", ctl.pose_at(0)), ("result", ctl.trace.T_final)):
        print(f"{run['method']} score at the {name}: {engine.score_pose(run['method'], ctl.scene, T, T):.4f}")


def _rig_session(root: Path, rig_dir: Path):
    """A session of the rig's frames and two cameras, each starting 1 deg (yaw) from the rig's reference, with four
    pairs on CAMERA_05's frame 1 (image pixels where the reference projects four LiDAR points) solved by PnP: what
    four clicks in the image and the cloud give (tests/app/test_app_browser_rig.py makes them by real clicks)."""
    from calib_app.app.controller import SessionController
    from calib_app.app.launch import create_rig_session, rig_frames
    from calib_app.geometry.se3 import make_T, rot_y

    frames, cams = rig_frames(rig_dir, ["CAMERA_01", "CAMERA_05"])
    off = make_T(rot_y(np.radians(1.0)), np.zeros(3))
    inits = {c: off @ np.asarray(frames[0]["views"][c]["T_gt"]) for c in cams}
    session = create_rig_session("tri", frames, cams, T_inits=inits, root=root, source=str(rig_dir))
    ctl = SessionController.open(session)
    ctl.show_view(1, "CAMERA_05")
    ctl = SessionController.open(session)
    sc, T = ctl.scene, ctl.scene.T_gt
    pc = sc.points.astype(np.float64) @ T[:3, :3].T + T[:3, 3]
    uv, _ = sc.camera.project(np.where(pc[:, 2:] > 0.1, pc, 1.0))
    for qu, qv in ((0.25, 0.6), (0.75, 0.6), (0.3, 0.8), (0.7, 0.85)):
        target = np.array([qu * sc.camera.width, qv * sc.camera.height])
        ok = (pc[:, 2] > 4) & (pc[:, 2] < 40)
        k = int(np.flatnonzero(ok)[np.argmin(np.linalg.norm(uv[ok] - target, axis=1))])
        ctl.add_pick(tuple(uv[k]), tuple(float(x) for x in sc.points[k]))
    result = ctl.solve_picks()
    ctl.flush()
    print(f"picks: PnP RMS {result.rms_px:.2f} px; errors {np.round(result.errors_px, 2).tolist()} px")


def rig_shots(out: Path, rig_dir: Path) -> None:
    from playwright.sync_api import sync_playwright

    root = Path(tempfile.mkdtemp(prefix="calib-app-shots-rig-"))
    _rig_session(root, rig_dir)
    app = ab.AppProcess(["serve", "--session", "tri"], root)
    try:
        with sync_playwright() as p:
            browser = p.chromium.launch(executable_path=ab.chromium_path(), headless=True, args=ab.CHROMIUM_ARGS)
            page = ab.open_app(browser, app.url, width=1600, height=1000)
            page.get_by_role("checkbox", name="Overlay view").check()
            time.sleep(4.0)
            print("app_overlay_view.jpg:", save_jpeg(ab.screenshot_array(page), out / "app_overlay_view.jpg"), "bytes")
            ab.set_slider(page, "Zoom", 6)
            ab.row_input(page, "Pan x").fill("0.62")
            ab.row_input(page, "Pan x").press("Enter")
            time.sleep(3.0)
            print("app_overlay_zoom.jpg:", save_jpeg(ab.screenshot_array(page), out / "app_overlay_zoom.jpg"), "bytes")
            ab.set_slider(page, "Zoom", 1)
            page.get_by_text("Pick points", exact=True).first.click()
            ab.wait_text(page, r"^Solved: RMS reprojection error")
            page.get_by_text("Pick points", exact=True).first.scroll_into_view_if_needed()
            time.sleep(3.0)
            print("app_picks.jpg:", save_jpeg(ab.screenshot_array(page), out / "app_picks.jpg"), "bytes")
            ab.button(page, "Export report").click()
            ab.wait_text(page, r"^report written", 300)
            report = browser.new_page(viewport={"width": 1400, "height": 1000})
            report.goto((root / "tri" / "report.html").as_uri())
            time.sleep(1.0)
            print("app_report.jpg:", save_jpeg(ab.screenshot_array(report), out / "app_report.jpg"), "bytes")
            browser.close()
    finally:
        app.stop()


if __name__ == "__main__":
    sys.exit(main())
