"""The study's frames, read through the rig reader (calib_app.io.rig): one camera's frames at given positions of the
rig's time order, each undistorted to a pinhole, with its reference extrinsics."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from calib_app.errors import InputError
from calib_app.io.rig import Rig, load_view, read_rig
from calib_app.retrieval.frames import Frame
from calib_app.studies.objectives import pinhole


@dataclass(frozen=True, eq=False)
class StudyView:
    """One camera image of one frame for the study.

    frame: Frame (LiDAR frame at scan time, image undistorted with its own K); T_cam_lidar (4, 4): the reference the
    image agrees with; static_T_cam_lidar (4, 4): the rig's fixed extrinsic; motion_T_lidar (4, 4): scan time ->
    image time (T_cam_lidar = static_T_cam_lidar @ motion_T_lidar); name: "RIG/FRAME/CAMERA".
    """

    frame: Frame
    T_cam_lidar: np.ndarray
    static_T_cam_lidar: np.ndarray
    motion_T_lidar: np.ndarray
    name: str


def matches_rig(name: str, label: str, folder: str) -> bool:
    """Whether a --rigs name picks a selection: its label ("kitti", "nusc") or a prefix of its rig folder."""
    return name == label or folder.startswith(name)


def open_rig(data: Path, folder: str) -> Rig:
    """The rig in ``data / folder`` (InputError naming the folder when it is missing or broken)."""
    path = Path(data) / folder
    if not path.is_dir():
        raise InputError(path, "no such rig folder (the study reads the real rigs of ../shared/data/real)")
    return read_rig(path)


def camera_frames(rig: Rig, camera: str) -> int:
    """How many frames have an image of ``camera`` (InputError when the rig has no such camera)."""
    _check_camera(rig, camera)
    return len(rig.views(camera))


def check_positions(rig: Rig, camera: str, positions: Sequence[int]) -> None:
    """InputError unless the rig has ``camera`` and an image of it at every one of ``positions``."""
    n = camera_frames(rig, camera)
    beyond = [i for i in positions if not 0 <= i < n]
    if beyond:
        raise InputError(rig.root, f"camera {camera} has {n} frames; the study asks for frame {beyond[0]}")


def load_views(rig: Rig, camera: str, positions: Sequence[int]) -> list[StudyView]:
    """The images of ``camera`` at ``positions`` of its frames in time order."""
    check_positions(rig, camera, positions)
    pairs = rig.views(camera)
    out = []
    for i in positions:
        rig_frame, view = pairs[i]
        if view.T_cam_lidar is None:
            raise InputError(view.image_path.parent, "no T_cam_lidar.txt: the study measures against a reference")
        loaded = load_view(rig_frame, camera)
        frame = Frame(points=loaded.cloud.points, image=loaded.image, camera=view.camera,
                      intensity=loaded.cloud.intensity, ring=loaded.cloud.ring)
        out.append(StudyView(pinhole(frame), view.T_cam_lidar, view.static_T_cam_lidar, view.motion_T_lidar,
                             f"{rig.name}/{rig_frame.name}/{camera}"))
    return out


def _check_camera(rig: Rig, camera: str) -> None:
    if camera not in rig.cameras:
        raise InputError(rig.root, f"no camera {camera!r} (cameras: {', '.join(rig.cameras)})")
