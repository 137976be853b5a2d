"""Reflectance edges: lane paint on the toy road, found along rings."""

import numpy as np
import pytest
from edge_toy import GROUND_Z, STRIPES, toy_scan

from calib_app.edges.reflectance_edges import ReflectanceEdgeConfig, detect_reflectance_edges


def test_lane_paint_borders_are_found():
    points, intensity = toy_scan()
    e = detect_reflectance_edges(points, intensity)
    on_road = e.points[:, 2] < GROUND_Z + 0.05
    assert on_road.sum() > 40
    y = e.points[on_road, 1]
    borders = np.array([b for s in STRIPES for b in s])
    dist = np.abs(y[:, None] - borders[None]).min(axis=1)
    assert np.median(dist) < 0.05 and (dist < 0.15).mean() > 0.9
    assert np.all(e.direction == 0)  # along rings only by default
    assert np.all(e.jump_m == 0) and np.all((e.weights > 0) & (e.weights <= 1))


def test_uniform_intensity_gives_no_edges():
    points, intensity = toy_scan()
    e = detect_reflectance_edges(points, np.full_like(intensity, 0.4))
    assert len(e) == 0


def test_bad_input():
    points, intensity = toy_scan()
    with pytest.raises(ValueError, match="intensity"):
        detect_reflectance_edges(points, intensity[:-1])
    with pytest.raises(ValueError, match=r"\(N, 3\)"):
        detect_reflectance_edges(points[:, :2], intensity)
    assert ReflectanceEdgeConfig.from_yaml(ReflectanceEdgeConfig().to_yaml()) == ReflectanceEdgeConfig()
