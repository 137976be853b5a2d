"""Rotations and rigid transforms, numpy first, with batched torch versions where the model needs them.

Frame convention, used everywhere in calib_app:
    ``T_a_b`` is a 4x4 homogeneous matrix that maps points from frame ``b`` into frame ``a``:
        p_a = T_a_b @ p_b        (p as homogeneous column vectors)
    so ``T_cam_lidar`` maps LiDAR points into the camera frame, and ``T_a_c = T_a_b @ T_b_c``.
    The camera frame is OpenCV's: x right, y down, z forward (optical axis).

Euler angles: ``rpy = (roll, pitch, yaw)`` in radians, rotations about the fixed x, y, z axes applied in that order,
i.e. ``R = Rz(yaw) @ Ry(pitch) @ Rx(roll)`` (scipy's ``Rotation.from_euler("xyz", rpy)``, lowercase = extrinsic).
Quaternions are ``(x, y, z, w)`` (ROS order), unit norm, sign chosen so ``w >= 0``.
All functions accept leading batch dimensions: ``R: (..., 3, 3)``, ``T: (..., 4, 4)``.
"""

from __future__ import annotations

import numpy as np
import torch

_EPS = 1e-12


# ----------------------------------------------------------------------------------------------- elementary rotations
def rot_x(a: np.ndarray | float) -> np.ndarray:
    """Rotation about x by ``a`` radians: (...,) -> (..., 3, 3)."""
    a = np.asarray(a, dtype=np.float64)
    c, s = np.cos(a), np.sin(a)
    o, z = np.ones_like(a), np.zeros_like(a)
    return np.stack([o, z, z, z, c, -s, z, s, c], axis=-1).reshape(a.shape + (3, 3))


def rot_y(a: np.ndarray | float) -> np.ndarray:
    """Rotation about y by ``a`` radians: (...,) -> (..., 3, 3)."""
    a = np.asarray(a, dtype=np.float64)
    c, s = np.cos(a), np.sin(a)
    o, z = np.ones_like(a), np.zeros_like(a)
    return np.stack([c, z, s, z, o, z, -s, z, c], axis=-1).reshape(a.shape + (3, 3))


def rot_z(a: np.ndarray | float) -> np.ndarray:
    """Rotation about z by ``a`` radians: (...,) -> (..., 3, 3)."""
    a = np.asarray(a, dtype=np.float64)
    c, s = np.cos(a), np.sin(a)
    o, z = np.ones_like(a), np.zeros_like(a)
    return np.stack([c, -s, z, s, c, z, z, z, o], axis=-1).reshape(a.shape + (3, 3))


# ------------------------------------------------------------------------------------------------------------ Euler
def euler_to_matrix(rpy: np.ndarray) -> np.ndarray:
    """(roll, pitch, yaw) radians (..., 3) -> R (..., 3, 3) with R = Rz(yaw) Ry(pitch) Rx(roll)."""
    rpy = np.asarray(rpy, dtype=np.float64)
    if rpy.shape[-1:] != (3,):
        raise ValueError(f"rpy must be (..., 3), got {rpy.shape}")
    return rot_z(rpy[..., 2]) @ rot_y(rpy[..., 1]) @ rot_x(rpy[..., 0])


def matrix_to_euler(R: np.ndarray) -> np.ndarray:
    """R (..., 3, 3) -> (roll, pitch, yaw) radians (..., 3), pitch in [-pi/2, pi/2]; inverse of euler_to_matrix.

    At gimbal lock (|pitch| = 90 deg) roll is set to 0 and yaw absorbs the remaining rotation.
    """
    R = np.asarray(R, dtype=np.float64)
    sy = np.sqrt(R[..., 0, 0] ** 2 + R[..., 1, 0] ** 2)
    pitch = np.arctan2(-R[..., 2, 0], sy)
    regular = sy > 1e-9
    roll = np.where(regular, np.arctan2(R[..., 2, 1], R[..., 2, 2]), 0.0)
    yaw = np.where(regular, np.arctan2(R[..., 1, 0], R[..., 0, 0]), np.arctan2(-R[..., 0, 1], R[..., 1, 1]))
    return np.stack([roll, pitch, yaw], axis=-1)


