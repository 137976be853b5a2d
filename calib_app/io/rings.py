"""Laser rings of a spinning LiDAR's scan: from the file's ring field, the scan order, or elevation bins.

The edge method follows range jumps along and across rings, so it needs each point's ring; ROS drivers write a
``ring`` field, KITTI's .bin is stored ring by ring, and anything else falls back to elevation bins.
"""

from __future__ import annotations

import logging

import numpy as np

log = logging.getLogger(__name__)
_noted: set[str] = set()  # notes already logged by this process (prepare runs once per speed and frame)


def rings_from_scan_order(points: np.ndarray, min_rings: int = 8) -> np.ndarray | None:
    """Ring id (N,) int64 from a cloud stored in scan order, or None when the order does not look like one.

    A new ring starts where the azimuth jumps back against the sweep (the sweep may turn either way): the +-180 deg
    wrap after a full turn, or a step back of more than 20 deg (a scan that covers only a sector). The first and
    last segments of a KITTI scan are the two halves of one ring cut at the start azimuth; they are kept as
    separate rings (no neighbour is taken across the cut). Ring ids are then renumbered by median elevation.
    """
    p = check_points(points)
    if p.shape[0] < 2:
        return None
    az = np.degrees(np.arctan2(p[:, 1], p[:, 0]))
    raw = np.diff(az)
    sweep = np.sign(np.median(raw))  # +1: azimuth grows along a ring, -1: it falls
    if sweep == 0:
        return None
    d = np.where(raw > 180.0, raw - 360.0, np.where(raw < -180.0, raw + 360.0, raw))  # steps without the wrap
    wrap = (np.abs(raw) > 180.0) & (sweep * raw < 0)
    starts = np.flatnonzero(wrap | (sweep * d < -20.0)) + 1
    n_seg = starts.size + 1
    if n_seg < min_rings:
        return None
    seg = np.zeros(p.shape[0], dtype=np.int64)
    seg[starts] = 1
    seg = np.cumsum(seg)
    # in a real scan order each segment is long and (nearly always) monotone in azimuth
    if np.median(np.bincount(seg)) < 100:
        return None
    inside = np.diff(seg) == 0
    if np.mean(sweep * d[inside] >= -1e-3) < 0.9:
        return None
    return _renumber_by_elevation(p, seg)


def rings_from_elevation(points: np.ndarray, ring_deg: float = 0.4) -> np.ndarray:
    """Ring id (N,) int64 by binning the elevation angle in steps of ring_deg (for unordered clouds)."""
    p = check_points(points)
    el = np.degrees(np.arctan2(p[:, 2], np.hypot(p[:, 0], p[:, 1])))
    ring = np.floor((el - el.min()) / ring_deg).astype(np.int64) if p.shape[0] else np.zeros(0, np.int64)
    return ring


def rings_for(points: np.ndarray, given: np.ndarray | None = None) -> np.ndarray:
    """Ring id (N,) int64, numbered by elevation: the given ids (the file's ring field) when there are any, else
    from the scan order when the cloud has one, else from elevation bins (with a logged note: they split beams that
    are not level and merge close ones, and the outlines suffer)."""
    if given is not None:
        given = np.asarray(given).astype(np.int64).reshape(-1)
        if given.shape[0] != len(points):
            raise ValueError(f"rings must be ({len(points)},), got {given.shape}")
        _, seg = np.unique(given, return_inverse=True)
        return _renumber_by_elevation(check_points(points), seg.reshape(-1))
    rings = rings_from_scan_order(points)
    if rings is None:
        _note_once("the cloud is neither in scan order (ring by ring, as KITTI's .bin) nor has a ring field: "
                    "rings from elevation bins, which weakens the outlines; a .pcd/.ply with a 'ring' field "
                    "(as ROS drivers write) avoids this")
        return rings_from_elevation(points)
    return rings


def _note_once(message: str) -> None:
    if message not in _noted:
        _noted.add(message)
        log.warning(message)


def check_points(points: np.ndarray) -> np.ndarray:
    """points as an array, checked to be (N, 3)."""
    p = np.asarray(points)
    if p.ndim != 2 or p.shape[1] != 3:
        raise ValueError(f"points must be (N, 3), got {p.shape}")
    return p


def _renumber_by_elevation(p: np.ndarray, seg: np.ndarray) -> np.ndarray:
    el = np.arctan2(p[:, 2], np.hypot(p[:, 0], p[:, 1]))
    n_seg = int(seg.max()) + 1
    med = np.array([np.median(el[seg == s]) if np.any(seg == s) else 0.0 for s in range(n_seg)])
    rank = np.empty(n_seg, dtype=np.int64)
    rank[np.argsort(med, kind="stable")] = np.arange(n_seg)
    return rank[seg]
