"""Procedural textures: bounded, deterministic, anchored to the world, and anti-aliased by pixel footprint."""

from __future__ import annotations

import numpy as np

from calib_app.synth.materials import MATERIAL_ID, MATERIALS, REFLECTIVITY, albedo, fbm, value_noise


def _wall(n=20000, seed=0):
    rng = np.random.default_rng(seed)
    p = np.stack([rng.uniform(0, 10, n), np.full(n, 5.0), rng.uniform(0, 6, n)], axis=1).astype(np.float32)
    normal = np.tile(np.array([[0.0, -1.0, 0.0]], np.float32), (n, 1))
    return p, normal


def test_every_material_gives_bounded_deterministic_albedo():
    p, n = _wall()
    color = np.full((p.shape[0], 3), 0.5, np.float32)
    fp = np.full(p.shape[0], 0.005, np.float32)
    for i, _ in enumerate(MATERIALS):
        mat = np.full(p.shape[0], i, np.uint8)
        a = albedo(mat, color, p, n, fp, np.zeros(2))
        assert a.shape == p.shape and a.dtype == np.float32
        assert np.all((a >= 0) & (a <= 1))
        np.testing.assert_array_equal(a, albedo(mat, color, p, n, fp, np.zeros(2)))
    assert REFLECTIVITY[MATERIAL_ID["lane_paint"]] > 2 * REFLECTIVITY[MATERIAL_ID["asphalt"]]
    assert REFLECTIVITY[MATERIAL_ID["sign"]] > 0.9


def test_brick_detail_fades_with_distance():
    p, n = _wall()
    mat = np.full(p.shape[0], MATERIAL_ID["brick"], np.uint8)
    color = np.tile(np.array([[0.4, 0.15, 0.1]], np.float32), (p.shape[0], 1))
    near = albedo(mat, color, p, n, np.full(p.shape[0], 0.002, np.float32), np.zeros(2))
    far = albedo(mat, color, p, n, np.full(p.shape[0], 0.2, np.float32), np.zeros(2))
    assert far[:, 0].std() < 0.5 * near[:, 0].std()  # mortar lines stop aliasing at 100 m
    assert abs(far[:, 0].mean() - near[:, 0].mean()) < 0.05  # while the mean colour stays


def test_noise_is_smooth_and_in_range():
    u = np.linspace(0, 50, 5001, dtype=np.float32)
    v = np.full_like(u, 3.3)
    n = value_noise(u, v)
    assert n.min() >= 0 and n.max() <= 1
    assert np.abs(np.diff(n)).max() < 0.05  # continuous at 0.01-cell steps
    f = fbm(u, v, 4)
    assert 0.2 < f.mean() < 0.8
