"""Registration metrics as pure functions (metres, degrees), batched over leading dims.

P_diff = inv(T_pred) @ T_gt, as in CorrI2P / CFI2P. RTE = |t_diff| in metres. RRE is given two ways:
the geodesic angle of R_diff, and the sum of absolute Euler angles of R_diff that CorrI2P/CFI2P code reports
(scipy ``as_euler("xyz")``, which is this project's roll/pitch/yaw convention).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from calib_app.geometry.se3 import invert, matrix_to_euler, rotation_angle


def pose_diff(T_pred: np.ndarray, T_gt: np.ndarray) -> np.ndarray:
    """inv(T_pred) @ T_gt: (..., 4, 4)."""
    return invert(T_pred) @ np.asarray(T_gt, dtype=np.float64)


def rte_m(T_pred: np.ndarray, T_gt: np.ndarray) -> np.ndarray:
    """Relative translation error in metres (...,)."""
    return np.linalg.norm(pose_diff(T_pred, T_gt)[..., :3, 3], axis=-1)


def rre_geodesic_deg(T_pred: np.ndarray, T_gt: np.ndarray) -> np.ndarray:
    """Relative rotation error as the geodesic angle of R_diff, in degrees (...,)."""
    return np.degrees(rotation_angle(pose_diff(T_pred, T_gt)[..., :3, :3]))


def rre_euler_sum_deg(T_pred: np.ndarray, T_gt: np.ndarray) -> np.ndarray:
    """Relative rotation error as CorrI2P/CFI2P report it: sum of |roll|, |pitch|, |yaw| of R_diff, degrees (...,)."""
    return np.degrees(np.abs(matrix_to_euler(pose_diff(T_pred, T_gt)[..., :3, :3])).sum(axis=-1))


def per_axis_errors(T_pred: np.ndarray, T_gt: np.ndarray) -> dict[str, np.ndarray]:
    """Signed per-axis errors of P_diff: roll/pitch/yaw in degrees and x/y/z in metres (each (...,))."""
    d = pose_diff(T_pred, T_gt)
    rpy = np.degrees(matrix_to_euler(d[..., :3, :3]))
    return {"roll_deg": rpy[..., 0], "pitch_deg": rpy[..., 1], "yaw_deg": rpy[..., 2],
            "x_m": d[..., 0, 3], "y_m": d[..., 1, 3], "z_m": d[..., 2, 3]}


@dataclass(frozen=True)
class SuccessThresholds:
    """A registration succeeds when RTE < rte_m and RRE < rre_deg (the papers' 5 m / 10 deg by default)."""

    rte_m: float = 5.0
    rre_deg: float = 10.0


def is_success(rte: np.ndarray, rre_deg: np.ndarray, thresholds: SuccessThresholds = SuccessThresholds()) -> np.ndarray:
    """Boolean mask (...,) of successful registrations."""
    return (np.asarray(rte) < thresholds.rte_m) & (np.asarray(rre_deg) < thresholds.rre_deg)


def registration_summary(T_pred: np.ndarray, T_gt: np.ndarray,
                         thresholds: SuccessThresholds = SuccessThresholds()) -> dict[str, float]:
    """RR and mean/std of RTE, RRE (Euler sum) and geodesic RRE over the successful pairs, for (B, 4, 4) inputs."""
    rte = rte_m(T_pred, T_gt)
    rre = rre_euler_sum_deg(T_pred, T_gt)
    geo = rre_geodesic_deg(T_pred, T_gt)
    ok = is_success(rte, rre, thresholds)
    def stats(x: np.ndarray) -> tuple[float, float]:
        return (float(x[ok].mean()), float(x[ok].std())) if ok.any() else (float("nan"), float("nan"))
    (rte_mean, rte_std), (rre_mean, rre_std), (geo_mean, geo_std) = stats(rte), stats(rre), stats(geo)
    return {"n": int(rte.size), "rr": float(ok.mean()) if rte.size else float("nan"),
            "rte_m_mean": rte_mean, "rte_m_std": rte_std, "rre_deg_mean": rre_mean, "rre_deg_std": rre_std,
            "rre_geodesic_deg_mean": geo_mean, "rre_geodesic_deg_std": geo_std,
            "rte_m_median_all": float(np.median(rte)) if rte.size else float("nan"),
            "rre_geodesic_deg_median_all": float(np.median(geo)) if geo.size else float("nan")}