# ------------------------------------------------------------------------------------------------------- quaternions
def quat_to_matrix(q: np.ndarray) -> np.ndarray:
    """Quaternion (x, y, z, w) (..., 4) -> R (..., 3, 3). The input is normalised first."""
    q = np.asarray(q, dtype=np.float64)
    if q.shape[-1:] != (4,):
        raise ValueError(f"quaternion must be (..., 4) as (x, y, z, w), got {q.shape}")
    norm = np.linalg.norm(q, axis=-1, keepdims=True)
    if np.any(norm < _EPS):
        raise ValueError("quaternion has zero norm")
    x, y, z, w = np.moveaxis(q / norm, -1, 0)
    return np.stack([
        1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w),
        2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w),
        2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y),
    ], axis=-1).reshape(q.shape[:-1] + (3, 3))


def matrix_to_quat(R: np.ndarray) -> np.ndarray:
    """R (..., 3, 3) -> unit quaternion (x, y, z, w) (..., 4) with w >= 0 (Shepperd's method, stable everywhere)."""
    R = np.asarray(R, dtype=np.float64)
    batch = R.shape[:-2]
    m = R.reshape(-1, 3, 3)
    out = np.empty((m.shape[0], 4))
    tr = np.trace(m, axis1=1, axis2=2)
    diag = np.stack([m[:, 0, 0], m[:, 1, 1], m[:, 2, 2]], axis=1)
    case = np.where(tr > diag.max(axis=1), 3, diag.argmax(axis=1))
    for i in range(m.shape[0]):
        r = m[i]
        c = case[i]
        if c == 3:
            s = 2.0 * np.sqrt(max(1.0 + tr[i], _EPS))
            out[i] = [(r[2, 1] - r[1, 2]) / s, (r[0, 2] - r[2, 0]) / s, (r[1, 0] - r[0, 1]) / s, 0.25 * s]
        elif c == 0:
            s = 2.0 * np.sqrt(max(1.0 + r[0, 0] - r[1, 1] - r[2, 2], _EPS))
            out[i] = [0.25 * s, (r[0, 1] + r[1, 0]) / s, (r[0, 2] + r[2, 0]) / s, (r[2, 1] - r[1, 2]) / s]
        elif c == 1:
            s = 2.0 * np.sqrt(max(1.0 + r[1, 1] - r[0, 0] - r[2, 2], _EPS))
            out[i] = [(r[0, 1] + r[1, 0]) / s, 0.25 * s, (r[1, 2] + r[2, 1]) / s, (r[0, 2] - r[2, 0]) / s]
        else:
            s = 2.0 * np.sqrt(max(1.0 + r[2, 2] - r[0, 0] - r[1, 1], _EPS))
            out[i] = [(r[0, 2] + r[2, 0]) / s, (r[1, 2] + r[2, 1]) / s, 0.25 * s, (r[1, 0] - r[0, 1]) / s]
    out /= np.linalg.norm(out, axis=1, keepdims=True)
    out *= np.where(out[:, 3:4] < 0, -1.0, 1.0)
    return out.reshape(batch + (4,))


# ------------------------------------------------------------------------------------------------------- axis-angle
def _skew(v: np.ndarray) -> np.ndarray:
    """(..., 3) -> skew-symmetric (..., 3, 3) with skew(v) @ w = v x w."""
    x, y, z = np.moveaxis(v, -1, 0)
    o = np.zeros_like(x)
    return np.stack([o, -z, y, z, o, -x, -y, x, o], axis=-1).reshape(v.shape[:-1] + (3, 3))


def axis_angle_to_matrix(rotvec: np.ndarray) -> np.ndarray:
    """Rotation vector (axis * angle, radians) (..., 3) -> R (..., 3, 3) (Rodrigues / SO(3) exp)."""
    rotvec = np.asarray(rotvec, dtype=np.float64)
    theta = np.linalg.norm(rotvec, axis=-1)[..., None, None]
    K = _skew(rotvec)
    small = theta < 1e-8
    safe = np.where(small, 1.0, theta)
    a = np.where(small, 1.0 - theta**2 / 6.0, np.sin(safe) / safe)
    b = np.where(small, 0.5 - theta**2 / 24.0, (1.0 - np.cos(safe)) / safe**2)
    return np.eye(3) + a * K + b * (K @ K)


