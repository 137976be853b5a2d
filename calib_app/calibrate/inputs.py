"""What a calibration reads: the files of one frame (``load_inputs``), the network checkpoint (``LearnedModel``) and
the network's view of a frame (``learned_frame``)."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from calib_app.calibrate.config import FEATURE_SCORERS, SHIPPED_CHECKPOINT
from calib_app.data.protocol import (
    ProtocolConfig,
    network_scale,
    protocol_config,
    resize_crop,
    sample_fixed,
    voxel_downsample,
)
from calib_app.errors import InputError
from calib_app.geometry.camera import PinholeCamera
from calib_app.io.clouds import read_cloud
from calib_app.io.extrinsics import read_extrinsic
from calib_app.io.images import read_image, undistorted_image
from calib_app.io.intrinsics import check_image_matches, read_intrinsics
from calib_app.mafree.model.mafree import load_model, read_checkpoint
from calib_app.retrieval.frames import Frame


@dataclass(frozen=True, eq=False)
class CalibrationInputs:
    """What ``calibrate`` reads: cloud (io.clouds.Cloud), image (H, W, 3) uint8 RGB, camera, T_init (4, 4) or None,
    paths {role: path}."""

    cloud: Any
    image: np.ndarray
    camera: PinholeCamera
    T_init: np.ndarray | None
    paths: dict[str, str]

    def frame(self):
        return Frame(points=self.cloud.points, image=self.image, camera=self.camera, intensity=self.cloud.intensity,
                     ring=self.cloud.ring)


def load_inputs(cloud: str | Path, image: str | Path, intrinsics: str | Path,
                init: str | Path | None = None) -> CalibrationInputs:
    """Read and cross-check the input files; InputError (naming the file) on any problem."""
    c = read_cloud(cloud)
    img = read_image(image)
    h, w = img.shape[:2]
    camera = read_intrinsics(intrinsics, image_size=(w, h))
    check_image_matches(camera, img, image, intrinsics)
    T_init = None if init is None else read_extrinsic(init)
    paths = {"cloud": str(cloud), "image": str(image), "intrinsics": str(intrinsics)}
    if init is not None:
        paths["init"] = str(init)
    return CalibrationInputs(c, img, camera, T_init, paths)


@dataclass(frozen=True, eq=False)
class LearnedModel:
    """A loaded MaFreeI2P network and the protocol view it was trained on (``data``: a ProtocolConfig)."""

    model: Any
    data: Any
    path: str


def default_checkpoint() -> Path | None:
    """The shipped checkpoint (static/checkpoints/mafree_small_real.pt) when present."""
    return SHIPPED_CHECKPOINT if SHIPPED_CHECKPOINT.is_file() else None


def load_learned_model(path: str | Path) -> LearnedModel:
    """Load a checkpoint (torch.load weights_only=True); InputError when it is missing or unreadable."""
    path = Path(path)
    ckpt = read_checkpoint(path)  # InputError for missing / foreign / non-weights_only files
    model = load_model(path)
    data = (ckpt.get("train_config") or {}).get("data")
    cfg = ProtocolConfig.from_dict(data, f"{path}:train_config.data") if data else protocol_config("paper", "small")
    return LearnedModel(model, cfg, str(path))


def resolve_checkpoint(method: str, checkpoint: str | Path | None, has_init: bool) -> Path | None:
    """The checkpoint a run will use: the one given, else the shipped one when the plan wants the network.

    InputError when ``method`` needs the network (learned, distance) and no checkpoint exists."""
    if checkpoint is not None:
        return Path(checkpoint)
    if method in FEATURE_SCORERS:
        found = default_checkpoint()
        if found is None:
            raise InputError(None, f"--method {method} needs a model checkpoint: pass --checkpoint FILE (the shipped "
                                   f"{SHIPPED_CHECKPOINT.relative_to(SHIPPED_CHECKPOINT.parents[2])} is missing)")
        return found
    if method == "auto" and not has_init:
        return default_checkpoint()
    return None


def learned_frame(frame, data, seed: int = 0):
    """The network's view of a raw Frame (LiDAR frame, full image): undistorted, resized by
    ``protocol.network_scale`` (``data.resize``, or the factor that gives ``data.focal_px``; at least the smallest
    factor that still covers the crop) and centre-cropped to ``data.crop``; the
    scan voxelised (``data.voxel_size``) and sampled to ``data.num_points`` with a generator seeded by ``seed``.
    Points stay in the LiDAR frame."""
    img, cam = undistorted_image(frame.image, frame.camera)
    img, cam = resize_crop(img, cam, network_scale(cam, data), data.crop, None)
    pts, inten = voxel_downsample(frame.points, frame.intensity, data.voxel_size)
    keep = sample_fixed(len(pts), data.num_points, np.random.default_rng(seed))
    return Frame(points=pts[keep], image=img, camera=cam, intensity=inten[keep])
