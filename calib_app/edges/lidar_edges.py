"""LiDAR depth-discontinuity points: the foreground side of range jumps along and across the scan rings.

A spinning LiDAR sees an object outline as a jump in range between neighbouring beams. The point on the near side
of the jump lies on the outline that the camera also sees as an image edge; the far side does not (it is where the
beam slipped past the object, and parallax moves it off the outline). So we keep the near point of every jump.

Rings come from the scan order when the cloud is ordered as a spinning sensor writes it (KITTI's .bin: ring after
ring, azimuth wrapping once per ring), else from binning the elevation angle. Neighbours along a ring are
consecutive points of the ring sorted by azimuth; neighbours across rings are the nearest points in the same azimuth
column of a range image (rings sorted by elevation).

A jump only counts when the far point is not predicted by the near surface: we extrapolate inverse depth linearly
from the near point and its other neighbour, so a surface seen at a grazing angle (ground far ahead, a wall along
the road) whose range grows quickly but smoothly is not mistaken for an outline.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from calib_app.config import Config
from calib_app.io.rings import check_points, rings_for


@dataclass(frozen=True)
class LidarEdgeConfig(Config):
    """Parameters of the depth-discontinuity detector.

    min_jump_m / rel_jump: a jump counts when far - near >= max(min_jump_m, rel_jump * near).
    grazing_rel: the far point must be at least this relative distance beyond the range that the near surface
        predicts (linear extrapolation of inverse depth) — rejects grazing surfaces.
    max_gap_factor: neighbours further apart in azimuth than this many times the ring's median step are not
        neighbours (a no-return gap between them).
    min_range_m / max_range_m: near points outside this range are ignored (the car body; far noise).
    column_deg: azimuth bin of the range image used for neighbours across rings.
    vertical: also detect jumps across rings (horizontal outlines: car roofs, wall tops).
    weight_cap_m: weight = sqrt(min(jump, weight_cap_m)), so a few huge jumps do not dominate.
    ground_cell_m / ground_height_m: a point within ground_height_m of the lowest point of the surrounding 3x3
        cells of ground_cell_m counts as ground, and ground never makes a jump across rings (laser-to-laser range
        biases of a 64-beam sensor make ring-to-ring steps on the road look like outlines).
    beam_fraction: where in the gap between the near and the far beam each edge point goes, as a fraction of the
        angle from the near beam (0: at the near beam; 0.5: halfway, the default; see detect_depth_edges).
    min_support / support_cols: an outline point needs at least min_support points of the same outline next to it
        (same direction, range within 5% + 0.2 m; along a vertical outline: the rings above and below within
        +-support_cols columns; along a horizontal one: the same ring within +-support_cols columns). Foliage and
        clutter give isolated jumps; object outlines are continuous.
    """

    min_jump_m: float = 0.3
    rel_jump: float = 0.1
    grazing_rel: float = 0.1
    max_gap_factor: float = 3.0
    min_range_m: float = 2.0
    max_range_m: float = 60.0
    column_deg: float = 0.2
    vertical: bool = True
    weight_cap_m: float = 2.0
    ground_cell_m: float = 2.0
    ground_height_m: float = 0.25
    beam_fraction: float = 0.5
    min_support: int = 1
    support_cols: int = 3

    def __post_init__(self) -> None:
        if not 0.0 <= self.beam_fraction <= 1.0:
            raise ValueError(f"beam_fraction must be in [0, 1], got {self.beam_fraction}")


@dataclass(frozen=True, eq=False)
class LidarEdges:
    """Depth-discontinuity points of one scan.

    points: (E, 3) float32 in the LiDAR frame (at the near range, beam_fraction of the way to the far beam);
    weights: (E,) float32 > 0; index: (E,) int64 of the near point in the input cloud;
    jump_m: (E,) float32 range jump behind each point; direction: (E,) int8, 0 = along a ring, 1 = across rings;
    gap_rad: (E,) float32 angle between the near and the far beam: the true outline lies somewhere in that gap.
    """

    points: np.ndarray
    weights: np.ndarray
    index: np.ndarray
    jump_m: np.ndarray
    direction: np.ndarray
    gap_rad: np.ndarray

    def __len__(self) -> int:
        return int(self.points.shape[0])


def detect_depth_edges(points: np.ndarray, config: LidarEdgeConfig = LidarEdgeConfig(),
                       rings: np.ndarray | None = None) -> LidarEdges:
    """Foreground depth-discontinuity points of one scan.

    points: (N, 3) in the LiDAR frame (sensor at the origin). rings: optional (N,) ring id; by default from the scan
    order, falling back to elevation bins. A point can be found along and across rings; it is kept once with the
    larger jump. The edge point is placed at the near range but in the direction ``beam_fraction`` of the way to
    the far beam (halfway by default): the true outline lies somewhere between the two beams, and the near beam
    alone sits inside the object by half a beam step on average (about 2.5 px vertically on KITTI), which biases
    the fit (docs/objective-study.md measures four placements).
    """
    p = check_points(points).astype(np.float64)
    n = p.shape[0]
    rings = rings_for(p) if rings is None else rings
    rings = np.asarray(rings).astype(np.int64).reshape(-1)
    if rings.shape[0] != n:
        raise ValueError(f"rings must be ({n},), got {rings.shape}")
    jump = np.zeros(n)
    far = np.full(n, -1, dtype=np.int64)
    direction = np.zeros(n, dtype=np.int8)
    if n < 5:
        return _pack(p, jump, far, direction, config)
    r = np.linalg.norm(p, axis=1)
    az = np.arctan2(p[:, 1], p[:, 0])

    # --- along rings: sort by (ring, azimuth); neighbours are consecutive entries of the same ring
    order = np.lexsort((az, rings))
    jump_h, far_h = _jumps_along_sequence(r[order], az[order], rings[order], config)
    jump[order] = jump_h
    far[order] = np.where(far_h >= 0, order[np.maximum(far_h, 0)], -1)

    if config.vertical:
        # --- across rings: range image (ring rank by elevation) x (azimuth column), nearest point per cell
        el = np.arctan2(p[:, 2], np.hypot(p[:, 0], p[:, 1]))
        jump_v, far_v = _jumps_across_rings(r, az, el, rings, config)
        jump_v = np.where(ground_mask(p, config.ground_cell_m, config.ground_height_m), 0.0, jump_v)
        use_v = jump_v > jump
        jump = np.where(use_v, jump_v, jump)
        far = np.where(use_v, far_v, far)
        direction = np.where(use_v, 1, 0).astype(np.int8)
    near_ok = (r >= config.min_range_m) & (r <= config.max_range_m)
    jump = np.where(near_ok, jump, 0.0)
    if config.min_support > 0:
        support = outline_support(r, az, rings, jump > 0, direction, config.column_deg, config.support_cols)
        jump = np.where(support >= config.min_support, jump, 0.0)
    return _pack(p, jump, far, direction, config)


def ground_mask(points: np.ndarray, cell_m: float = 2.0, height_m: float = 0.25) -> np.ndarray:
    """Mask (N,) of points within height_m of the lowest point in their 3x3 neighbourhood of cell_m cells."""
    p = check_points(points)
    if p.shape[0] == 0:
        return np.zeros(0, dtype=bool)
    ij = np.floor(p[:, :2] / cell_m).astype(np.int64)
    ij -= ij.min(axis=0)
    shape = tuple(int(v) + 3 for v in ij.max(axis=0))
    flat = (ij[:, 0] + 1) * shape[1] + (ij[:, 1] + 1)
    zmin = np.full(shape[0] * shape[1], np.inf)
    np.minimum.at(zmin, flat, p[:, 2])
    zmin = zmin.reshape(shape)  # (cells_x, cells_y), padded by one cell
    neigh = zmin.copy()
    for dx in (-1, 0, 1):
        for dy in (-1, 0, 1):
            neigh = np.minimum(neigh, np.roll(np.roll(zmin, dx, axis=0), dy, axis=1))
    return p[:, 2] - neigh.reshape(-1)[flat] < height_m


# ----------------------------------------------------------------------------------------------------- internals
def _pair_jump(r_near: np.ndarray, r_far: np.ndarray, r_prev: np.ndarray, prev_ok: np.ndarray,
               a_near: np.ndarray, a_far: np.ndarray, a_prev: np.ndarray, config: LidarEdgeConfig) -> np.ndarray:
    """Jump (far - near) where it counts as an outline, else 0.

    r_prev / a_prev: range and beam angle of the near point's other neighbour; a_*: beam angles (radians) along the
    direction of the pair. Inverse depth of a plane is (locally) linear in the beam angle, so extrapolating 1/r from
    (a_prev, a_near) to a_far predicts the next beam on the near surface; a far point at (about) that range is the
    same surface seen at a grazing angle, not an outline.
    """
    d = r_far - r_near
    big = d >= np.maximum(config.min_jump_m, config.rel_jump * r_near)
    with np.errstate(divide="ignore", invalid="ignore"):
        da_prev = a_near - a_prev
        slope = np.where(prev_ok & (np.abs(da_prev) > 1e-9), (1.0 / r_near - 1.0 / r_prev) / da_prev, 0.0)
        inv_pred = 1.0 / r_near + slope * (a_far - a_near)
        r_pred = np.where(inv_pred > 1e-6, 1.0 / inv_pred, np.inf)
    not_grazing = ~prev_ok | (r_far > r_pred * (1.0 + config.grazing_rel))
    return np.where(big & not_grazing, d, 0.0)


def _jumps_along_sequence(r: np.ndarray, az: np.ndarray, ring: np.ndarray,
                          config: LidarEdgeConfig) -> tuple[np.ndarray, np.ndarray]:
    """Jump behind each point of a (ring, azimuth)-sorted sequence, (N,) float64 (0 where none), and the position
    of the far neighbour in the sequence, (N,) int64 (-1 where none)."""
    n = r.shape[0]
    same = ring[1:] == ring[:-1]
    step = az[1:] - az[:-1]  # >= 0 inside a ring
    # the ring's typical azimuth step, to tell a neighbour from a gap of missing returns
    med = np.zeros(int(ring.max()) + 1)
    for k in np.unique(ring):
        s = step[same & (ring[:-1] == k)]
        med[k] = np.median(s) if s.size else np.inf
    link = same & (step <= config.max_gap_factor * med[ring[:-1]])  # link i <-> i+1, (N-1,)
    left_ok = np.concatenate([[False], link])  # i has a neighbour i-1
    right_ok = np.concatenate([link, [False]])  # i has a neighbour i+1
    r_left = np.concatenate([[np.inf], r[:-1]])
    r_right = np.concatenate([r[1:], [np.inf]])
    a_left = np.concatenate([[0.0], az[:-1]])
    a_right = np.concatenate([az[1:], [0.0]])
    # near point i, far point i+1; the near surface continues from i-1
    j_right = np.where(right_ok, _pair_jump(r, r_right, r_left, left_ok, az, a_right, a_left, config), 0.0)
    # near point i, far point i-1; the near surface continues from i+1
    j_left = np.where(left_ok, _pair_jump(r, r_left, r_right, right_ok, az, a_left, a_right, config), 0.0)
    out = np.maximum(j_left, j_right)
    i = np.arange(n)
    far = np.where(out <= 0, -1, np.where(j_right >= j_left, i + 1, i - 1))
    return out, far


def _jumps_across_rings(r: np.ndarray, az: np.ndarray, el: np.ndarray, ring: np.ndarray,
                        config: LidarEdgeConfig) -> tuple[np.ndarray, np.ndarray]:
    """Jump behind each point towards the ring above or below, via a range image: (N,) float64, and the index of
    the far point, (N,) int64 (-1 where none)."""
    n = r.shape[0]
    n_col = int(np.ceil(360.0 / config.column_deg))
    col = np.floor((np.degrees(az) + 180.0) / config.column_deg).astype(np.int64) % n_col
    ring_ids, row = np.unique(ring, return_inverse=True)
    n_row = ring_ids.size
    out = np.zeros(n)
    far = np.full(n, -1, dtype=np.int64)
    if n_row < 3:
        return out, far
    # nearest point per cell: sort by range descending so the last write (the nearest) wins
    cell = row * n_col + col
    order = np.argsort(-r, kind="stable")
    img_r = np.full(n_row * n_col, np.nan)
    img_e = np.zeros(n_row * n_col)
    img_i = np.full(n_row * n_col, -1, dtype=np.int64)
    img_r[cell[order]] = r[order]
    img_e[cell[order]] = el[order]
    img_i[cell[order]] = order
    img_r = img_r.reshape(n_row, n_col)  # (rows, cols)
    img_e = img_e.reshape(n_row, n_col)
    img_i = img_i.reshape(n_row, n_col)
    pad = np.full((1, n_col), np.nan)
    ipad = np.full((1, n_col), -1, dtype=np.int64)
    up = np.vstack([pad, img_r[:-1]])  # row - 1 (the ring below in elevation)
    dn = np.vstack([img_r[1:], pad])  # row + 1
    e_up = np.vstack([pad, img_e[:-1]])
    e_dn = np.vstack([img_e[1:], pad])
    i_up = np.vstack([ipad, img_i[:-1]])
    i_dn = np.vstack([img_i[1:], ipad])
    valid = ~np.isnan(img_r)
    with np.errstate(invalid="ignore"):
        j_dn = np.where(valid & ~np.isnan(dn),
                        _pair_jump(img_r, dn, up, ~np.isnan(up), img_e, e_dn, e_up, config), 0.0)
        j_up = np.where(valid & ~np.isnan(up),
                        _pair_jump(img_r, up, dn, ~np.isnan(dn), img_e, e_up, e_dn, config), 0.0)
    j_dn, j_up = np.nan_to_num(j_dn), np.nan_to_num(j_up)
    j = np.maximum(j_dn, j_up)
    i_far = np.where(j_dn >= j_up, i_dn, i_up)
    hit = valid & (j > 0)
    out[img_i[hit]] = j[hit]
    far[img_i[hit]] = i_far[hit]
    return out, far


def outline_support(r: np.ndarray, az: np.ndarray, ring: np.ndarray, is_edge: np.ndarray, direction: np.ndarray,
                    column_deg: float = 0.2, support_cols: int = 3, range_rel: float = 0.05) -> np.ndarray:
    """Number of neighbouring edge points (N,) int64 on the same outline as each point (0 for non-edges).

    r, az (radians), ring: (N,) range, azimuth and ring id; is_edge (N,) bool; direction (N,) 0 = outline found
    along a ring (neighbours: the rings just above and below, within +-support_cols azimuth columns of
    column_deg), 1 = across rings (neighbours: the same ring, within +-support_cols columns). Neighbours count when
    their range is within range_rel * range + 0.2 m.
    """
    n = r.shape[0]
    support = np.zeros(n, dtype=np.int64)
    idx = np.flatnonzero(is_edge)
    if idx.size == 0:
        return support
    n_col = int(np.ceil(360.0 / column_deg))
    col = np.floor((np.degrees(az[idx]) + 180.0) / column_deg).astype(np.int64) % n_col
    _, row = np.unique(ring, return_inverse=True)
    row = row[idx]
    n_row = int(row.max()) + 3
    k = int(support_cols)
    for d in (0, 1):
        sel = direction[idx] == d
        rr, cc, ii = row[sel], col[sel], idx[sel]
        # range image of this direction's outline points, padded: rows by 1, columns by k
        img = np.full((n_row, n_col + 2 * k), np.nan)
        img[rr + 1, cc + k] = r[ii]
        rows = (-1, 1) if d == 0 else (0,)
        count = np.zeros(ii.size, dtype=np.int64)
        for dr in rows:
            for dc in range(-k, k + 1):
                if dr == 0 and dc == 0:
                    continue
                other = img[rr + 1 + dr, (cc + dc) % n_col + k]
                with np.errstate(invalid="ignore"):
                    count += np.abs(other - r[ii]) < range_rel * r[ii] + 0.2
        support[ii] = count
    return support


def _pack(p: np.ndarray, jump: np.ndarray, far: np.ndarray, direction: np.ndarray,
          config: LidarEdgeConfig) -> LidarEdges:
    idx = np.flatnonzero((jump > 0) & (far >= 0))
    w = np.sqrt(np.minimum(jump[idx], config.weight_cap_m))
    q = p[idx]
    r = np.linalg.norm(q, axis=1, keepdims=True)
    d_near = q / np.maximum(r, 1e-9)
    d_far = p[far[idx]] / np.maximum(np.linalg.norm(p[far[idx]], axis=1, keepdims=True), 1e-9)
    gap = np.arccos(np.clip(np.sum(d_near * d_far, axis=1), -1.0, 1.0))
    if config.beam_fraction > 0 and idx.size:
        q = r * _slerp(d_near, d_far, gap, config.beam_fraction)
    return LidarEdges(points=q.astype(np.float32), weights=w.astype(np.float32), index=idx.astype(np.int64),
                      jump_m=jump[idx].astype(np.float32), direction=direction[idx].astype(np.int8),
                      gap_rad=gap.astype(np.float32))


def _slerp(u: np.ndarray, v: np.ndarray, angle: np.ndarray, f: float) -> np.ndarray:
    """Unit directions (E, 3) the fraction f of the way from u to v (unit, (E, 3)) along the great circle;
    angle: (E,) radians between them."""
    s = np.sin(angle)
    ok = s > 1e-9
    a = np.where(ok, np.sin((1.0 - f) * angle) / np.where(ok, s, 1.0), 1.0 - f)
    b = np.where(ok, np.sin(f * angle) / np.where(ok, s, 1.0), f)
    w = a[:, None] * u + b[:, None] * v
    return w / np.linalg.norm(w, axis=1, keepdims=True)
