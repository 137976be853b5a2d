"""Quantitative alignment: at the true extrinsic, LiDAR depth discontinuities fall on image edges, clearly more than
at a 1 deg or 5 cm error.

Depth edges: neighbouring returns, along a ring or down a column, whose ranges jump by > max(0.5 m, 10 %) (15 % and
>= 0.43 m above the road for column neighbours, so the ground's own range steps do not count); the edge point is
placed at the nearer range on the bisector of the two beams, where the silhouette is. Image edges: Canny(40, 120) on
the grey image. Score: mean distance (px, capped at 5) from the projected edge points (depth < 15 m) to the nearest
image edge, and the fraction within 1.5 px, pooled over eight full-resolution frames (seeds 0..7).
Measured with this simulator (``pytest tests/synth/test_alignment.py -s`` prints the table): truth 1.15 px / 0.75;
the closest perturbation, 5 cm along the optical axis, 1.43 px / 0.64; 5 cm sideways or up 1.9-2.3 px / 0.46-0.50;
1 deg rotations 2.4-3.2 px / 0.31-0.42.
"""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from calib_app.geometry.se3 import apply, axis_angle_to_matrix, make_T
from calib_app.synth.generate import SequenceSim

MARGIN_PX = 0.15  # asserted; measured worst margin 0.28 px
MARGIN_FRACTION = 0.05  # asserted; measured worst margin 0.11
PERTURBATIONS = [(f"rot {axis} {sign:+d} deg", np.eye(3)[i] * np.deg2rad(sign), np.zeros(3))
                 for i, axis in enumerate("xyz") for sign in (1, -1)]
PERTURBATIONS += [(f"trans {axis} {sign * 5:+d} cm", np.zeros(3), np.eye(3)[i] * 0.05 * sign)
                  for i, axis in enumerate("xyz") for sign in (1, -1)]


def _bisector_edges(p: np.ndarray, r: np.ndarray, i: np.ndarray) -> np.ndarray:
    """Edge points between sorted neighbours i and i + 1: the nearer range along the mean of their directions."""
    bisector = p[i] / r[i, None] + p[i + 1] / r[i + 1, None]
    bisector /= np.linalg.norm(bisector, axis=1, keepdims=True)
    return bisector * np.minimum(r[i], r[i + 1])[:, None]


def depth_edge_points(scan, min_jump: float = 0.5, rel: float = 0.1, rel_vertical: float = 0.15,
                      min_z: float = -1.3) -> np.ndarray:
    """(E, 3) LiDAR-frame points on range discontinuities between adjacent returns (along rings and columns)."""
    ring, col = scan.ring.astype(np.int64), scan.column.astype(np.int64)
    out = []
    for major, minor, jump_rel in ((ring, col, rel), (col, ring, rel_vertical)):
        order = np.lexsort((minor, major))
        a, b = major[order], minor[order]
        r, p = scan.range_m[order].astype(np.float64), scan.points[order].astype(np.float64)
        adjacent = (a[1:] == a[:-1]) & (b[1:] - b[:-1] == 1)
        near = np.minimum(r[1:], r[:-1])
        edge = adjacent & (np.abs(r[1:] - r[:-1]) > np.maximum(min_jump, jump_rel * near))
        if major is col:  # down a column: the nearer point must be off the ground
            edge &= np.where(r[1:] < r[:-1], p[1:, 2], p[:-1, 2]) > min_z
        out.append(_bisector_edges(p, r, np.nonzero(edge)[0]))
    return np.concatenate(out)


def edge_distance(points: np.ndarray, dist_to_edge: np.ndarray, camera, T_cam_lidar, max_depth=15.0) -> np.ndarray:
    """(M,) distance (px) from each in-view projected point to the nearest image edge."""
    p = apply(T_cam_lidar, points)
    m = camera.in_frustum(p, max_depth=max_depth)
    uv, _ = camera.project(p[m])
    u = np.clip(np.rint(uv[:, 0]).astype(int), 0, camera.width - 1)
    v = np.clip(np.rint(uv[:, 1]).astype(int), 0, camera.height - 1)
    return dist_to_edge[v, u]


@pytest.fixture(scope="module")
def frames():
    return [SequenceSim(seed, 0, 2).render(1) for seed in range(8)]  # full resolution: hdl64 + kitti camera


@pytest.mark.slow
def test_depth_edges_meet_image_edges_best_at_the_true_extrinsic(frames):
    d = {"truth": []} | {name: [] for name, _, _ in PERTURBATIONS}
    for f in frames:
        edges = cv2.Canny(cv2.cvtColor(f.image, cv2.COLOR_RGB2GRAY), 40, 120)
        dist = cv2.distanceTransform((edges == 0).astype(np.uint8), cv2.DIST_L2, 3)
        pts = depth_edge_points(f.scan)
        d["truth"].append(edge_distance(pts, dist, f.camera, f.T_cam_lidar))
        for name, rotvec, t in PERTURBATIONS:
            T = make_T(axis_angle_to_matrix(rotvec), t) @ f.T_cam_lidar  # error applied in the camera frame
            d[name].append(edge_distance(pts, dist, f.camera, T))
    d = {k: np.concatenate(v) for k, v in d.items()}
    mean_px = {k: float(np.minimum(v, 5.0).mean()) for k, v in d.items()}
    within = {k: float((v <= 1.5).mean()) for k, v in d.items()}
    print(f"\n{'T_cam_lidar':<16} {'mean px':>8} {'within 1.5 px':>14}   ({d['truth'].size} edge points, 8 frames)")
    for k in d:
        print(f"{k:<16} {mean_px[k]:8.2f} {within[k]:14.3f}")
    assert d["truth"].size > 1000
    assert mean_px["truth"] < 1.5 and within["truth"] > 0.65, (mean_px["truth"], within["truth"])
    for name, _, _ in PERTURBATIONS:
        assert mean_px[name] - mean_px["truth"] >= MARGIN_PX, (name, mean_px)
        assert within["truth"] - within[name] >= MARGIN_FRACTION, (name, within)
