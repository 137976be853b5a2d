"""App benchmark (not a test): nudge -> overlay server time, the same while a Run is going, and the first render of
the demo in headless Chromium (when playwright and Chromium are installed).

    from calib_app.app.bench import benchmark_app
    print(benchmark_app())          # or: calib-app bench --app [--small] [--json out.json]
    calib-app bench --app --overlay-view [--rig DIR]     # only the Overlay view's nudge (the demo and a real rig)
"""

from __future__ import annotations

import os
import re
import shutil
import signal
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import cv2
import numpy as np

from calib_app.app import render
from calib_app.app.controller import SessionController
from calib_app.app.demo import create_demo_session
from calib_app.app.launch import create_rig_session, limit_blas_threads, rig_frames
from calib_app.app.server import CalibApp
from calib_app.app.views import OVERLAY_MAX_WIDTH
from calib_app.overlay import draw_overlay

CHROMIUM_ARGS = ["--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
                 "--disable-background-networking", "--disable-component-update", "--disable-sync"]


def _stats(xs: list[float]) -> dict[str, float]:
    xs = sorted(xs)
    return {"n": len(xs), "median_ms": 1000 * statistics.median(xs), "p90_ms": 1000 * xs[int(0.9 * (len(xs) - 1))],
            "max_ms": 1000 * xs[-1]}


def _nudges(app: Any, n: int) -> list[float]:
    out = []
    for i in range(n):
        axis = ("yaw", "pitch", "roll", "x", "y", "z")[i % 6]
        app._on_nudge(axis, f"{axis} " + ("+" if i % 2 == 0 else "-"))  # what the button callback does
        if not app.wait_idle(30):
            raise TimeoutError("nudge not drawn in 30 s")
        out.append(app.timings["nudge_to_overlay"])
    return out


VIEW_BENCH_SIZE = (1920, 1200)


def _overlay_view_nudges(app: Any, n: int) -> dict[str, Any]:
    """Nudge -> the redrawn full-size Overlay view (a VIEW_BENCH_SIZE main area), server time: the overlay at the
    image's resolution, zoomed into the view and JPEG-encoded for viser. One second between nudges, as a person
    presses keys; ``held_key``: 0.1 s apart, as a held key repeats (the live score waits for the pause)."""
    app.canvas_size = VIEW_BENCH_SIZE
    app.gui.cb_overlay_view.value = True
    app.submit(app.cmd.overlay_view)
    app.wait_idle(30)
    times, held = [], []
    for i in range(n):
        time.sleep(1.0)
        times += _nudges(app, 1)
    for i in range(n):
        time.sleep(0.1)
        held += _nudges(app, 1)
    view = app.views.last_view
    app.gui.cb_overlay_view.value = False
    app.submit(app.cmd.overlay_view)
    app.wait_idle(30)
    return {"view": [int(view.shape[1]), int(view.shape[0])], "image": list(app.ctl.scene.camera.size),
            "points": int(len(app.ctl.scene.points)), **_stats(times), "held_key": _stats(held)}


def default_view_rig() -> Path:
    """The real 1920x1200 rig the Overlay view is timed on: opencalib_64beam in the shared real data
    ($CALIB_APP_SHARED_DATA, else shared/data beside the checkout or a folder above it)."""
    here = Path(__file__).resolve()
    found = [p / "shared" / "data" for p in here.parents if (p / "shared" / "data").is_dir()]
    data = Path(os.environ["CALIB_APP_SHARED_DATA"]) if os.environ.get("CALIB_APP_SHARED_DATA") else (
        found[0] if found else here.parents[3] / "shared" / "data")
    return data / "real" / "opencalib_64beam"


def _real_overlay_view(n: int, rig: Path | None = None) -> dict[str, Any] | str:
    """The Overlay view benchmark on a real rig's first frame and first camera (default ``default_view_rig()``),
    its reference as the start; a "skipped" string when the default rig is not there."""
    rig = default_view_rig() if rig is None else Path(rig)
    if not rig.is_dir():
        return f"skipped: {rig.name} not found beside the checkout (../shared/data/real)"
    root = Path(tempfile.mkdtemp(prefix="calib-app-bench-view-"))
    try:
        frames, cams = rig_frames(rig)
        cam = next(c for c in cams if c in frames[0]["views"])
        ref = frames[0]["views"][cam]["T_gt"]
        T0 = {} if ref is None else {cam: np.asarray(ref)}
        session = create_rig_session("bench_view", frames[:1], [cam], T_inits=T0, root=root)
        session.claim()
        app = CalibApp(SessionController.open(session), host="127.0.0.1", port=0)
        try:
            app.wait_idle(30)
            return {"rig": rig.name, "camera": cam, **_overlay_view_nudges(app, n)}
        finally:
            app.stop()
    finally:
        shutil.rmtree(root, ignore_errors=True)


