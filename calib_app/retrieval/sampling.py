"""Candidate extrinsics around the current one: a Cartesian grid over 6 offsets, applied in the camera frame.

How an offset is applied (the one definition used by the whole engine, the trace and the app):

    T_cand_lidar = T_delta @ T_cam_lidar,   T_delta = [dR | dt],   dR = euler_to_matrix((rx, ry, rz))
                                                                      = Rz(rz) @ Ry(ry) @ Rx(rx)

so a LiDAR point p lands at  p_cand = dR @ (R p + t) + dt.  In words: the camera is first rotated **in place about its
own optical centre** (rx, ry, rz about the camera's x right, y down, z forward axes, radians; the camera centre in the
LiDAR frame does not move), then the points are shifted by dt along the (new) camera axes, i.e. the camera moves by
-dt in its own axes. Rotation and translation offsets are thus decoupled in the image: a rotation offset moves every
projected point by roughly the same number of pixels whatever its depth, a translation offset by parallax.
The seed's registration search (rotation about the vertical axis, translation on the ground) is the sub-grid
(ry; tx, tz), and from T_cam_lidar = I it reaches exactly the seed's ground-truth family [Ry | (tx, 0, tz)].

Grid order: row-major over the axes (rx, ry, rz, tx, ty, tz), i.e. tz varies fastest; all candidates sharing a
rotation are contiguous (the cost volume exploits this). ``params`` holds each candidate's 6 offsets
(rx, ry, rz in radians, tx, ty, tz in metres).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from calib_app.geometry.se3 import euler_to_matrix, is_rigid, make_T
from calib_app.retrieval.schedule import AXES, Level


@dataclass(frozen=True, eq=False)
class CandidateGrid:
    """The candidates of one iteration.

    T_center: (4, 4) the current T_cam_lidar; T: (M, 4, 4) float64 candidate T_cam_lidar's; params: (M, 6) float64
    offsets (rx, ry, rz rad; tx, ty, tz m); axis_values: the 6 per-axis offset lists; shape: the 6 counts;
    center_index: index of the zero offset (T[center_index] == T_center exactly).
    """

    T_center: np.ndarray
    T: np.ndarray
    params: np.ndarray
    axis_values: tuple[np.ndarray, ...]
    shape: tuple[int, ...]
    center_index: int

    @property
    def n(self) -> int:
        return int(self.T.shape[0])

    def grid_indices(self) -> np.ndarray:
        """(M, 6) integer position of every candidate along each axis."""
        return np.stack(np.unravel_index(np.arange(self.n), self.shape), axis=1)


def offsets_to_T(params: np.ndarray) -> np.ndarray:
    """Offsets (M, 6) = (rx, ry, rz rad, tx, ty, tz m) -> T_delta (M, 4, 4) = [Rz Ry Rx | t]."""
    params = np.asarray(params, dtype=np.float64)
    if params.ndim != 2 or params.shape[1] != 6:
        raise ValueError(f"params must be (M, 6), got {params.shape}")
    return make_T(euler_to_matrix(params[:, :3]), params[:, 3:])


def apply_offsets(T_center: np.ndarray, params: np.ndarray) -> np.ndarray:
    """T_cand = T_delta(params) @ T_center: (4, 4), (M, 6) -> (M, 4, 4)."""
    return offsets_to_T(params) @ np.asarray(T_center, dtype=np.float64)


def grid_params(axis_values: list[np.ndarray] | tuple[np.ndarray, ...]) -> np.ndarray:
    """Cartesian product of 6 per-axis value lists, row-major (last axis fastest) -> (M, 6)."""
    if len(axis_values) != 6:
        raise ValueError(f"need 6 axis value lists ({', '.join(AXES)}), got {len(axis_values)}")
    mesh = np.meshgrid(*[np.asarray(v, dtype=np.float64) for v in axis_values], indexing="ij")
    return np.stack([m.reshape(-1) for m in mesh], axis=1)  # (M, 6)


def sample_candidates(T_center: np.ndarray, level: Level) -> CandidateGrid:
    """The grid of ``level`` around ``T_center`` (4, 4): M = prod(level.counts) candidates, the centre included."""
    T_center = np.asarray(T_center, dtype=np.float64)
    if T_center.shape != (4, 4) or not is_rigid(T_center, 1e-6):
        raise ValueError(f"T_center must be a rigid (4, 4) transform, got shape {T_center.shape}")
    if not isinstance(level, Level):
        raise ValueError(f"level must be a Level, got {type(level).__name__}")
    values = tuple(level.axis_values())
    params = grid_params(values)
    shape = tuple(len(v) for v in values)
    center = int(np.ravel_multi_index(tuple(n // 2 for n in shape), shape))
    params[center] = 0.0  # exactly zero, so the centre candidate is T_center bit for bit
    T = apply_offsets(T_center, params)
    T[center] = T_center
    return CandidateGrid(T_center=T_center.copy(), T=T, params=params, axis_values=values, shape=shape,
                         center_index=center)