def matrix_to_axis_angle(R: np.ndarray) -> np.ndarray:
    """R (..., 3, 3) -> rotation vector (..., 3) with angle in [0, pi] (SO(3) log), via the quaternion for stability."""
    q = matrix_to_quat(R)
    xyz, w = q[..., :3], q[..., 3]
    s = np.linalg.norm(xyz, axis=-1)
    angle = 2.0 * np.arctan2(s, w)
    scale = np.where(s < 1e-12, 2.0, angle / np.where(s < 1e-12, 1.0, s))
    return xyz * scale[..., None]


def rotation_angle(R: np.ndarray) -> np.ndarray:
    """Geodesic angle of R (..., 3, 3) in radians, in [0, pi].

    atan2(sin, cos) with sin from the skew part: arccos of the trace alone loses precision near 0 (a rounding error
    of 1e-16 in the trace reads as ~1e-8 rad), and that noise differs from CPU to CPU."""
    R = np.asarray(R, dtype=np.float64)
    cos = (np.trace(R, axis1=-2, axis2=-1) - 1.0) / 2.0
    axial = np.stack([R[..., 2, 1] - R[..., 1, 2], R[..., 0, 2] - R[..., 2, 0], R[..., 1, 0] - R[..., 0, 1]], axis=-1)
    return np.arctan2(0.5 * np.linalg.norm(axial, axis=-1), cos)


# -------------------------------------------------------------------------------------------------------------- SE(3)
def make_T(R: np.ndarray, t: np.ndarray) -> np.ndarray:
    """R (..., 3, 3), t (..., 3) -> T (..., 4, 4)."""
    R = np.asarray(R, dtype=np.float64)
    t = np.asarray(t, dtype=np.float64)
    batch = np.broadcast_shapes(R.shape[:-2], t.shape[:-1])
    T = np.zeros(batch + (4, 4))
    T[..., :3, :3] = R
    T[..., :3, 3] = t
    T[..., 3, 3] = 1.0
    return T


def invert(T: np.ndarray) -> np.ndarray:
    """Inverse of a rigid transform (..., 4, 4): T_b_a = invert(T_a_b)."""
    T = np.asarray(T, dtype=np.float64)
    R = T[..., :3, :3]
    Rt = np.swapaxes(R, -1, -2)
    return make_T(Rt, -(Rt @ T[..., :3, 3:4])[..., 0])


def camera_centres(T_cam_x: np.ndarray) -> np.ndarray:
    """Camera positions (M, 3) in frame x of poses T_cam_x (M, 4, 4) (or (3,) for one (4, 4)): -R^T t."""
    T = np.asarray(T_cam_x, dtype=np.float64)
    return -np.einsum("...ji,...j->...i", T[..., :3, :3], T[..., :3, 3])


def compose(*Ts: np.ndarray) -> np.ndarray:
    """compose(T_a_b, T_b_c, ...) = T_a_b @ T_b_c @ ... (broadcasting over batch dims)."""
    if not Ts:
        return np.eye(4)
    out = np.asarray(Ts[0], dtype=np.float64)
    for T in Ts[1:]:
        out = out @ np.asarray(T, dtype=np.float64)
    return out


def apply(T_a_b: np.ndarray, p_b: np.ndarray) -> np.ndarray:
    """Map points (N, 3) from frame b to frame a with T_a_b (4, 4): p_a = R p_b + t. Returns (N, 3) float64.

    Batched: T (B, 4, 4) with p (N, 3) gives (B, N, 3).
    """
    T_a_b = np.asarray(T_a_b, dtype=np.float64)
    p_b = np.asarray(p_b, dtype=np.float64)
    if p_b.shape[-1] != 3:
        raise ValueError(f"points must be (..., 3), got {p_b.shape}")
    R, t = T_a_b[..., :3, :3], T_a_b[..., :3, 3]
    if T_a_b.ndim == 2:
        return p_b @ R.T + t
    return p_b @ np.swapaxes(R, -1, -2) + t[..., None, :]  # matmul: an einsum here is ~20x slower


