"""Sweep de-skew for a spinning LiDAR on a moving rig, and the choice of ego speed by the edge score.

A spinning LiDAR measures its sweep over 1 / sweep_hz seconds while the rig moves; the camera fires once, when the
sensor faces forward (KITTI triggers it so). A point measured dt seconds after that instant was measured from a
sensor v * dt further along the direction of travel, so in the LiDAR frame of the camera's instant it lies at

    p' = p + v * dt * x_hat        (x_hat: the LiDAR's forward axis, v: forward speed in m/s)

with dt = -azimuth / (2 pi sweep_hz) for a clockwise spin seen from above (Velodyne), +azimuth / (...) for a
counter-clockwise one; azimuth = atan2(y, x), 0 straight ahead. At 10 m/s and 10 Hz, points at the image's left and
right edges (+-45 deg) move by +-12.5 cm in opposite directions: the outlines look as if the extrinsic had a yaw and
a sideways error, and the single-frame optimum is biased by several cm (measured on KITTI: docs/benchmarks.md).

Only straight, constant-speed motion is modelled (no turn rate); a static rig has v = 0. When the speed is unknown,
``calibrate`` runs at several speeds and keeps the result whose outlines the edge scorer rates best
(``pick_by_edge_score``).
"""

from __future__ import annotations

import numpy as np

from calib_app.errors import InputError

AUTO_SPEEDS_MPS = (0.0, 3.0, 6.0, 9.0, 12.0)  # forward speeds tried by --ego-speed auto (0..43 km/h)


def sweep_time_offsets(points: np.ndarray, sweep_hz: float = 10.0, clockwise: bool = True) -> np.ndarray:
    """(N,) float64 seconds from the forward-facing instant to each point's measurement, in [-1/(2 hz), 1/(2 hz)].

    points: (N, 3) LiDAR frame (x forward, y left, z up)."""
    p = np.asarray(points, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != 3:
        raise ValueError(f"points must be (N, 3), got {p.shape}")
    if not sweep_hz > 0:
        raise ValueError(f"sweep_hz must be > 0, got {sweep_hz}")
    azimuth = np.arctan2(p[:, 1], p[:, 0])  # (N,) in (-pi, pi]
    return (-azimuth if clockwise else azimuth) / (2.0 * np.pi * sweep_hz)


def deskew(points: np.ndarray, speed_mps: float, sweep_hz: float = 10.0, clockwise: bool = True) -> np.ndarray:
    """The points (N, 3) float32 moved to the LiDAR frame of the camera's instant, for a rig driving forward (LiDAR +x)
    at speed_mps. speed 0 returns a float32 copy."""
    p = np.asarray(points, dtype=np.float64)
    dt = sweep_time_offsets(p, sweep_hz, clockwise)  # (N,)
    out = p.copy()
    out[:, 0] += float(speed_mps) * dt
    return out.astype(np.float32)


def parse_speeds(value: str | float | None) -> tuple[float, ...]:
    """``--ego-speed``: 'auto' -> AUTO_SPEEDS_MPS; a number -> (that speed,); None -> (0.0,). Raises ValueError."""
    if value is None:
        return (0.0,)
    if isinstance(value, str) and value.strip().lower() == "auto":
        return AUTO_SPEEDS_MPS
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"expected 'auto' or a speed in m/s, got {value!r}") from None
    if not np.isfinite(v) or abs(v) > 60.0:
        raise ValueError(f"speed must be finite and within +-60 m/s, got {value!r}")
    return (v,)


def check_sweep_hz(sweep_hz: float) -> float:
    """``--sweep-hz`` as a float; InputError unless it is finite and > 0."""
    if not (np.isfinite(sweep_hz) and sweep_hz > 0):
        raise InputError(None, f"--sweep-hz must be > 0, got {sweep_hz}")
    return float(sweep_hz)


def parse_frame_speeds(value: str | float | None, n_frames: int) -> tuple:
    """``--ego-speed`` for ``n_frames`` frames: 'auto' / one speed as ``parse_speeds`` (every frame de-skewed
    alike), or one comma-separated speed per frame ('9,7.5'), which gives one setting: ((9.0, 7.5),).
    Raises ValueError."""
    if not (isinstance(value, str) and "," in value):
        return parse_speeds(value)
    parts = [v.strip() for v in value.split(",")]
    if len(parts) != n_frames:
        raise ValueError(f"{len(parts)} comma-separated speeds for {n_frames} frame(s); give one per frame")
    if any(p.lower() == "auto" for p in parts):
        raise ValueError("'auto' applies to every frame; give it alone")
    return (tuple(parse_speeds(p)[0] for p in parts),)
