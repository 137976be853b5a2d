"""LiDAR reflectance edges: where the return intensity steps on one continuous surface (lane paint, dark doors in a
white wall, sign borders).

Depth outlines are rare on some frames (a highway: few poles, no walls) and constrain only the directions across
them; paint on the road and texture on walls add edges the camera sees too. Two neighbouring returns on the same
surface (ranges within a few percent) whose intensities differ by a clear margin, and whose contrast is the largest
among their neighbours along the same direction (non-maximum suppression), give an edge point halfway between them.
Neighbours are taken along a ring (consecutive in azimuth) and across rings (same azimuth column of a range image),
as in lidar_edges.py, and an edge needs a neighbour on the same edge line (outline_support) to count.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from calib_app.config import Config
from calib_app.edges.lidar_edges import LidarEdges, outline_support
from calib_app.io.rings import check_points, rings_for


@dataclass(frozen=True)
class ReflectanceEdgeConfig(Config):
    """min_contrast: intensity step, as a fraction of the scan's 99th-percentile intensity; same_surface_rel /
    same_surface_m: the two returns' ranges must agree within rel * range + m; max_gap_factor: as in LidarEdgeConfig;
    min_range_m / max_range_m: edge points outside are dropped; column_deg: range-image column width for neighbours
    across rings; vertical: also look across rings (off: a 64-beam sensor's per-laser gain differs, so every ring
    boundary looks like an edge); min_support / support_cols: as in LidarEdgeConfig;
    support_range_rel: range tolerance of those neighbours (loose: on the road, neighbouring rings are ~1 m apart
    at 15 m); box: along a ring, the step is the mean of the ``box`` returns on one side minus the other side."""

    min_contrast: float = 0.2
    same_surface_rel: float = 0.03
    same_surface_m: float = 0.1
    max_gap_factor: float = 3.0
    min_range_m: float = 2.0
    max_range_m: float = 40.0
    column_deg: float = 0.2
    vertical: bool = False
    min_support: int = 1
    support_cols: int = 3
    support_range_rel: float = 0.15
    box: int = 2


def detect_reflectance_edges(points: np.ndarray, intensity: np.ndarray,
                             config: ReflectanceEdgeConfig = ReflectanceEdgeConfig(),
                             rings: np.ndarray | None = None) -> LidarEdges:
    """Reflectance edge points of one scan (points (N, 3) LiDAR frame, intensity (N,)), as LidarEdges.

    Each edge point is the midpoint of its two returns; weights = min(step / (2 * min_contrast * p99), 1) in
    [0.5, 1]; jump_m is 0; gap_rad the angle between the two beams; index the first return of the pair.
    """
    p = check_points(points).astype(np.float64)
    n = p.shape[0]
    inten = np.asarray(intensity, dtype=np.float64).reshape(-1)
    if inten.shape != (n,):
        raise ValueError(f"intensity must be ({n},), got {inten.shape}")
    empty = LidarEdges(np.zeros((0, 3), np.float32), np.zeros(0, np.float32), np.zeros(0, np.int64),
                       np.zeros(0, np.float32), np.zeros(0, np.int8), np.zeros(0, np.float32))
    if n < 5:
        return empty
    scale = float(np.quantile(inten, 0.99))
    if not scale > 0:
        return empty
    thr = config.min_contrast * scale
    rings = rings_for(p) if rings is None else np.asarray(rings).astype(np.int64).reshape(-1)
    if rings.shape != (n,):
        raise ValueError(f"rings must be ({n},), got {rings.shape}")
    r = np.linalg.norm(p, axis=1)
    az = np.arctan2(p[:, 1], p[:, 0])
    pairs = [_pairs_along_rings(r, az, rings, inten, thr, config)]
    if config.vertical:
        pairs.append(_pairs_across_rings(r, az, rings, inten, thr, config))
    a = np.concatenate([q[0] for q in pairs])  # first return of each edge pair
    b = np.concatenate([q[1] for q in pairs])  # second return
    contrast = np.concatenate([q[2] for q in pairs])
    direction = np.concatenate([np.full(q[0].size, d, np.int8) for d, q in enumerate(pairs)])
    if a.size == 0:
        return empty
    mid = 0.5 * (p[a] + p[b])
    r_mid = np.linalg.norm(mid, axis=1)
    keep = (r_mid >= config.min_range_m) & (r_mid <= config.max_range_m)
    if config.min_support > 0:
        ring_mid = rings[a]  # across rings: the lower ring of the pair (all pairs of two rings share it)
        support = outline_support(r_mid, np.arctan2(mid[:, 1], mid[:, 0]), ring_mid, keep, direction,
                                  config.column_deg, config.support_cols, config.support_range_rel)
        keep &= support >= config.min_support
    a, b, direction, mid, contrast = a[keep], b[keep], direction[keep], mid[keep], contrast[keep]
    ua = p[a] / np.linalg.norm(p[a], axis=1, keepdims=True)
    ub = p[b] / np.linalg.norm(p[b], axis=1, keepdims=True)
    gap = np.arccos(np.clip(np.sum(ua * ub, axis=1), -1.0, 1.0))
    w = np.minimum(contrast / (2.0 * thr), 1.0)
    return LidarEdges(points=mid.astype(np.float32), weights=w.astype(np.float32), index=a.astype(np.int64),
                      jump_m=np.zeros(a.size, np.float32), direction=direction, gap_rad=gap.astype(np.float32))


# ----------------------------------------------------------------------------------------------------- internals
def _same_surface(ra: np.ndarray, rb: np.ndarray, config: ReflectanceEdgeConfig) -> np.ndarray:
    return np.abs(ra - rb) <= config.same_surface_rel * np.minimum(ra, rb) + config.same_surface_m


def _nms(contrast: np.ndarray, linked_prev: np.ndarray, linked_next: np.ndarray) -> np.ndarray:
    """Keep pair k when its contrast is >= that of the linked pairs before and after it."""
    prev = np.concatenate([[-np.inf], contrast[:-1]])
    nxt = np.concatenate([contrast[1:], [-np.inf]])
    return (~linked_prev | (contrast >= prev)) & (~linked_next | (contrast > nxt))


def _pairs_along_rings(r, az, ring, inten, thr, config) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Edge pairs along rings: first and second return (K,) int64 and the step (K,)."""
    order = np.lexsort((az, ring))
    rs, azs, rg, it = r[order], az[order], ring[order], inten[order]
    same = rg[1:] == rg[:-1]
    step = azs[1:] - azs[:-1]
    med = np.zeros(int(rg.max()) + 1)
    for k in np.unique(rg):
        s = step[same & (rg[:-1] == k)]
        med[k] = np.median(s) if s.size else np.inf
    link = same & (step <= config.max_gap_factor * med[rg[:-1]]) & _same_surface(rs[:-1], rs[1:], config)  # (N-1,)
    # box step filter: mean intensity of the B returns after the pair minus the B before it, inside one linked run
    # (single KITTI returns alternate by +-0.1 on paint, so a one-pair difference misses most lane marks)
    B = max(int(config.box), 1)
    n = rs.shape[0]
    run = np.cumsum(np.concatenate([[1], ~link]))  # (N,) run id; a run = consecutive linked returns
    k = np.arange(n - 1)
    lo, hi = k - B + 1, k + B
    ok = link & (lo >= 0) & (hi <= n - 1)
    lo_c, hi_c = np.clip(lo, 0, n - 1), np.clip(hi, 0, n - 1)
    ok &= (run[lo_c] == run[k]) & (run[hi_c] == run[k])
    cs = np.concatenate([[0.0], np.cumsum(it)])
    left = (cs[k + 1] - cs[lo_c]) / B
    right = (cs[np.minimum(hi_c + 1, n)] - cs[k + 1]) / B
    contrast = np.where(ok, np.abs(right - left), 0.0)
    linked_prev = np.concatenate([[False], link[:-1] & link[1:]])
    linked_next = np.concatenate([link[:-1] & link[1:], [False]])
    hit = ok & (contrast >= thr) & _nms(contrast, linked_prev, linked_next)
    k = np.flatnonzero(hit)
    return order[k], order[k + 1], contrast[k]