def _chromium() -> str | None:
    for p in ("/usr/lib/chromium/chromium", "/usr/bin/chromium", shutil.which("chromium") or ""):
        if p and os.path.exists(p):
            return p
    return None


def _browser_first_render(url: str, timeout: float = 120.0) -> dict[str, float] | str:
    """Seconds from page.goto to the GUI, to the overlay image, and to a drawn 3D view (coloured canvas pixels)."""
    try:
        from playwright.sync_api import sync_playwright
    except ImportError as e:
        return f"skipped: {e}"
    exe = _chromium()
    if exe is None:
        return "skipped: Chromium not installed"
    with sync_playwright() as p:
        browser = p.chromium.launch(executable_path=exe, headless=True, args=CHROMIUM_ARGS)
        try:
            page = browser.new_page(viewport={"width": 1400, "height": 900})
            t0 = time.perf_counter()
            page.goto(url)
            page.get_by_role("button", name="Run", exact=True).wait_for(timeout=timeout * 1000)
            t_gui = time.perf_counter() - t0
            page.get_by_text("Overlay image", exact=True).locator("xpath=..").locator("img").wait_for(
                timeout=timeout * 1000)
            t_overlay = time.perf_counter() - t0
            canvas = page.locator("canvas").first
            t_scene = None
            while time.perf_counter() - t0 < timeout:
                png = canvas.screenshot()
                a = cv2.imdecode(np.frombuffer(png, np.uint8), cv2.IMREAD_COLOR).astype(np.int16)
                if ((a.max(axis=2) - a.min(axis=2)) >= 40).mean() > 0.02:
                    t_scene = time.perf_counter() - t0
                    break
                time.sleep(0.1)
            # a nudge as the browser sees it: click -> new overlay image in the page
            src = page.get_by_text("Overlay image", exact=True).locator("xpath=..").locator("img").get_attribute("src")
            t1 = time.perf_counter()
            page.get_by_role("button", name="Yaw +", exact=True).click()
            img = page.get_by_text("Overlay image", exact=True).locator("xpath=..").locator("img")
            while img.get_attribute("src") == src and time.perf_counter() - t1 < 30:
                time.sleep(0.01)
            t_click = time.perf_counter() - t1
        finally:
            browser.close()
    return {"gui_s": t_gui, "overlay_s": t_overlay, "scene_drawn_s": t_scene if t_scene is not None else float("nan"),
            "nudge_click_to_new_overlay_s": t_click}


def _demo_in_browser(root: Path, small: bool) -> dict[str, float] | str:
    """``calib-app demo`` as a user starts it (its own process), then the first render in headless Chromium."""
    args = [sys.executable, "-m", "calib_app", "demo", "--port", "0", "--session", "bench_browser",
            "--sessions-root", str(root)] + (["--small"] if small else [])
    log = root / "demo.log"
    with open(log, "w") as f:
        proc = subprocess.Popen(args, stdout=f, stderr=subprocess.STDOUT, env={**os.environ, "PYTHONUNBUFFERED": "1"})
    try:
        end = time.monotonic() + 120
        url = None
        while url is None and time.monotonic() < end and proc.poll() is None:
            m = re.search(r"at (http://\S+)", log.read_text())
            url = m.group(1) if m else None
            time.sleep(0.2)
        if url is None:
            return f"skipped: calib-app demo printed no URL ({log.read_text()[-300:]})"
        return _browser_first_render(url)
    finally:
        proc.send_signal(signal.SIGTERM)
        proc.wait(30)


def _median_ms(fn, n: int = 10) -> float:
    ts = []
    for _ in range(n):
        t0 = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t0)
    return 1000 * statistics.median(ts)


