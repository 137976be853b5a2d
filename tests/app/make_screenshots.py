"""The app screenshots in README.md and docs/app.md: the demo in headless Chromium after Run, at iteration 1
and at the last iteration.

    .venv/bin/python tests/app/make_screenshots.py [--out docs/img] [--small]

Writes app_iteration_1.png and app_iteration_last.png (PNG, < 400 kB each) and prints what the Iterations panel
showed for each, so the docs can quote it.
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

MAX_BYTES = 400_000


def save_png(rgb, path: Path) -> int:
    for width in (1400, 1200, 1000, 900):
        data = ab.png_bytes(rgb, max_width=width)
        if len(data) < MAX_BYTES:
            path.write_bytes(data)
            return len(data)
    raise RuntimeError(f"{path}: cannot get a PNG under {MAX_BYTES} bytes")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default=str(ab.REPO / "docs" / "img"))
    ap.add_argument("--small", action="store_true", help="the small demo scene (quicker)")
    args = ap.parse_args()
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    from playwright.sync_api import sync_playwright

    root = Path(tempfile.mkdtemp(prefix="calib-app-shots-"))
    app = ab.AppProcess(["demo"] + (["--small"] if args.small else []), root)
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
    return 0


if __name__ == "__main__":
    sys.exit(main())
