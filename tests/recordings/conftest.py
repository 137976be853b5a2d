"""Fixtures for the recording readers: the shared real rig frames (../shared/data/real) and bags written from them.

Locally a missing ../shared/data/real skips these tests; with CI=true it fails them (the data must be there).
"""

from __future__ import annotations

from pathlib import Path

import pytest
from bag_builder import KITTI_FRAMES, KITTI_RIG, NUSCENES_FRAMES, NUSCENES_RIG, load_sample
from kitti_data import SHARED_DATA, require_shared

REAL = SHARED_DATA / "real"


def _rig(name: str) -> Path:
    return require_shared(REAL / name / "rig.yaml", f"the shared real rig {name}").parent


@pytest.fixture(scope="session")
def kitti_rig() -> Path:
    return _rig(KITTI_RIG)


@pytest.fixture(scope="session")
def nuscenes_rig() -> Path:
    return _rig(NUSCENES_RIG)


@pytest.fixture(scope="session")
def kitti_sample(kitti_rig: Path):
    """Three consecutive KITTI raw frames, clouds downsampled to every 8th point."""
    return load_sample(kitti_rig, "image_02", KITTI_FRAMES)


@pytest.fixture(scope="session")
def kitti_sample_full(kitti_rig: Path):
    """Two KITTI raw frames with their whole clouds (for results against the reference)."""
    return load_sample(kitti_rig, "image_02", KITTI_FRAMES[:2], every=1)


@pytest.fixture(scope="session")
def nuscenes_sample(nuscenes_rig: Path):
    """Three nuScenes keyframes of CAM_FRONT (a moving rig: ego poses at scan and image time)."""
    s = load_sample(nuscenes_rig, "CAM_FRONT", NUSCENES_FRAMES, every=4)
    s.lidar_frame, s.camera_frame = "LIDAR_TOP", "CAM_FRONT"
    return s
