"""The ground plane of a scan and the rotation that levels it.

The network's point branch reads heights along camera y and the verticality of local shapes, so it expects a cloud
whose ground is level in its frame (the ``paper`` protocol only turns clouds about camera y). A calibration start
guess tilted by a few degrees shifts every height by metres at range and breaks those features; ``level_rotation``
undoes the tilt from the scan itself (open3d's RANSAC plane fit), without touching yaw.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from calib_app.geometry.se3 import axis_angle_to_matrix

UP_CAMERA = np.array([0.0, -1.0, 0.0])  # up in the OpenCV camera frame (y points down)


@dataclass(frozen=True)
class GroundPlane:
    """n·p + d = 0 with the unit normal ``n`` (3,) pointing up; ``inliers`` points within the RANSAC distance."""

    normal: np.ndarray
    d: float
    inliers: int


def fit_ground(points: np.ndarray, up: np.ndarray = UP_CAMERA, max_tilt_deg: float = 25.0, min_below_m: float = 0.3,
               distance_m: float = 0.15, min_inliers: int = 200, seed: int = 0) -> GroundPlane | None:
    """The ground plane of ``points`` (N, 3) in a frame whose approximate up is ``up``, or None when there is none.

    Only points at least ``min_below_m`` below the origin along ``up`` are fitted (a camera or LiDAR sits above the
    ground, and walls would otherwise win the RANSAC vote); the plane must tilt at most ``max_tilt_deg`` from ``up``
    and hold ``min_inliers`` points.
    """
    import open3d as o3d

    p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    up = np.asarray(up, dtype=np.float64) / np.linalg.norm(up)
    low = p[p @ up < -min_below_m]
    if len(low) < max(min_inliers, 3):
        return None
    o3d.utility.random.seed(seed)  # RANSAC draws: the same scan gives the same plane
    cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(low))
    plane, inliers = cloud.segment_plane(distance_m, 3, 500)
    n, d = np.asarray(plane[:3], dtype=np.float64), float(plane[3])
    scale = np.linalg.norm(n)
    n, d = n / scale, d / scale
    if n @ up < 0:
        n, d = -n, -d
    if len(inliers) < min_inliers or np.degrees(np.arccos(np.clip(n @ up, -1.0, 1.0))) > max_tilt_deg:
        return None
    return GroundPlane(normal=n, d=d, inliers=len(inliers))


def rotation_between(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """R (3, 3): the smallest rotation with R @ â = b̂ (a, b not opposite): about a x b by the angle between them."""
    a = np.asarray(a, dtype=np.float64) / np.linalg.norm(a)
    b = np.asarray(b, dtype=np.float64) / np.linalg.norm(b)
    v, c = np.cross(a, b), float(a @ b)
    s = float(np.linalg.norm(v))
    if c <= -1.0 + 1e-12:
        raise ValueError("rotation_between: the vectors are opposite")
    return np.eye(3) if s == 0.0 else axis_angle_to_matrix(v / s * np.arctan2(s, c))


def level_rotation(points: np.ndarray, up: np.ndarray = UP_CAMERA, **fit) -> np.ndarray:
    """R (3, 3) that turns the fitted ground of ``points`` (N, 3) level (its normal onto ``up``); the identity
    when ``fit_ground`` finds no ground. Rotation about ``up`` is left as it is."""
    plane = fit_ground(points, up, **fit)
    return np.eye(3) if plane is None else rotation_between(plane.normal, up)
