"""Fixtures for the app tests: one tiny simulator frame (made once), fresh sessions built from its files, and an
``oracle`` scorer (closeness to the ground truth) so the app logic is tested independently of any real scorer."""

from __future__ import annotations

from pathlib import Path

import app_browser as ab
import numpy as np
import pytest

from calib_app.geometry.se3 import invert, rotation_angle


@pytest.fixture(scope="session")
def demo_inputs(tmp_path_factory: pytest.TempPathFactory):
    """The small demo frame's session (32-beam LiDAR, 620x188 image, <= 8000 points), created once."""
    from calib_app.app.demo import create_demo_session

    root = tmp_path_factory.mktemp("demo_inputs")
    return create_demo_session("frame", root, seed=3, small=True, max_points=8000, method="edge")


@pytest.fixture
def sessions_root(tmp_path: Path) -> Path:
    return tmp_path / "sessions"


@pytest.fixture
def new_session(demo_inputs, sessions_root):
    """A factory for a fresh session on the demo frame's files: new_session(name="s", **overrides)."""
    from calib_app.sessions import Session

    def make(name: str = "s", **kw):
        src = demo_inputs
        args = dict(cloud=src.state["inputs"]["cloud"], image=src.state["inputs"]["image"],
                    intrinsics=src.state["inputs"]["intrinsics"], camera=src.camera(), T_init=src.matrix("T_init"),
                    T_gt=src.matrix("T_gt"), method="oracle", schedule="fine", root=sessions_root)
        args.update(kw)
        return Session.create(name, **args)

    return make


class OracleScorer:
    """Scores candidates by closeness to a known T_gt: -(angle in degrees + 10 * distance in metres)."""

    name = "oracle"

    def __init__(self, T_gt: np.ndarray):
        self.T_gt = np.asarray(T_gt, dtype=np.float64)

    def prepare(self, frame):
        return None

    def score(self, prepared, T_cand, level=None):
        D = np.asarray(T_cand) @ invert(self.T_gt)  # (M, 4, 4)
        return -(np.degrees(rotation_angle(D[:, :3, :3])) + 10.0 * np.linalg.norm(D[:, :3, 3], axis=1))


@pytest.fixture
def oracle(demo_inputs):
    """Registers the ``oracle`` method for this test (it knows the demo frame's ground truth)."""
    from calib_app.retrieval.scorers import register_scorer

    T_gt = demo_inputs.matrix("T_gt")
    register_scorer("oracle", lambda **kw: OracleScorer(T_gt), overwrite=True)
    return T_gt


@pytest.fixture(scope="module")
def browser():
    """A headless Chromium for the browser tests (skipped without playwright or Chromium), one per test module."""
    pw = pytest.importorskip("playwright.sync_api")
    exe = ab.chromium_path()
    if exe is None:
        pytest.skip("Chromium is not installed (make browser-deps)")
    with pw.sync_playwright() as p:
        b = p.chromium.launch(executable_path=exe, headless=True, args=ab.CHROMIUM_ARGS)
        yield b
        b.close()
