"""Depth-discontinuity points: rings from the scan order, foreground outlines, grazing ground rejected."""

import numpy as np
import pytest
from edge_toy import GROUND_Z, toy_scan

from calib_app.edges.lidar_edges import LidarEdgeConfig, detect_depth_edges, ground_mask
from calib_app.io.rings import rings_for, rings_from_elevation, rings_from_scan_order


@pytest.fixture(scope="module")
def scan():
    return toy_scan()


def test_rings_from_scan_order_either_sweep(scan):
    points, _ = scan
    rings = rings_from_scan_order(points)
    assert rings is not None and rings.max() + 1 == 64
    # ring 0 after renumbering is the lowest beam
    el = np.arctan2(points[:, 2], np.hypot(points[:, 0], points[:, 1]))
    assert el[rings == 0].mean() < el[rings == 63].mean()
    # the same scan with the azimuth running the other way inside every ring
    flipped = points * np.array([1.0, -1.0, 1.0], np.float32)
    assert rings_from_scan_order(flipped).max() + 1 == 64


def test_rings_fall_back_to_elevation_for_unordered_clouds(scan):
    points, _ = scan
    shuffled = points[np.random.default_rng(0).permutation(len(points))]
    assert rings_from_scan_order(shuffled) is None
    rings = rings_for(shuffled)
    np.testing.assert_array_equal(rings, rings_from_elevation(shuffled))
    assert 50 <= rings.max() + 1 <= 80


def column_major(points, rings):
    """The scan reordered as ROS drivers store it: firing column by column (all lasers at each azimuth)."""
    az = np.arctan2(points[:, 1], points[:, 0])
    order = np.lexsort((rings, np.round(np.degrees(az) / 0.2)))
    return order


def test_given_rings_are_used_and_numbered_by_elevation(scan):
    points, _ = scan
    rings = rings_from_scan_order(points)
    order = column_major(points, rings)
    assert rings_from_scan_order(points[order]) is None  # no longer readable from the order
    top_first = 63 - rings[order]  # Ouster numbers its beams from the top
    np.testing.assert_array_equal(rings_for(points[order], top_first), rings[order])
    with pytest.raises(ValueError, match="rings must be"):
        rings_for(points, rings[:-1])


def test_column_major_scan_with_its_ring_field_gives_the_scan_order_outlines(scan):
    """The same scan in firing order: with the file's ring ids its outlines are those of the ring-by-ring scan."""
    points, _ = scan
    rings = rings_from_scan_order(points)
    order = column_major(points, rings)
    ref = detect_depth_edges(points)
    got = detect_depth_edges(points[order], rings=rings_for(points[order], rings[order]))
    assert len(ref) > 100
    np.testing.assert_array_equal(np.sort(order[got.index]), np.sort(ref.index))
    by_index = np.argsort(order[got.index])
    np.testing.assert_allclose(got.points[by_index], ref.points[np.argsort(ref.index)], atol=1e-6)


def test_a_note_once_when_rings_come_from_elevation(scan, caplog, monkeypatch):
    import calib_app.io.rings as le

    points, _ = scan
    monkeypatch.setattr(le, "_noted", set())
    shuffled = points[np.random.default_rng(1).permutation(len(points))]
    with caplog.at_level("WARNING", logger="calib_app"):
        rings_for(shuffled)
        rings_for(shuffled)
        rings_for(points)
    assert len(caplog.records) == 1 and "ring field" in caplog.records[0].getMessage()


def test_outline_points_are_the_near_side_of_jumps_not_the_ground(scan):
    points, _ = scan
    edges = detect_depth_edges(points)
    assert len(edges) > 100
    near = points[edges.index]
    r_near = np.linalg.norm(near, axis=1)
    # every kept point is the near side: a far neighbour exists at least min_jump behind it
    assert np.all(edges.jump_m >= 0.3 - 1e-6)
    assert np.all(edges.jump_m >= 0.1 * r_near - 1e-4)
    # the flat road, seen at grazing angles, gives (almost) no outline points
    on_road = near[:, 2] < GROUND_Z + 0.05
    assert on_road.mean() < 0.05
    # both kinds: vertical outlines (along rings) and horizontal ones (across rings)
    assert (edges.direction == 0).sum() > 20 and (edges.direction == 1).sum() > 20
    assert np.all(edges.gap_rad > 0) and np.all(edges.weights > 0)


@pytest.mark.parametrize("fraction", [0.5, 0.75, 1.0])
def test_beam_fraction_places_points_between_the_two_beams(scan, fraction):
    points, _ = scan
    on = detect_depth_edges(points, LidarEdgeConfig(beam_fraction=fraction))
    off = detect_depth_edges(points, LidarEdgeConfig(beam_fraction=0.0))
    np.testing.assert_array_equal(on.index, off.index)
    # same range, direction moved by that fraction of the gap, towards the far beam
    np.testing.assert_allclose(np.linalg.norm(on.points, axis=1), np.linalg.norm(off.points, axis=1), rtol=1e-5)
    unit = lambda q: q / np.linalg.norm(q, axis=1, keepdims=True)  # noqa: E731
    moved = np.arccos(np.clip(np.sum(unit(on.points) * unit(off.points), axis=1), -1, 1))
    np.testing.assert_allclose(moved, on.gap_rad * fraction, atol=2e-4)


def test_beam_fraction_outside_the_gap_is_refused():
    with pytest.raises(ValueError, match="beam_fraction"):
        LidarEdgeConfig(beam_fraction=1.5)


def test_support_filter_drops_isolated_jumps(scan):
    points, _ = scan
    loose = detect_depth_edges(points, LidarEdgeConfig(min_support=0))
    strict = detect_depth_edges(points, LidarEdgeConfig(min_support=1))
    assert set(strict.index.tolist()) <= set(loose.index.tolist())
    # a lone return 5 m in front of the wall on one beam: a jump with no neighbour on the same outline
    r = np.linalg.norm(points, axis=1)
    i = int(np.flatnonzero((r > 29) & (np.abs(points[:, 1]) < 0.5) & (points[:, 2] > 0))[0])
    spiky = points.copy()
    spiky[i] *= (r[i] - 5.0) / r[i]
    assert i in detect_depth_edges(spiky, LidarEdgeConfig(min_support=0)).index
    assert i not in detect_depth_edges(spiky, LidarEdgeConfig(min_support=1)).index


def test_ground_mask(scan):
    points, _ = scan
    g = ground_mask(points)
    assert g[points[:, 2] < GROUND_Z + 0.01].all()
    # a heuristic: objects whose surroundings show no road (behind other objects) may pass as ground
    assert g[points[:, 2] > GROUND_Z + 1.0].mean() < 0.05


def test_bad_input():
    with pytest.raises(ValueError, match=r"\(N, 3\)"):
        detect_depth_edges(np.zeros((10, 2)))
    with pytest.raises(ValueError, match="rings"):
        detect_depth_edges(np.ones((10, 3)), rings=np.zeros(3))
