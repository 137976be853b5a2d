"""Surface materials of the synthetic world: LiDAR reflectivity and procedural albedo textures in world coordinates.

Every scene triangle carries a material id (an index into ``MATERIALS``), a base colour (linear RGB albedo, so one
material covers many brick, plaster or paint colours) and a LiDAR reflectivity. The camera renderer asks
``albedo(...)`` for the texture at each hit point; textures are functions of the world position on the surface, so
they stay glued to the world from frame to frame and need no UV maps. Detail finer than a pixel's footprint fades to
its mean (cheap anti-aliasing: no moire on distant brick walls).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Material:
    """name; reflectivity: LiDAR return strength at normal incidence (0..1); range_sigma_m: extra range noise
    (porous foliage); dropout: extra probability that a return is lost (glass mostly lets the beam through)."""

    name: str
    reflectivity: float
    range_sigma_m: float = 0.0
    dropout: float = 0.0


MATERIALS: tuple[Material, ...] = (
    Material("asphalt", 0.30),
    Material("lane_paint", 0.80),
    Material("concrete", 0.36),
    Material("curb", 0.40),
    Material("grass", 0.42, range_sigma_m=0.02),
    Material("dirt", 0.32),
    Material("brick", 0.30),
    Material("plaster", 0.38),
    Material("glass", 0.08, dropout=0.55),
    Material("roof", 0.22),
    Material("wood", 0.30),
    Material("car_paint", 0.30),
    Material("rubber", 0.05, dropout=0.10),
    Material("plastic", 0.15),
    Material("foliage", 0.36, range_sigma_m=0.06, dropout=0.12),
    Material("bark", 0.26),
    Material("metal", 0.35),
    Material("sign", 0.98),  # retro-reflective sheeting: the brightest returns in a real scan
    Material("paving", 0.34),
)
MATERIAL_ID = {m.name: i for i, m in enumerate(MATERIALS)}
REFLECTIVITY = np.array([m.reflectivity for m in MATERIALS], dtype=np.float32)
RANGE_SIGMA_M = np.array([m.range_sigma_m for m in MATERIALS], dtype=np.float32)
DROPOUT = np.array([m.dropout for m in MATERIALS], dtype=np.float32)
GLASS = MATERIAL_ID["glass"]

# Value-noise lattice shared by all scenes (per-scene variety comes from a per-scene coordinate offset).
_LATTICE_N = 256
_LATTICE = np.random.default_rng(12345).random((_LATTICE_N, _LATTICE_N), dtype=np.float32)


_LATTICE_FLAT = _LATTICE.ravel()


def hash2(i: np.ndarray, j: np.ndarray) -> np.ndarray:
    """Deterministic pseudo-random value in [0, 1) per integer lattice cell (i, j): (N,) int -> (N,) float32."""
    i = np.asarray(i, dtype=np.int32)
    j = np.asarray(j, dtype=np.int32)
    return np.take(_LATTICE_FLAT, ((i & 255) << 8) | ((j * 7 + (i >> 8)) & 255))


def value_noise(u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Smooth 2-D value noise in [0, 1] at (u, v) (N,) with unit cell size (bilinear with smoothstep)."""
    fu, fv = np.floor(u), np.floor(v)
    i, j = fu.astype(np.int32), fv.astype(np.int32)
    su, sv = u - fu, v - fv
    su = su * su * (3.0 - 2.0 * su)
    sv = sv * sv * (3.0 - 2.0 * sv)
    a, b = hash2(i, j), hash2(i + 1, j)
    c, d = hash2(i, j + 1), hash2(i + 1, j + 1)
    return (a + (b - a) * su) * (1.0 - sv) + (c + (d - c) * su) * sv


def fbm(u: np.ndarray, v: np.ndarray, octaves: int = 3, footprint: np.ndarray | None = None,
        scale: float = 1.0) -> np.ndarray:
    """Fractal noise in about [0, 1]: ``octaves`` value-noise layers, each twice as fine and half as strong.

    u, v in metres; ``scale`` is the coarsest cell size in metres. Octaves finer than ``footprint`` (metres per pixel)
    fade to their mean 0.5.
    """
    total = np.zeros_like(u, dtype=np.float32)
    amp, cell, norm = 0.5, scale, 0.0
    for k in range(octaves):
        layer = value_noise(u / cell + 17.3 * k, v / cell - 5.1 * k)
        if footprint is not None:
            w = _detail_weight(footprint, cell)
            layer = 0.5 + (layer - 0.5) * w
        total += amp * layer
        norm += amp
        amp *= 0.5
        cell *= 0.5
    return total / norm


