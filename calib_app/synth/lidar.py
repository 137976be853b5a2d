"""Ray-cast LiDAR: a spinning sensor's beam pattern, range noise, dropouts and intensity.

Intensity = reflectivity * (a + (1 - a) cos(incidence)) + noise, clipped to [0, 1]. a = 0.6 for ordinary surfaces
and 0.85 for retro-reflective paint and sign sheeting (which send light back toward the source even at grazing
angles). A pure cos(incidence) makes the road fade with range; real KITTI scans do not: the ground returns of
../shared/data/kitti_object/000000 have median intensity 0.32 within 10 m and 0.29 beyond 20 m (HDL-64E
intensities are range/angle-calibrated), so the incidence term is damped. A return is lost with a probability that
grows for weak, grazing, far and glass/foliage hits.
All returns of one scan are cast from the pose of one instant (a motion-compensated scan).
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np

from calib_app.synth.materials import DROPOUT, MATERIAL_ID, RANGE_SIGMA_M
from calib_app.synth.sensors import LidarSpec
from calib_app.synth.tracer import Tracer, rotate

_RETRO = np.zeros(len(DROPOUT), dtype=bool)
_RETRO[[MATERIAL_ID["lane_paint"], MATERIAL_ID["sign"]]] = True


@dataclass(frozen=True, eq=False)
class LidarScan:
    """One scan in the LiDAR frame (x forward, y left, z up).

    points: (N, 3) float32; intensity: (N,) float32 in [0, 1]; ring: (N,) int16 beam index (0 = top beam);
    column: (N,) int32 azimuth step; range_m: (N,) float32. Points are ordered ring by ring, then by column.
    """

    points: np.ndarray
    intensity: np.ndarray
    ring: np.ndarray
    column: np.ndarray
    range_m: np.ndarray

    def to_kitti_bin(self) -> bytes:
        """KITTI velodyne layout: float32 x, y, z, intensity per point."""
        out = np.empty((self.points.shape[0], 4), dtype="<f4")  # (N, 4)
        out[:, :3] = self.points
        out[:, 3] = self.intensity
        return out.tobytes()


@functools.lru_cache(maxsize=8)
def beam_directions(elevations_deg: tuple[float, ...], n_columns: int) -> np.ndarray:
    """Unit ray directions in the LiDAR frame, (B * C, 3) float64, ring-major; column c points at azimuth
    pi - 2 pi c / C (the sweep starts behind the sensor and turns clockwise seen from above, like a Velodyne)."""
    el = np.deg2rad(np.asarray(elevations_deg))[:, None]  # (B, 1)
    az = (np.pi - 2.0 * np.pi * np.arange(n_columns) / n_columns)[None, :]  # (1, C)
    shape = (el.shape[0], n_columns)
    d = np.stack([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.broadcast_to(np.sin(el), shape)], -1)
    return d.reshape(-1, 3)  # (B, C, 3) -> (B * C, 3)


def simulate_scan(tracer: Tracer, T_world_lidar: np.ndarray, spec: LidarSpec, rng: np.random.Generator) -> LidarScan:
    """Cast the beam pattern of ``spec`` from pose T_world_lidar (4, 4) and return the noisy returns."""
    T_world_lidar = np.asarray(T_world_lidar, dtype=np.float64)
    if T_world_lidar.shape != (4, 4):
        raise ValueError(f"T_world_lidar must be (4, 4), got {T_world_lidar.shape}")
    d_lidar = beam_directions(tuple(float(e) for e in spec.elevations_deg), spec.n_columns)
    R, o = T_world_lidar[:3, :3], T_world_lidar[:3, 3]
    d_world = rotate(R, d_lidar)
    hits = tracer.cast(np.broadcast_to(o, d_world.shape), d_world)
    n = d_lidar.shape[0]
    t = hits.t.astype(np.float64)
    mat = hits.material
    sigma = spec.range_sigma_m + RANGE_SIGMA_M[mat]
    noisy = t + rng.standard_normal(n) * sigma
    cos_inc = np.abs(hits.normal[:, 0] * d_world[:, 0] + hits.normal[:, 1] * d_world[:, 1]
                     + hits.normal[:, 2] * d_world[:, 2])
    a = np.where(_RETRO[mat], 0.85, 0.6)
    lobe = a + (1.0 - a) * cos_inc
    raw = hits.reflectivity * lobe
    intensity = np.clip(raw + rng.standard_normal(n) * 0.02, 0.0, 1.0)
    far = np.clip(t / spec.max_range_m, 0.0, 1.0)
    p_drop = (spec.dropout + DROPOUT[mat] + 0.5 * (raw < 0.03) + 0.25 * (1.0 - cos_inc) ** 8 + 0.4 * far ** 4)
    keep = (hits.hit & (noisy > spec.min_range_m) & (t < spec.max_range_m)
            & (rng.random(n) >= np.clip(p_drop, 0.0, 1.0)))
    idx = np.nonzero(keep)[0]
    points = d_lidar[idx] * noisy[idx, None]
    return LidarScan(points.astype(np.float32), intensity[idx].astype(np.float32),
                     (idx // spec.n_columns).astype(np.int16), (idx % spec.n_columns).astype(np.int32),
                     noisy[idx].astype(np.float32))
