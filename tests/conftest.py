"""Shared fixtures: the real KITTI frames and rigs in ../shared/data (skipped when absent, failed under CI=true:
``kitti_data.require_shared``) and small synthetic inputs.

The KITTI frames are CC BY-NC-SA: tests read them in place and never copy them into the repository.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from kitti_data import (  # noqa: F401
    KITTI_FRAME_IDS,
    KITTI_OBJECT,
    REAL_RIGS,
    REPO,
    SHARED_DATA,
    KittiFrame,
    kitti_frame_paths,
    require_shared,
)


def _require(frame: KittiFrame) -> KittiFrame:
    for p in (frame.cloud, frame.image, frame.calib, frame.label):
        require_shared(p, f"KITTI frame {frame.id}")
    return frame


@pytest.fixture(scope="session")
def kitti_object() -> Path:
    """The folder ../shared/data/kitti_object (skipped when absent; CI=true: failed)."""
    return require_shared(KITTI_OBJECT, "KITTI object frames")


@pytest.fixture(scope="session")
def real_rigs() -> Path:
    """The folder ../shared/data/real: four real rigs in the rig layout (calib_app.io.rig; skipped when absent;
    CI=true: failed)."""
    return require_shared(REAL_RIGS / "README.md", "the real rigs").parent


@pytest.fixture(scope="session")
def kitti_frame(kitti_object: Path) -> KittiFrame:
    """Frame 000000 (one pedestrian)."""
    return _require(kitti_frame_paths("000000"))


@pytest.fixture(params=KITTI_FRAME_IDS)
def any_kitti_frame(request: pytest.FixtureRequest, kitti_object: Path) -> KittiFrame:
    """Each of the three frames in turn."""
    return _require(kitti_frame_paths(request.param))


@pytest.fixture
def tmp_dir(tmp_path: Path) -> Path:
    """A fresh empty folder for the test's outputs."""
    return tmp_path


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(0)


@pytest.fixture
def kitti_like_camera():
    """A KITTI-sized undistorted camera (camera 2 of object frame 000001)."""
    from calib_app.geometry.camera import PinholeCamera

    K = np.array([[721.5377, 0.0, 609.5593], [0.0, 721.5377, 172.854], [0.0, 0.0, 1.0]])
    return PinholeCamera(1242, 375, K)


@pytest.fixture(scope="module")
def checkpoint(tmp_path_factory) -> Path:
    """A randomly initialised small MaFreeI2P saved the way ``calib-app train`` saves it."""
    import torch

    from calib_app.mafree.model.mafree import build_model
    from calib_app.train import save_checkpoint, train_preset

    torch.manual_seed(0)
    path = tmp_path_factory.mktemp("ckpt") / "random_small.pt"
    save_checkpoint(path, build_model("small"), train_preset("small"), None, 3, 0, 0, 0, [])
    return path
