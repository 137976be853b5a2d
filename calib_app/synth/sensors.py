"""The simulated rig: LiDAR beam patterns, camera presets and KITTI-like calibration (P0..P3, Tr).

KITTI's calibration, which the rig copies:
    Tr = T_cam0_lidar   velodyne -> rectified camera 0
    P_i = K @ [I | b_i]  camera i sits at -b_i in camera 0's frame (b_2 is about 6 cm, camera 2 = left colour camera)
    T_cam_i_lidar = [I | b_i] @ Tr
so the images rendered from T_world_cam2 = T_world_lidar @ inv(T_cam2_lidar) are exactly consistent with the written
calib.txt.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from calib_app.geometry.camera import PinholeCamera
from calib_app.geometry.se3 import axis_angle_to_matrix, make_T


@dataclass(frozen=True, eq=False)
class LidarSpec:
    """A spinning LiDAR: elevations_deg (B,) top beam first, n_columns azimuth steps per turn, ranges in metres,
    range_sigma_m: 1-sigma range noise; dropout: base probability of a lost return."""

    name: str
    elevations_deg: np.ndarray
    n_columns: int
    max_range_m: float
    min_range_m: float = 0.9
    range_sigma_m: float = 0.02
    dropout: float = 0.01

    def __post_init__(self) -> None:
        e = np.asarray(self.elevations_deg, dtype=np.float64).reshape(-1)
        if e.size < 1 or not np.all(np.isfinite(e)) or np.any(np.abs(e) >= 90):
            raise ValueError(f"elevations_deg must be finite angles in (-90, 90), got {e}")
        if int(self.n_columns) < 8:
            raise ValueError(f"n_columns must be >= 8, got {self.n_columns}")
        if not 0 < self.min_range_m < self.max_range_m:
            raise ValueError(f"need 0 < min_range_m < max_range_m, got {self.min_range_m}, {self.max_range_m}")
        object.__setattr__(self, "elevations_deg", e)
        object.__setattr__(self, "n_columns", int(self.n_columns))

    @property
    def n_beams(self) -> int:
        return int(self.elevations_deg.size)

    def reduced(self, beam_step: int = 1, column_step: int = 1) -> "LidarSpec":
        """Every beam_step-th beam and column_step-th column (a cheaper sensor for tests)."""
        return LidarSpec(f"{self.name}/{beam_step}x{column_step}", self.elevations_deg[::beam_step],
                         self.n_columns // column_step, self.max_range_m, self.min_range_m, self.range_sigma_m,
                         self.dropout)


_VLP32C = np.array([15.0, 10.333, 7.0, 4.667, 3.333, 2.333, 1.667, 1.333, 1.0, 0.667, 0.333, 0.0, -0.333, -0.667,
                    -1.0, -1.333, -1.667, -2.0, -2.333, -2.667, -3.0, -3.333, -3.667, -4.0, -4.667, -5.333, -6.148,
                    -7.254, -8.843, -11.31, -15.639, -25.0])

LIDARS: dict[str, LidarSpec] = {
    # HDL-64E: an upper block of 32 lasers at ~1/3 deg spacing and a lower block at ~1/2 deg, 0.17 deg azimuth
    "hdl64": LidarSpec("hdl64", np.concatenate([np.linspace(2.0, -8.33, 32), np.linspace(-8.87, -24.9, 32)]), 2083,
                       120.0),
    "vlp32": LidarSpec("vlp32", _VLP32C, 1800, 200.0, min_range_m=1.0, range_sigma_m=0.03),
    "os128": LidarSpec("os128", np.linspace(22.5, -22.5, 128), 2048, 120.0, min_range_m=0.5, range_sigma_m=0.025),
}

CAMERAS: dict[str, PinholeCamera] = {
    # KITTI odometry sequence 00's rectified left colour camera
    "kitti": PinholeCamera(1241, 376, np.array([[718.856, 0.0, 607.1928], [0.0, 718.856, 185.2157], [0, 0, 1.0]])),
    "wide": PinholeCamera(1280, 720, np.array([[500.0, 0.0, 639.5], [0.0, 500.0, 359.5], [0, 0, 1.0]])),
}

# KITTI object 000000's R0_rect @ Tr_velo_to_cam (velodyne -> rectified camera 0): the template of every rig.
KITTI_T_CAM0_LIDAR = np.array([
    [-1.596099420763e-03, -9.999162467477e-01, -1.284043630997e-02, -2.236670891814e-02],
    [-5.270645688933e-03, 1.284869545407e-02, -9.999035522454e-01, -5.967890682963e-02],
    [9.999847900463e-01, -1.528267248653e-03, -5.290712328200e-03, -3.325489988329e-01],
    [0.0, 0.0, 0.0, 1.0],
])
# b_i = K^-1 P_i[:, 3] of KITTI odometry (metres): camera i's offset seen from rectified camera 0
KITTI_OFFSETS = {0: np.zeros(3), 1: np.array([-0.5372, 0.0, 0.0]), 2: np.array([0.0597, -0.0004, 0.0025]),
                 3: np.array([-0.4734, 0.0020, 0.0049])}


@dataclass(frozen=True, eq=False)
class Rig:
    """Camera intrinsics K (3, 3), T_cam0_lidar (4, 4) (KITTI's Tr) and camera offsets b_i (3,) for i = 0..3."""

    K: np.ndarray
    T_cam0_lidar: np.ndarray
    offsets: dict[int, np.ndarray]

    def P(self, i: int) -> np.ndarray:
        """KITTI projection matrix of camera i: K @ [I | b_i], (3, 4)."""
        return self.K @ np.concatenate([np.eye(3), self.offsets[i][:, None]], axis=1)

    def T_cam_lidar(self, i: int = 2) -> np.ndarray:
        """velodyne -> camera i: [I | b_i] @ Tr, (4, 4)."""
        return make_T(np.eye(3), self.offsets[i]) @ self.T_cam0_lidar


def make_rig(rng: np.random.Generator, K: np.ndarray, rot_jitter_deg: float = 1.0,
             trans_jitter_m: float = 0.03) -> Rig:
    """KITTI's rig with a random extrinsic perturbation: each axis-angle component uniform in +-rot_jitter_deg and
    each translation component in +-trans_jitter_m, so a model cannot memorise a single T_cam_lidar."""
    dR = axis_angle_to_matrix(np.deg2rad(rng.uniform(-rot_jitter_deg, rot_jitter_deg, size=3)))
    dt = rng.uniform(-trans_jitter_m, trans_jitter_m, size=3)
    T = make_T(dR, dt) @ KITTI_T_CAM0_LIDAR
    # re-orthonormalise: the template has 7-digit precision, and readers check rigidity
    u, _, vt = np.linalg.svd(T[:3, :3])
    T[:3, :3] = u @ vt
    return Rig(np.asarray(K, dtype=np.float64), T, {i: b.copy() for i, b in KITTI_OFFSETS.items()})


def resolve_lidar(lidar: str | LidarSpec) -> LidarSpec:
    if isinstance(lidar, LidarSpec):
        return lidar
    if lidar not in LIDARS:
        raise ValueError(f"lidar must be one of {sorted(LIDARS)} or a LidarSpec, got {lidar!r}")
    return LIDARS[lidar]


def resolve_camera(camera: str | PinholeCamera) -> PinholeCamera:
    if isinstance(camera, PinholeCamera):
        if camera.is_distorted:
            raise ValueError("the synthetic camera is an ideal pinhole; got a distorted camera")
        return camera
    if camera not in CAMERAS:
        raise ValueError(f"camera must be one of {sorted(CAMERAS)} or a PinholeCamera, got {camera!r}")
    return CAMERAS[camera]
