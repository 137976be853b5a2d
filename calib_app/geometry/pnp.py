"""An extrinsic from picked 2D-3D point pairs: PnP with RANSAC (cv2), and each pair's reprojection error."""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from calib_app.geometry.camera import RADIAL_TANGENTIAL, PinholeCamera
from calib_app.geometry.se3 import make_T

MIN_PAIRS = 4
RANSAC_PX = 8.0


@dataclass(frozen=True)
class PnPResult:
    """T_cam_lidar (4, 4); errors_px (N,) each pair's reprojection error under it (inf behind the camera);
    inliers (N,) bool, the pairs RANSAC kept."""

    T_cam_lidar: np.ndarray
    errors_px: np.ndarray
    inliers: np.ndarray

    @property
    def rms_px(self) -> float:
        e = self.errors_px[self.inliers]
        return float(np.sqrt(np.mean(e * e))) if e.size else float("inf")


def reprojection_errors(T_cam_lidar: np.ndarray, uv: np.ndarray, xyz: np.ndarray, camera: PinholeCamera) -> np.ndarray:
    """(N,) pixel distance between each picked uv (N, 2) and its LiDAR point xyz (N, 3) projected by T (inf for a
    point behind the camera)."""
    T = np.asarray(T_cam_lidar, dtype=np.float64)
    p = np.asarray(xyz, dtype=np.float64) @ T[:3, :3].T + T[:3, 3]
    err = np.full(len(p), np.inf)
    front = p[:, 2] > 1e-6
    if front.any():
        proj, _ = camera.project(p[front])
        err[front] = np.linalg.norm(np.asarray(proj) - np.asarray(uv, dtype=np.float64)[front], axis=1)
    return err


def solve_pnp(uv: np.ndarray, xyz: np.ndarray, camera: PinholeCamera) -> PnPResult:
    """T_cam_lidar from N >= 4 pairs of image pixels uv (N, 2) and LiDAR-frame points xyz (N, 3), with the camera's
    distortion. RANSAC (reprojection threshold RANSAC_PX) with SQPnP on the minimal sets, then a Levenberg-Marquardt
    refinement on the inliers. ValueError for fewer pairs, non-finite values or a degenerate set."""
    uv = np.asarray(uv, dtype=np.float64).reshape(-1, 2)
    xyz = np.asarray(xyz, dtype=np.float64).reshape(-1, 3)
    if len(uv) != len(xyz):
        raise ValueError(f"{len(uv)} image points for {len(xyz)} LiDAR points")
    if len(uv) < MIN_PAIRS:
        raise ValueError(f"PnP needs at least {MIN_PAIRS} pairs, got {len(uv)}")
    if not (np.all(np.isfinite(uv)) and np.all(np.isfinite(xyz))):
        raise ValueError("the pairs hold non-finite numbers")
    K = camera.K
    dist = camera.dist if camera.distortion_model in RADIAL_TANGENTIAL else np.zeros(5)
    if camera.distortion_model == "equidistant":  # undistort to the pinhole first
        uv_in = cv2.fisheye.undistortPoints(uv[:, None, :], K, camera.dist, P=K).reshape(-1, 2)
        dist = np.zeros(5)
    else:
        uv_in = uv
    ok, rvec, tvec, inl = cv2.solvePnPRansac(xyz, uv_in, K, dist, reprojectionError=RANSAC_PX,
                                             iterationsCount=500, flags=cv2.SOLVEPNP_SQPNP)
    if not ok or inl is None or len(inl) < MIN_PAIRS:
        ok, rvec, tvec = cv2.solvePnP(xyz, uv_in, K, dist, flags=cv2.SOLVEPNP_SQPNP)
        inliers = np.ones(len(uv), dtype=bool)
        if not ok:
            raise ValueError("PnP found no pose for these pairs (are the points all on one line?)")
    else:
        inliers = np.zeros(len(uv), dtype=bool)
        inliers[np.asarray(inl).reshape(-1)] = True
    rvec, tvec = cv2.solvePnPRefineLM(xyz[inliers], uv_in[inliers], K, dist, rvec, tvec)
    T = make_T(cv2.Rodrigues(rvec)[0], np.asarray(tvec, dtype=np.float64).reshape(3))
    if not np.all(np.isfinite(T)):
        raise ValueError("PnP gave a non-finite pose")
    return PnPResult(T, reprojection_errors(T, uv, xyz, camera), inliers)
