"""The engine's inputs: one camera image with one LiDAR scan (``Frame``), several frames of one rig sharing one
extrinsic (``MultiFrame``), and frame-wise helpers (``map_frames``, de-skewed copies)."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import torch

from calib_app.geometry.camera import PinholeCamera
from calib_app.io.deskew import deskew


@dataclass(frozen=True, eq=False)
class Frame:
    """One camera image and one LiDAR scan.

    points: (N, 3) float32 LiDAR frame; intensity: (N,) float32 or None; image: (H, W, 3) uint8 RGB;
    camera: PinholeCamera of that image (width W, height H); meta: free-form extras;
    ring: (N,) int64 laser ring of each point when the cloud file gives it (io.clouds), else None: the edge scorer
    then reads the rings from the scan order or the elevation.
    """

    points: np.ndarray
    image: np.ndarray
    camera: PinholeCamera
    intensity: np.ndarray | None = None
    meta: dict[str, Any] = field(default_factory=dict)
    ring: np.ndarray | None = None

    def __post_init__(self) -> None:
        pts = np.asarray(self.points, dtype=np.float32)
        if pts.ndim != 2 or pts.shape[1] != 3 or len(pts) == 0:
            raise ValueError(f"points must be (N, 3) with N > 0, got {pts.shape}")
        if not np.all(np.isfinite(pts)):
            raise ValueError("points contain non-finite values")
        img = np.asarray(self.image)
        if img.ndim != 3 or img.shape[2] != 3 or img.dtype != np.uint8:
            raise ValueError(f"image must be (H, W, 3) uint8, got {img.shape} {img.dtype}")
        if not isinstance(self.camera, PinholeCamera):
            raise ValueError(f"camera must be a PinholeCamera, got {type(self.camera).__name__}")
        if (self.camera.width, self.camera.height) != (img.shape[1], img.shape[0]):
            raise ValueError(f"camera is {self.camera.width}x{self.camera.height} but the image is "
                             f"{img.shape[1]}x{img.shape[0]}")
        object.__setattr__(self, "points", pts)
        object.__setattr__(self, "image", img)
        if self.intensity is not None:
            inten = np.asarray(self.intensity, dtype=np.float32).reshape(-1)
            if len(inten) != len(pts):
                raise ValueError(f"intensity must be (N={len(pts)},), got {np.shape(self.intensity)}")
            object.__setattr__(self, "intensity", inten)
        if self.ring is not None:
            ring = np.asarray(self.ring, dtype=np.int64).reshape(-1)
            if len(ring) != len(pts):
                raise ValueError(f"ring must be (N={len(pts)},), got {np.shape(self.ring)}")
            object.__setattr__(self, "ring", ring)

    def image_tensor(self) -> torch.Tensor:
        """(1, 3, H, W) float32 in [0, 1]."""
        return torch.from_numpy(self.image).permute(2, 0, 1).unsqueeze(0).float().div_(255.0)  # (1, 3, H, W)


@dataclass(frozen=True, eq=False)
class MultiFrame:
    """frames: the rig's frames (retrieval ``Frame``s), all with the same T_cam_lidar."""

    frames: tuple

    def __post_init__(self) -> None:
        if len(self.frames) < 1:
            raise ValueError("MultiFrame needs at least one frame")
        object.__setattr__(self, "frames", tuple(self.frames))

    def __len__(self) -> int:
        return len(self.frames)


def map_frames(frame, fn):
    """``fn`` applied to every frame of a MultiFrame (a MultiFrame back), or to the one frame."""
    if isinstance(frame, MultiFrame):
        return dataclasses.replace(frame, frames=tuple(fn(f) for f in frame.frames))
    return fn(frame)


def deskewed_frames(frame, speed, sweep_hz: float = 10.0, clockwise: bool = True):
    """``deskewed_frame`` on one frame or on every frame of a MultiFrame; ``speed`` is one speed (m/s) for all,
    or a tuple with one per frame."""
    if isinstance(speed, tuple):
        frames = frame.frames if isinstance(frame, MultiFrame) else (frame,)
        if len(speed) != len(frames):
            raise ValueError(f"{len(speed)} speeds for {len(frames)} frame(s)")
        out = tuple(deskewed_frame(f, v, sweep_hz, clockwise) for f, v in zip(frames, speed))
        return dataclasses.replace(frame, frames=out) if isinstance(frame, MultiFrame) else out[0]
    return map_frames(frame, lambda f: deskewed_frame(f, speed, sweep_hz, clockwise))


def deskewed_frame(frame, speed_mps: float, sweep_hz: float = 10.0, clockwise: bool = True):
    """The engine's Frame with its points de-skewed (``deskew``), every other field (intensity, ring, ...) kept; the
    frame itself when speed_mps is 0."""
    if float(speed_mps) == 0.0:
        return frame
    return dataclasses.replace(frame, points=deskew(frame.points, speed_mps, sweep_hz, clockwise))