def apply_planes(T_a_b: np.ndarray, p_b: np.ndarray, dtype=np.float32) -> np.ndarray:
    """Map points (N, 3) from frame b to frame a under each of T_a_b (M, 4, 4): (M, 3, N) in ``dtype``, the x, y and
    z coordinates each a contiguous (N,) row. One matrix product ((3M, 4) @ (4, N)): the hot loop of scoring
    thousands of candidate poses, two orders of magnitude faster than an einsum over (M, N, 3)."""
    T = np.asarray(T_a_b, dtype=dtype).reshape(-1, 4, 4)
    p = np.asarray(p_b, dtype=dtype).reshape(-1, 3)
    P = np.concatenate([p, np.ones((len(p), 1), dtype)], axis=1).T  # (4, N)
    return (T[:, :3, :].reshape(-1, 4) @ P).reshape(len(T), 3, len(p))


def rigidity_error(T: np.ndarray) -> float:
    """How far a 4x4 matrix is from a proper rigid transform: max of |R^T R - I|, |det R - 1|, |last row - e4|."""
    T = np.asarray(T, dtype=np.float64)
    if T.shape != (4, 4):
        return float("inf")
    if not np.all(np.isfinite(T)):
        return float("inf")
    R = T[:3, :3]
    return float(max(np.abs(R.T @ R - np.eye(3)).max(), abs(np.linalg.det(R) - 1.0),
                     np.abs(T[3] - [0, 0, 0, 1]).max()))


def is_rigid(T: np.ndarray, tol: float = 1e-4) -> bool:
    """True when T is a 4x4 rotation + translation to within ``tol`` (see rigidity_error)."""
    return rigidity_error(T) <= tol


def orthonormalize(T: np.ndarray) -> np.ndarray:
    """Project the rotation block of a nearly rigid T (4, 4) onto SO(3) (SVD); e.g. after reading 6-digit text."""
    T = np.array(T, dtype=np.float64)
    U, _, Vt = np.linalg.svd(T[:3, :3])
    D = np.diag([1.0, 1.0, np.sign(np.linalg.det(U @ Vt))])
    return make_T(U @ D @ Vt, T[:3, 3])


def T_from_xyz_rpy(xyz: np.ndarray, rpy: np.ndarray) -> np.ndarray:
    """Translation (..., 3) and (roll, pitch, yaw) radians (..., 3) -> T (..., 4, 4)."""
    return make_T(euler_to_matrix(rpy), xyz)


# -------------------------------------------------------------------------------------------------- torch, batched
def euler_to_matrix_torch(rpy: torch.Tensor) -> torch.Tensor:
    """(roll, pitch, yaw) radians (..., 3) -> R (..., 3, 3); same convention as euler_to_matrix."""
    r, p, y = rpy.unbind(-1)
    cr, sr, cp, sp, cy, sy = r.cos(), r.sin(), p.cos(), p.sin(), y.cos(), y.sin()
    return torch.stack([
        cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr,
        sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr,
        -sp, cp * sr, cp * cr,
    ], dim=-1).reshape(rpy.shape[:-1] + (3, 3))


def apply_torch(T_a_b: torch.Tensor, p_b: torch.Tensor) -> torch.Tensor:
    """T (B, 4, 4) and points (N, 3) or (B, N, 3) -> (B, N, 3); p_a = R p_b + t."""
    R, t = T_a_b[..., :3, :3], T_a_b[..., :3, 3]
    if p_b.dim() == 2:
        return torch.einsum("bij,nj->bni", R, p_b) + t[:, None, :]  # (B, N, 3)
    return torch.einsum("bij,bnj->bni", R, p_b) + t[:, None, :]  # (B, N, 3)


def invert_torch(T: torch.Tensor) -> torch.Tensor:
    """Inverse of rigid transforms (..., 4, 4)."""
    R = T[..., :3, :3].transpose(-1, -2)
    out = torch.zeros_like(T)
    out[..., :3, :3] = R
    out[..., :3, 3] = -(R @ T[..., :3, 3:4])[..., 0]
    out[..., 3, 3] = 1.0
    return out
