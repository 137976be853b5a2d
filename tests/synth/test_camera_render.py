"""Ray-cast camera on an analytic scene: a ground plane seen from 1.65 m, with sky above the horizon."""

from __future__ import annotations

import numpy as np
import pytest

from calib_app.geometry.camera import PinholeCamera
from calib_app.synth.camera_render import render_image
from calib_app.synth.meshes import M, MeshBuilder
from calib_app.synth.scene import _lighting
from calib_app.synth.tracer import Tracer

H = 1.65
CAM = PinholeCamera(160, 120, np.array([[100.0, 0, 79.5], [0, 100.0, 59.5], [0, 0, 1]]))


@pytest.fixture(scope="module")
def tracer():
    b = MeshBuilder()
    b.quad((0.0, 0.0, 0.0), (2000.0, 2000.0), M["grass"], (0.1, 0.2, 0.05))
    b.box((20.0, 0.0, 1.0), (1.0, 1.0, 2.0), M["plaster"], (0.8, 0.8, 0.8))  # a white block on the optical axis
    return Tracer(b.build())


def _T_world_cam():
    T = np.eye(4)
    T[:3, :3] = [[0, 0, 1], [-1, 0, 0], [0, -1, 0]]  # camera z -> world x, camera x -> world -y, camera y -> -z
    T[:3, 3] = [0.0, 0.0, H]
    return T


def test_depth_is_exact_pinhole_geometry(tracer):
    shot = render_image(tracer, _T_world_cam(), CAM, _lighting(np.random.default_rng(0)), np.zeros(2),
                        np.random.default_rng(0))
    assert shot.image.shape == (120, 160, 3) and shot.image.dtype == np.uint8
    v = np.arange(120)
    below = v > CAM.cy + 0.5
    expected = H * CAM.fy / (v[below] - CAM.cy)  # ground seen at image row v
    col = 5  # a column away from the block
    np.testing.assert_allclose(shot.depth[below, col], expected, rtol=1e-4)
    assert np.all(np.isinf(shot.depth[v < CAM.cy - 0.5, col]))  # sky
    # the block's front face at x = 19.5 m fills the centre pixel
    assert shot.depth[60, 80] == pytest.approx(19.5, rel=1e-5)
    assert shot.image[:40].mean(axis=(0, 1))[2] > shot.image[:40].mean(axis=(0, 1))[0]  # blue-ish sky


def test_render_is_deterministic_and_noisy(tracer):
    light = _lighting(np.random.default_rng(1))
    a = render_image(tracer, _T_world_cam(), CAM, light, np.zeros(2), np.random.default_rng(5)).image
    b = render_image(tracer, _T_world_cam(), CAM, light, np.zeros(2), np.random.default_rng(5)).image
    c = render_image(tracer, _T_world_cam(), CAM, light, np.zeros(2), np.random.default_rng(6)).image
    np.testing.assert_array_equal(a, b)
    assert np.any(a != c)  # sensor noise differs with the frame's generator


def test_rejects_distorted_camera(tracer):
    cam = PinholeCamera(16, 12, CAM.K, "plumb_bob", [0.1, 0, 0, 0, 0])
    with pytest.raises(ValueError, match="pinhole"):
        render_image(tracer, _T_world_cam(), cam, _lighting(np.random.default_rng(0)), np.zeros(2),
                     np.random.default_rng(0))
