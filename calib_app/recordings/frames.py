"""The frames a recording reader hands on: one scan + one image each, their times and the rig's motion between them.

Convention (as in the rig folders of ``../shared/data/real/``): ``motion_T_lidar`` takes points from the LiDAR frame
at scan time to the LiDAR frame at image time, so that the image agrees with ``T_cam_lidar @ motion_T_lidar`` where
``T_cam_lidar`` is the rig's fixed extrinsic.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from calib_app.geometry.camera import PinholeCamera
from calib_app.geometry.se3 import apply
from calib_app.io.clouds import Cloud


@dataclass(frozen=True, eq=False)
class RecordedFrame:
    """One picked frame.

    name: the frame's folder name in a rig folder ("000", "001", ...).
    cloud: the scan as recorded (LiDAR frame at scan time; no-return points already dropped).
    image: (H, W, 3) uint8 RGB.
    scan_s / image_s: the header stamps in seconds (None when the source has none).
    motion_T_lidar: (4, 4) LiDAR frame at scan time -> LiDAR frame at image time (identity when unknown).
    point_time_s: (N,) per-point time in seconds relative to ``scan_s``, or None when the scan has none.
    point_motion: (transforms (B, 4, 4), bin (N,) int) de-skewing the scan: point i moves with transforms[bin[i]]
        from the LiDAR frame at its own time to the LiDAR frame at image time; None: ``motion_T_lidar`` for all.
    image_bytes / image_ext: the image's bytes unchanged (a CompressedImage, a dataset's JPEG/PNG) and ".jpg"/".png",
        or None when the source holds raw pixels.
    source: {what: where} for meta.yaml (topic and bag time, or dataset file names).
    """

    name: str
    cloud: Cloud
    image: np.ndarray
    scan_s: float | None
    image_s: float | None
    motion_T_lidar: np.ndarray = field(default_factory=lambda: np.eye(4))
    point_time_s: np.ndarray | None = None
    point_motion: tuple[np.ndarray, np.ndarray] | None = None
    image_bytes: bytes | None = None
    image_ext: str = ".png"
    source: dict = field(default_factory=dict)

    def cloud_at_image_time(self) -> Cloud:
        """The scan moved into the LiDAR frame at image time (de-skewed per point when ``point_motion`` is known)."""
        pts = self.cloud.points.astype(np.float64)  # (N, 3)
        if self.point_motion is not None:
            Ts, b = self.point_motion
            moved = np.einsum("nij,nj->ni", Ts[b, :3, :3], pts) + Ts[b, :3, 3]
        elif np.allclose(self.motion_T_lidar, np.eye(4), atol=1e-12):
            return self.cloud
        else:
            moved = apply(self.motion_T_lidar, pts)
        return Cloud(moved.astype(np.float32), self.cloud.intensity, self.cloud.path, self.cloud.dropped,
                     self.cloud.ring)


@dataclass(frozen=True, eq=False)
class Recording:
    """What a reader got out of a recording.

    source: the recording's path (bag file or folder); kind: "ros1", "ros2", "kitti_raw" or "nuscenes".
    camera: the intrinsics (from CameraInfo or the dataset's calibration; None when the recording has none).
    camera_name: the camera's folder name in a rig folder (from the image topic, or the dataset's camera name).
    lidar_frame / camera_frame: frame ids (ROS header frame_id, or the dataset's sensor names).
    T_init: (4, 4) T_cam_lidar from the recording (/tf_static, or the dataset's calibration), or None.
    frames: the picked frames in time order; table: the printed pick report; topics: {role: topic}.
    """

    source: str
    kind: str
    camera: PinholeCamera | None
    camera_name: str
    lidar_frame: str
    camera_frame: str
    T_init: np.ndarray | None
    frames: tuple[RecordedFrame, ...]
    table: str = ""
    topics: dict = field(default_factory=dict)
    notes: tuple[str, ...] = ()
