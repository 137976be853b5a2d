"""A rig folder (calib_app.io.rig) as one Recording per camera: what ``calib-app calibrate --rig`` calibrates.

For each camera, N frames are picked, spread evenly over that camera's frames that share one calibration (the same
static extrinsic and intrinsics: ``io.rig.same_rig_state``, as the benchmark's windows are). When the folder holds
several calibrations of one camera, the largest group of frames is used (the earliest on a tie) and the pick says so.
Each picked frame keeps its ``motion_T_lidar`` (scan time -> image time), with which ``recordings.to_calibrate``
moves its cloud to the image's time. ``T_init`` is the rig's stored extrinsic of the camera (``static_T_cam_lidar``
of meta.yaml, or T_cam_lidar.txt without motion; for a folder written by ``calib-app frames``, the recording's
/tf_static or dataset calibration), None when the folder has none.

Frame ids come from rig.yaml (``lidar: {frame_id}``, ``cameras: [{name, frame_id}]``, as ``calib-app frames``
writes them); without them the LiDAR is "lidar" and the camera its folder name.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from calib_app.errors import InputError
from calib_app.io.rig import (
    RIG_FILE,
    Rig,
    RigFrame,
    RigView,
    largest_shared_group,
    load_view,
    same_rig_state,
    spread_indices,
)
from calib_app.recordings.frames import RecordedFrame, Recording

DEFAULT_LIDAR_FRAME = "lidar"


@dataclass(frozen=True, eq=False)
class RigPick:
    """The frames picked for one camera: camera (name), views ((RigFrame, RigView) in time order), of (how many frames
    of the rig have an image of the camera), note ('' or why fewer or other frames were taken)."""

    camera: str
    views: tuple[tuple[RigFrame, RigView], ...]
    of: int
    note: str = ""

    @property
    def T_init(self) -> np.ndarray | None:
        """(4, 4) the stored static extrinsic the picked frames share, or None when the folder has none."""
        T = self.views[0][1].static_T_cam_lidar
        return None if T is None else np.asarray(T, dtype=np.float64)

    def table(self) -> str:
        """One line for stderr: which frames, and how many of them carry motion."""
        names = ", ".join(f.name for f, _ in self.views)
        moving = sum(v.has_motion for _, v in self.views)
        motion = f"; {moving} moved to the image's time by motion_T_lidar" if moving else ""
        return f"{self.camera}: picked {len(self.views)} of {self.of} frames ({names}){motion}"


def select_cameras(rig: Rig, names: list[str] | None) -> tuple[str, ...]:
    """The named cameras (all of the rig's without names), in the order given; InputError for an unknown name,
    listing the rig's cameras."""
    if not names:
        return rig.cameras
    for name in names:
        if name not in rig.cameras:
            raise InputError(rig.root, f"--camera {name!r}: no such camera in the rig (cameras: "
                                       f"{', '.join(rig.cameras)})")
    return tuple(dict.fromkeys(names))


def pick_views(rig: Rig, camera: str, n: int) -> RigPick:
    """``n`` frames of ``camera`` spread evenly over its largest group of frames that share one calibration."""
    if n < 1:
        raise InputError(None, f"--frames must be >= 1, got {n}")
    views = rig.views(camera)
    group, n_groups = largest_shared_group(views, lambda a, b: same_rig_state(
        a[1].static_T_cam_lidar, a[1].camera, b[1].static_T_cam_lidar, b[1].camera))
    notes = []
    if n_groups > 1:
        notes.append(f"{camera}'s frames hold {n_groups} different calibrations (extrinsic or intrinsics); "
                     f"used the {len(group)} frames that share the most common one")
    if len(group) < n:
        notes.append(f"{camera}: asked for {n} frames, {len(group)} share one calibration")
    return RigPick(camera, tuple(views[group[i]] for i in spread_indices(len(group), n)), len(views),
                   "; ".join(notes))


def frame_ids(rig: Rig, camera: str) -> tuple[str, str]:
    """(lidar_frame, camera_frame) from rig.yaml's ``lidar.frame_id`` and the camera's ``frame_id``."""
    info: dict[str, Any] = rig.info or {}
    lidar = info.get("lidar")
    lidar_frame = lidar.get("frame_id") if isinstance(lidar, dict) else None
    camera_frame = None
    for entry in info.get("cameras") or ():
        if isinstance(entry, dict) and str(entry.get("name")) == camera:
            camera_frame = entry.get("frame_id")
    for what, v in (("lidar.frame_id", lidar_frame), (f"cameras[{camera}].frame_id", camera_frame)):
        if v is not None and (not isinstance(v, str) or not v.strip()):
            raise InputError(rig.root / RIG_FILE, f"{what} must be a non-empty string, got {v!r}")
    return lidar_frame or DEFAULT_LIDAR_FRAME, camera_frame or camera


def read_rig_camera(rig: Rig, pick: RigPick) -> Recording:
    """The picked frames of one camera as a Recording (clouds and images read; InputError naming a bad file)."""
    lidar_frame, camera_frame = frame_ids(rig, pick.camera)
    frames = []
    for frame, view in pick.views:
        lv = load_view(frame, pick.camera)
        frames.append(RecordedFrame(name=frame.name, cloud=lv.cloud, image=lv.image, scan_s=view.scan_s,
                                    image_s=view.image_s, motion_T_lidar=np.asarray(view.motion_T_lidar, np.float64),
                                    source={"frame": frame.name, "camera": pick.camera}))
    return Recording(source=str(rig.root), kind="rig", camera=pick.views[0][1].camera, camera_name=pick.camera,
                     lidar_frame=lidar_frame, camera_frame=camera_frame, T_init=pick.T_init, frames=tuple(frames),
                     table=pick.table(), topics={}, notes=(pick.note,) if pick.note else ())
