"""Procedural scenes: every layout builds, attributes are valid, the ego trajectory is sane, seeds are pure."""

from __future__ import annotations

import numpy as np
import pytest

from calib_app.synth.materials import MATERIALS
from calib_app.synth.scene import FRAME_DT_S, LAYOUTS, LIDAR_HEIGHT_M, build_scene


@pytest.mark.parametrize("layout", LAYOUTS)
def test_every_layout_builds_valid_geometry(layout):
    s = build_scene(5, 20, layout)
    m = s.static
    assert s.layout == layout
    assert 5_000 < m.n_faces < 300_000
    assert m.faces.min() == 0 and m.faces.max() < m.vertices.shape[0]
    assert m.material.max() < len(MATERIALS) and m.material.dtype == np.uint8
    assert np.all((m.color >= 0) & (m.color <= 1)) and np.all((m.reflectivity >= 0) & (m.reflectivity <= 1))
    assert np.all(np.isfinite(m.vertices))
    names = {MATERIALS[i].name for i in np.unique(m.material)}
    assert {"asphalt", "lane_paint", "curb", "foliage", "metal"} <= names  # road, marks, kerb, trees, poles
    if layout in ("street", "junction"):
        assert {"brick", "plaster"} & names and "glass" in names and "paving" in names
    for mover in s.movers:  # moving cars stay rigid and move at their speed
        a, b = mover.T_world_car(0.0), mover.T_world_car(1.0)
        assert np.isclose(np.linalg.norm(b[:3, 3] - a[:3, 3]), mover.speed)


def test_trajectory_drives_forward_at_lidar_height():
    s = build_scene(2, 30)
    T = s.T_world_lidar
    assert T.shape == (30, 4, 4)
    np.testing.assert_allclose(s.times, np.arange(30) * FRAME_DT_S)
    np.testing.assert_allclose(T[:, :3, :3] @ np.swapaxes(T[:, :3, :3], 1, 2), np.broadcast_to(np.eye(3), (30, 3, 3)),
                               atol=1e-12)
    assert np.all(np.diff(T[:, 0, 3]) > 0.2)  # always moving toward +x, >= 2 m/s
    assert np.all(np.abs(T[:, 2, 3] - LIDAR_HEIGHT_M) < 0.1)
    assert np.all(T[:, 0, 0] > 0.99)  # heading stays along the road (< 8 deg)


def test_scene_is_a_pure_function_of_the_seed():
    a, b, c = build_scene(9, 5), build_scene(9, 5), build_scene(10, 5)
    for field in ("vertices", "faces", "material", "color", "reflectivity"):
        np.testing.assert_array_equal(getattr(a.static, field), getattr(b.static, field))
    np.testing.assert_array_equal(a.T_world_lidar, b.T_world_lidar)
    assert a.static.n_faces != c.static.n_faces or not np.array_equal(a.static.vertices, c.static.vertices)


def test_bad_arguments():
    with pytest.raises(ValueError, match="n_frames"):
        build_scene(0, 0)
    with pytest.raises(ValueError, match="layout"):
        build_scene(0, 2, "desert")
