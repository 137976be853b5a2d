"""Ray-cast LiDAR on an analytic scene (a flat ground plane): geometry, noise, intensity, dropouts."""

from __future__ import annotations

import numpy as np
import pytest

from calib_app.synth.lidar import beam_directions, simulate_scan
from calib_app.synth.meshes import M, MeshBuilder
from calib_app.synth.sensors import LIDARS
from calib_app.synth.tracer import Tracer

H = 1.73


@pytest.fixture(scope="module")
def ground():
    b = MeshBuilder()
    b.quad((0.0, 0.0, 0.0), (1000.0, 1000.0), M["asphalt"], (0.1, 0.1, 0.1), reflectivity=0.5)
    return Tracer(b.build())


def _pose():
    T = np.eye(4)
    T[2, 3] = H
    return T


def test_beam_directions_are_unit_and_ordered():
    d = beam_directions((2.0, -10.0), 8)
    assert d.shape == (16, 3)
    np.testing.assert_allclose(np.linalg.norm(d, axis=1), 1.0)
    np.testing.assert_allclose(np.degrees(np.arcsin(d[:8, 2])), 2.0)
    np.testing.assert_allclose(d[0], [-np.cos(np.radians(2)), 0, np.sin(np.radians(2))], atol=1e-12)  # behind


def test_ground_returns(ground):
    spec = LIDARS["hdl64"].reduced(1, 8)
    scan = simulate_scan(ground, _pose(), spec, np.random.default_rng(0))
    el = spec.elevations_deg[scan.ring]
    assert np.all(el < 0)  # upward beams see nothing
    np.testing.assert_allclose(scan.points[:, 2], -H, atol=0.12)  # on the plane, up to 2 cm range noise
    expected = H / np.sin(np.radians(-el))
    ok = expected < spec.max_range_m * 0.95
    assert np.median(np.abs(scan.range_m[ok] - expected[ok])) < 0.02
    assert abs(np.std(scan.range_m[ok] - expected[ok]) - 0.02) < 0.005  # the 2 cm range noise
    cos_inc = H / scan.range_m
    predicted = 0.5 * (0.6 + 0.4 * cos_inc)
    assert np.abs(np.median(scan.intensity - predicted)) < 0.01
    assert 0.0 <= scan.intensity.min() and scan.intensity.max() <= 1.0
    assert scan.points.dtype == np.float32 and scan.ring.dtype == np.int16
    n_down = int((spec.elevations_deg < 0).sum()) * spec.n_columns
    assert 0.6 < scan.points.shape[0] / n_down < 0.999  # some returns dropped (far beams more)


def test_scan_is_deterministic_given_rng(ground):
    spec = LIDARS["vlp32"].reduced(1, 10)
    a = simulate_scan(ground, _pose(), spec, np.random.default_rng(3))
    b = simulate_scan(ground, _pose(), spec, np.random.default_rng(3))
    assert a.to_kitti_bin() == b.to_kitti_bin()
    raw = np.frombuffer(a.to_kitti_bin(), dtype="<f4").reshape(-1, 4)
    np.testing.assert_array_equal(raw[:, :3], a.points)
    np.testing.assert_array_equal(raw[:, 3], a.intensity)