def _detail_weight(footprint: np.ndarray, feature_m: float) -> np.ndarray:
    """1 where a feature of ``feature_m`` metres spans >= 3 pixels, 0 where it spans <= 1 pixel."""
    return np.clip((feature_m / np.maximum(footprint, 1e-6) - 1.0) * 0.5, 0.0, 1.0).astype(np.float32)


def surface_coords(p: np.ndarray, n: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """World points p (N, 3) with normals n (N, 3) -> 2-D surface coordinates (u, v) in metres.

    Floors and roofs use (x, y); walls use (distance along the wall, height), so brick courses stay horizontal.
    """
    horizontal = np.abs(n[:, 2]) > 0.7
    h = np.sqrt(n[:, 0] ** 2 + n[:, 1] ** 2) + 1e-9
    along = (-n[:, 1] * p[:, 0] + n[:, 0] * p[:, 1]) / h
    u = np.where(horizontal, p[:, 0], along)
    v = np.where(horizontal, p[:, 1], p[:, 2])
    return u.astype(np.float32), v.astype(np.float32)


def _grid(u: np.ndarray, v: np.ndarray, cell_u: float, cell_v: float, stagger: bool = False
          ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Cell indices and fractional positions of (u, v) on a (cell_u x cell_v) grid; odd rows shifted if stagger."""
    row = np.floor(v / cell_v)
    shifted = u / cell_u + (0.5 * np.mod(row, 2.0) if stagger else 0.0)
    col = np.floor(shifted)
    return col.astype(np.int32), row.astype(np.int32), shifted - col, v / cell_v - row


def albedo(material: np.ndarray, color: np.ndarray, p: np.ndarray, n: np.ndarray, footprint: np.ndarray,
           offset: np.ndarray) -> np.ndarray:
    """Linear RGB albedo (N, 3) float32 of hits.

    material: (N,) material ids; color: (N, 3) base colour of the hit triangles; p: (N, 3) world hit points;
    n: (N, 3) unit normals; footprint: (N,) metres per pixel at the hit; offset: (2,) per-scene texture shift.
    """
    out = color.astype(np.float32).copy()
    u, v = surface_coords(p, n)
    u = u + np.float32(offset[0])
    v = v + np.float32(offset[1])
    for mid in np.unique(material):
        idx = np.nonzero(material == mid)[0]
        fn = _TEXTURES.get(MATERIALS[int(mid)].name)
        if fn is not None:
            out[idx] = fn(out[idx], u[idx], v[idx], footprint[idx])
    return np.clip(out, 0.0, 1.0)


# ------------------------------------------------------------------------------------------------------- textures
def _tex_asphalt(c, u, v, fp):
    coarse = fbm(u, v, 2, fp, scale=4.0)
    fine = fbm(u, v, 3, fp, scale=0.25)
    patch = np.clip((fbm(u + 91.0, v, 2, fp, scale=7.0) - 0.62) * 6.0, 0.0, 1.0) * 0.35  # repaired patches
    k = (0.75 + 0.5 * coarse) * (0.8 + 0.4 * fine) * (1.0 - patch)
    return c * k[:, None]


def _tex_lane_paint(c, u, v, fp):
    wear = fbm(u, v, 3, fp, scale=0.6)
    return c * (0.65 + 0.45 * wear)[:, None]


def _tiles(c, u, v, fp, size, joint, joint_dark):
    col, row, fu, fv = _grid(u, v, size, size)
    tile = 0.88 + 0.24 * hash2(col, row)
    fu_d = np.minimum(fu, 1.0 - fu) * size
    fv_d = np.minimum(fv, 1.0 - fv) * size
    is_joint = (np.minimum(fu_d, fv_d) < joint).astype(np.float32)
    w = _detail_weight(fp, size)
    mean_joint = min(1.0, 4.0 * joint / size)
    detail = tile * (1.0 - joint_dark * is_joint)
    k = w * detail + (1.0 - w) * (1.0 - joint_dark * mean_joint)
    grain = 0.85 + 0.3 * fbm(u, v, 2, fp, scale=0.2)
    return c * (k * grain)[:, None]


def _tex_concrete(c, u, v, fp):
    return _tiles(c, u, v, fp, size=1.2, joint=0.01, joint_dark=0.35) * (0.8 + 0.4 * fbm(u, v, 2, fp, 3.0))[:, None]


def _tex_paving(c, u, v, fp):
    return _tiles(c, u, v, fp, size=0.4, joint=0.008, joint_dark=0.45)


def _tex_curb(c, u, v, fp):
    col, _, fu, _ = _grid(u, v, 1.0, 10.0)
    joint = (np.minimum(fu, 1.0 - fu) < 0.01).astype(np.float32) * _detail_weight(fp, 0.3)
    return c * ((0.9 + 0.2 * hash2(col, col + 3)) * (1.0 - 0.4 * joint))[:, None]


def _tex_grass(c, u, v, fp):
    dry = fbm(u, v, 2, fp, scale=5.0)
    fine = fbm(u, v, 3, fp, scale=0.3)
    tint = np.stack([1.0 + 0.9 * dry, 1.0 + 0.3 * dry, 1.0 - 0.2 * dry], axis=1)
    return c * tint * (0.6 + 0.8 * fine)[:, None]


def _tex_dirt(c, u, v, fp):
    return c * (0.7 + 0.6 * fbm(u, v, 4, fp, scale=2.0))[:, None]


def _tex_brick(c, u, v, fp):
    col, row, fu, fv = _grid(u, v, 0.24, 0.075, stagger=True)
    brick = 0.78 + 0.44 * hash2(col, row)
    mortar = ((fu < 0.05) | (fv < 0.14)).astype(np.float32)
    w = _detail_weight(fp, 0.075)
    mortar_rgb = np.array([0.55, 0.53, 0.50], dtype=np.float32)
    detail = (brick * (1.0 - mortar))[:, None] * c + mortar[:, None] * mortar_rgb
    mean = 0.82 * c + 0.18 * mortar_rgb
    grime = (0.85 + 0.3 * fbm(u, v, 2, fp, scale=3.0))[:, None]
    return (w[:, None] * detail + (1.0 - w[:, None]) * mean) * grime


def _tex_plaster(c, u, v, fp):
    stain = fbm(u, v, 3, fp, scale=2.5)
    grain = fbm(u, v, 2, fp, scale=0.15)
    streak = fbm(u * 6.0, v * 0.3, 2, fp, scale=3.0)  # vertical rain streaks
    return c * ((0.82 + 0.3 * stain) * (0.93 + 0.14 * grain) * (0.9 + 0.15 * streak))[:, None]


def _tex_roof(c, u, v, fp):
    return c * (0.7 + 0.6 * fbm(u, v, 3, fp, scale=1.5))[:, None]


def _tex_wood(c, u, v, fp):
    col, _, fu, _ = _grid(u, v, 0.12, 100.0)
    plank = 0.8 + 0.4 * hash2(col, col * 3 + 1)
    gap = (np.minimum(fu, 1.0 - fu) < 0.06).astype(np.float32) * _detail_weight(fp, 0.12)
    grain = 0.9 + 0.2 * fbm(u * 8.0, v * 0.5, 2, fp, scale=1.0)
    return c * (plank * grain * (1.0 - 0.5 * gap))[:, None]


def _tex_car_paint(c, u, v, fp):
    return c * (0.95 + 0.1 * fbm(u, v, 2, fp, scale=1.0))[:, None]


def _tex_foliage(c, u, v, fp):
    clumps = fbm(u, v, 4, fp, scale=0.8)
    hue = fbm(u + 40.0, v, 2, fp, scale=3.0)
    tint = np.stack([0.8 + 0.5 * hue, 1.0 + 0.1 * hue, 0.9 - 0.2 * hue], axis=1)
    return c * tint * (0.35 + 1.1 * clumps)[:, None]


def _tex_bark(c, u, v, fp):
    return c * (0.6 + 0.8 * fbm(u * 6.0, v * 0.7, 3, fp, scale=0.5))[:, None]


def _tex_metal(c, u, v, fp):
    return c * (0.9 + 0.2 * fbm(u, v, 2, fp, scale=0.8))[:, None]


_TEXTURES = {
    "asphalt": _tex_asphalt, "lane_paint": _tex_lane_paint, "concrete": _tex_concrete, "paving": _tex_paving,
    "curb": _tex_curb, "grass": _tex_grass, "dirt": _tex_dirt, "brick": _tex_brick, "plaster": _tex_plaster,
    "roof": _tex_roof, "wood": _tex_wood, "car_paint": _tex_car_paint, "foliage": _tex_foliage, "bark": _tex_bark,
    "metal": _tex_metal,
}