def _overlay_and_blas(scene: Any) -> dict[str, float]:
    """The overlay at display size drawn by calib_app.overlay.draw_overlay vs render.overlay_dots, and one
    (N, 3) @ (3, 3) product with numpy's OpenBLAS on its default threads vs one thread."""
    cam, _ = render.display_camera(scene.camera, OVERLAY_MAX_WIDTH)
    img = render.resize_for_display(scene.image, scene.camera, cam)
    out = {"draw_overlay_ms": _median_ms(lambda: draw_overlay(img, scene.points, cam, scene.T_cam_lidar, alpha=0.8)),
           "overlay_dots_ms": _median_ms(lambda: render.overlay_dots(img, scene.points, cam, scene.T_cam_lidar,
                                                                     alpha=0.8))}
    p = np.asarray(scene.points, dtype=np.float64)
    R = np.asarray(scene.T_cam_lidar)[:3, :3]
    limit_blas_threads(os.cpu_count() or 1)
    out[f"matmul_{len(p)}x3_blas_{os.cpu_count()}_threads_ms"] = _median_ms(lambda: p @ R.T)
    limit_blas_threads(1)
    out[f"matmul_{len(p)}x3_blas_1_thread_ms"] = _median_ms(lambda: p @ R.T)
    return out


def benchmark_overlay_view(small: bool = False, n_nudges: int = 15, rig: str | Path | None = None) -> dict[str, Any]:
    """Only the Overlay view: nudge -> the redrawn full-size view at VIEW_BENCH_SIZE, on the demo frame
    (``overlay_view_nudge``) and on a real rig's first frame (``overlay_view_nudge_real``, ``default_view_rig()``
    unless ``rig``), server time."""
    blas_limited = limit_blas_threads(1)
    root = Path(tempfile.mkdtemp(prefix="calib-app-bench-"))
    try:
        session = create_demo_session("bench", root, small=small)
        session.claim()
        app = CalibApp(SessionController.open(session), host="127.0.0.1", port=0)
        try:
            app.wait_idle(30)
            out: dict[str, Any] = {"blas_threads_limited": blas_limited,
                                   "overlay_view_nudge": _overlay_view_nudges(app, n_nudges)}
        finally:
            app.stop()
    finally:
        shutil.rmtree(root, ignore_errors=True)
    out["overlay_view_nudge_real"] = _real_overlay_view(n_nudges, rig)
    return out


def benchmark_app(small: bool = False, n_nudges: int = 30, browser: bool = True) -> dict[str, Any]:
    """Measure the app on a fresh demo session (full-size demo unless ``small``) in a temporary folder.

    Returns {"scene": ..., "nudge_to_overlay": stats, "nudge_to_overlay_during_run": stats, "run_s": ...,
    "overlay_view_nudge" / "overlay_view_nudge_real": the Overlay view (``benchmark_overlay_view``),
    "browser_first_render": {...} or a "skipped" string}. Server times run from the button callback to the new
    overlay image handed to viser (drawing and JPEG encoding included, network excluded); the browser numbers are
    for ``calib-app demo`` in its own process, seconds from page.goto.
    """
    blas_limited = limit_blas_threads(1)  # as start_app does
    root = Path(tempfile.mkdtemp(prefix="calib-app-bench-"))
    try:
        t0 = time.perf_counter()
        session = create_demo_session("bench", root, small=small)
        t_make = time.perf_counter() - t0
        session.claim()
        ctl = SessionController.open(session)
        app = CalibApp(ctl, host="127.0.0.1", port=0)
        try:
            out: dict[str, Any] = {"scene": {"points": int(len(ctl.scene.points)), "image": list(ctl.scene.camera.size),
                                             "method": ctl.method, "make_demo_s": t_make},
                                 "blas_threads_limited": blas_limited}
            app.wait_idle(30)

            out["draw"] = _overlay_and_blas(SimpleNamespace(camera=ctl.scene.camera, image=ctl.scene.image,
                                                            points=ctl.scene.points, T_cam_lidar=ctl.T_current))
            _nudges(app, 3)  # warm up (first JPEG encode, caches)
            out["nudge_to_overlay"] = _stats(_nudges(app, n_nudges))
            out["overlay_draw"] = {"last_ms": 1000 * app.timings["overlay_draw"]}
            out["overlay_view_nudge"] = _overlay_view_nudges(app, max(5, n_nudges // 3))
            t0 = time.perf_counter()
            app._on_run()
            during = []
            while app.running:
                during += _nudges(app, 1)
            app.wait_idle(60)
            out["run_s"] = time.perf_counter() - t0
            out["nudge_to_overlay_during_run"] = _stats(during) if during else "run ended before a nudge"
        finally:
            app.stop()
        out["overlay_view_nudge_real"] = _real_overlay_view(max(5, n_nudges // 3))
        out["browser_first_render"] = _demo_in_browser(root, small) if browser else "skipped"
    finally:
        shutil.rmtree(root, ignore_errors=True)
    return out