def _pairs_across_rings(r, az, ring, inten, thr, config) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Edge pairs across rings (same azimuth column): lower and upper return (K,) int64 and the step (K,)."""
    n_col = int(np.ceil(360.0 / config.column_deg))
    col = np.floor((np.degrees(az) + 180.0) / config.column_deg).astype(np.int64) % n_col
    _, row = np.unique(ring, return_inverse=True)
    n_row = int(row.max()) + 1
    if n_row < 2:
        return np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros(0)
    order = np.argsort(-r, kind="stable")  # the nearest return wins its cell
    img = np.full(n_row * n_col, -1, dtype=np.int64)
    img[(row * n_col + col)[order]] = order
    img = img.reshape(n_row, n_col)  # (rows, cols) point index or -1
    lo, hi = img[:-1], img[1:]  # vertical pairs (row, row + 1), (n_row - 1, n_col)
    valid = (lo >= 0) & (hi >= 0)
    lo_s, hi_s = np.where(valid, lo, 0), np.where(valid, hi, 0)
    link = valid & _same_surface(r[lo_s], r[hi_s], config)
    contrast = np.where(link, np.abs(inten[hi_s] - inten[lo_s]), 0.0)  # (n_row - 1, n_col)
    pad = np.full((1, n_col), -np.inf)
    prev = np.vstack([pad, contrast[:-1]])
    nxt = np.vstack([contrast[1:], pad])
    hit = link & (contrast >= thr) & (contrast >= prev) & (contrast > nxt)
    return lo[hit], hi[hit], contrast[hit]
