"""Driving the app in headless Chromium: server processes, element lookup
by the stable labels, element screenshots and pixel statistics. Used by the browser tests, the docs' screenshots and
``calib_app.app.bench`` (which imports nothing from tests/; it has its own copy of the launch arguments)."""

from __future__ import annotations

import io
import os
import re
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[2]
CHROMIUM_ARGS = ["--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
                 "--disable-background-networking", "--disable-component-update", "--disable-sync"]
URL_RE = re.compile(r"at (http://\S+)")


def chromium_path() -> str | None:
    for p in ("/usr/lib/chromium/chromium", "/usr/bin/chromium", shutil.which("chromium") or ""):
        if p and os.path.exists(p):
            return p
    return None


class AppProcess:
    """``calib-app ARGS --port 0`` as a child process; ``url`` is read from its first output line."""

    def __init__(self, args: list[str], sessions_root: Path, timeout: float = 120.0):
        env = dict(os.environ, CALIB_APP_SESSIONS=str(sessions_root), PYTHONUNBUFFERED="1")
        self.log_path = Path(tempfile.mkstemp(prefix="calib-app-", suffix=".log")[1])
        self._log = open(self.log_path, "w")
        self.proc = subprocess.Popen([sys.executable, "-m", "calib_app", *args, "--port", "0"], cwd=REPO, env=env,
                                     stdout=self._log, stderr=subprocess.STDOUT, text=True)
        self.url = self._wait_url(timeout)

    def _wait_url(self, timeout: float) -> str:
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            m = URL_RE.search(self.log_path.read_text())
            if m:
                return m.group(1)
            if self.proc.poll() is not None:
                raise RuntimeError(f"calib-app exited with {self.proc.returncode}:\n{self.log_path.read_text()}")
            time.sleep(0.2)
        self.stop()
        raise TimeoutError(f"calib-app printed no URL in {timeout} s:\n{self.log_path.read_text()}")

    def log(self) -> str:
        return self.log_path.read_text()

    def stop(self, timeout: float = 30.0) -> int:
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
            try:
                self.proc.wait(timeout)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(10)
        self._log.close()
        return int(self.proc.returncode)


# ------------------------------------------------------------------------------------------------- page helpers
def open_app(browser, url: str, width: int = 1400, height: int = 900):
    """A new page on the app, waiting until the GUI is there and closing the software-WebGL toast."""
    page = browser.new_page(viewport={"width": width, "height": height})
    page.goto(url)
    page.get_by_role("button", name="Run", exact=True).wait_for(timeout=90_000)
    try:
        page.get_by_role("alert").get_by_role("button").first.click(timeout=3000)
    except Exception:  # the toast may not be there; it is cosmetic
        pass
    return page


def button(page, label: str):
    return page.get_by_role("button", name=label, exact=True)


def image(page, label: str):
    """The <img> of a GUI image element with this label."""
    return page.get_by_text(label, exact=True).locator("xpath=..").locator("img")


def image_src(page, label: str) -> str:
    return image(page, label).get_attribute("src") or ""


def wait_image_change(page, label: str, old_src: str, timeout: float = 30.0) -> str:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        src = image_src(page, label)
        if src and src != old_src:
            return src
        time.sleep(0.05)
    raise TimeoutError(f"image {label!r} did not change in {timeout} s")


def row_input(page, label: str):
    """The visible text input in the row of a labelled control (slider, number)."""
    return page.locator("label", has_text=re.compile(f"^{re.escape(label)}$")).locator(
        "xpath=ancestor::div[.//input[@type='text']][1]").locator("input[type='text']").first


def set_slider(page, label: str, value: int) -> None:
    box = row_input(page, label)
    box.fill(str(value))
    box.press("Enter")


def select(page, label: str, option: str) -> None:
    page.get_by_role("combobox", name=label).click()
    page.get_by_role("option", name=option, exact=True).click()


def result_T(page) -> np.ndarray:
    """The 4x4 T_cam_lidar shown in the Result panel (its only table)."""
    cells = page.locator("table").first.locator("td").all_inner_texts()
    return np.array([float(c) for c in cells], dtype=np.float64).reshape(4, 4)


def wait_text(page, pattern: str, timeout: float = 60.0) -> None:
    page.get_by_text(re.compile(pattern)).first.wait_for(timeout=timeout * 1000)


def screenshot_array(locator) -> np.ndarray:
    """Element screenshot -> (H, W, 3) uint8 RGB."""
    import cv2

    png = locator.screenshot()
    bgr = cv2.imdecode(np.frombuffer(png, np.uint8), cv2.IMREAD_COLOR)
    return np.ascontiguousarray(bgr[:, :, ::-1])


def coloured_fraction(rgb: np.ndarray, min_chroma: int = 40) -> float:
    """Fraction of pixels that are clearly coloured (max - min channel >= min_chroma): 0 for a blank or grey
    picture."""
    a = np.asarray(rgb, dtype=np.int16)
    return float(((a.max(axis=2) - a.min(axis=2)) >= min_chroma).mean())


def changed_fraction(a: np.ndarray, b: np.ndarray, tol: int = 30) -> float:
    """Fraction of pixels that differ by more than ``tol`` in some channel (same-size images)."""
    h, w = min(a.shape[0], b.shape[0]), min(a.shape[1], b.shape[1])
    d = np.abs(a[:h, :w].astype(np.int16) - b[:h, :w].astype(np.int16)).max(axis=2)
    return float((d > tol).mean())


def png_bytes(rgb: np.ndarray, max_width: int | None = None) -> bytes:
    import cv2

    if max_width is not None and rgb.shape[1] > max_width:
        s = max_width / rgb.shape[1]
        rgb = cv2.resize(rgb, (max_width, int(round(rgb.shape[0] * s))), interpolation=cv2.INTER_AREA)
    ok, buf = cv2.imencode(".png", np.ascontiguousarray(rgb[:, :, ::-1]), [cv2.IMWRITE_PNG_COMPRESSION, 9])
    assert ok
    return io.BytesIO(buf.tobytes()).getvalue()
