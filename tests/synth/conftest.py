"""Small sensors and a tiny dataset shared by the synth tests (reduced resolution keeps them fast)."""

from __future__ import annotations

import pytest

from calib_app.synth.sensors import CAMERAS, LIDARS

# A quarter-size KITTI camera (K rescaled consistently) and an HDL-64E with every 2nd beam and 4th column.
SMALL_CAMERA = CAMERAS["kitti"].resized(310, 94)
SMALL_LIDAR = LIDARS["hdl64"].reduced(beam_step=2, column_step=4)


@pytest.fixture(scope="session")
def small_camera():
    return SMALL_CAMERA


@pytest.fixture(scope="session")
def small_lidar():
    return SMALL_LIDAR


@pytest.fixture(scope="session")
def tiny_dataset(tmp_path_factory):
    """1 sequence x 2 frames at the real default resolution (hdl64, kitti camera), seed 3."""
    from calib_app.synth.generate import generate_dataset

    root = tmp_path_factory.mktemp("synth") / "ds"
    summary = generate_dataset(root, sequences=1, frames_per_sequence=2, seed=3, progress=False)
    return root, summary
