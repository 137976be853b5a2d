"""Ray-cast camera: one ray per pixel through an ideal pinhole, procedural albedo, sun + sky shading with cast
shadows, sky with clouds, haze, lens blur and vignetting, auto exposure, sensor noise, sRGB output.

Pixel (u, v) looks along K^-1 (u, v, 1) in the camera frame (OpenCV: x right, y down, z forward; (0, 0) is the
centre of the top-left pixel), the same model ``PinholeCamera.project`` inverts, so LiDAR points projected with the
rig's T_cam_lidar land on the pixels that saw them.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import cv2
import numpy as np

from calib_app.geometry.camera import PinholeCamera
from calib_app.synth.materials import GLASS, MATERIAL_ID, albedo, fbm
from calib_app.synth.scene import Lighting
from calib_app.synth.tracer import Tracer, rotate

_CAR_PAINT = MATERIAL_ID["car_paint"]
HAZE_M = 900.0  # distance over which 63 % of the light is replaced by horizon colour


@dataclass(frozen=True, eq=False)
class CameraImage:
    """image: (H, W, 3) uint8 RGB; depth: (H, W) float32 camera-frame z in metres (inf where the sky is)."""

    image: np.ndarray
    depth: np.ndarray


@dataclass(frozen=True, eq=False)
class _PixelGrid:
    """Per-camera constants. d_cam: (H*W, 3) float32 ray directions with z = 1, row-major like the image;
    length: (H*W,) float32 |d_cam|; vignette: (H, W, 1) float32 gain."""

    d_cam: np.ndarray
    length: np.ndarray
    vignette: np.ndarray


@functools.lru_cache(maxsize=4)
def _pixel_grid(width: int, height: int, K_bytes: bytes) -> _PixelGrid:
    K = np.frombuffer(K_bytes, dtype=np.float64).reshape(3, 3)
    u, v = np.meshgrid(np.arange(width, dtype=np.float64), np.arange(height, dtype=np.float64))
    y = (v - K[1, 2]) / K[1, 1]
    x = (u - K[0, 2] - K[0, 1] * y) / K[0, 0]
    d = np.stack([x, y, np.ones_like(x)], axis=-1).reshape(-1, 3)  # (H, W, 3) -> (H * W, 3)
    r2 = ((u - K[0, 2]) / (0.5 * width)) ** 2 + ((v - K[1, 2]) / (0.5 * width)) ** 2
    vignette = (1.0 - 0.18 * r2).astype(np.float32)[..., None]  # (H, W, 1)
    return _PixelGrid(d.astype(np.float32), np.sqrt((d ** 2).sum(axis=1)).astype(np.float32), vignette)


def _dot(v: np.ndarray, w: np.ndarray) -> np.ndarray:
    """Row-wise v (N, 3) . w (3,), written out (no BLAS: bit-identical regardless of threading)."""
    return v[:, 0] * w[0] + v[:, 1] * w[1] + v[:, 2] * w[2]


def sky_radiance(d: np.ndarray, light: Lighting, texture_offset: np.ndarray) -> np.ndarray:
    """Linear RGB radiance (N, 3) of the sky seen along unit directions d (N, 3): gradient, sun glow, clouds."""
    up = np.clip(d[:, 2], 0.0, 1.0)
    w = np.sqrt(up)[:, None]
    sky = (1.0 - w) * light.sky_horizon + w * light.sky_zenith
    cos_sun = np.clip(_dot(d, light.sun_dir), 0.0, 1.0)[:, None]
    sky = sky + light.sun * (0.25 * cos_sun ** 8 + 4.0 * cos_sun ** 2000)
    if light.cloudiness > 0.05:
        k = 1500.0 / np.maximum(d[:, 2], 0.02)  # where the ray meets a cloud deck 1.5 km up
        cu = (d[:, 0] * k + texture_offset[0] * 10.0).astype(np.float32)
        cv = (d[:, 1] * k + texture_offset[1] * 10.0).astype(np.float32)
        density = fbm(cu, cv, octaves=4, scale=900.0)
        cover = np.clip((density - (1.0 - light.cloudiness) * 0.75) * 3.0, 0.0, 1.0)
        cover *= np.clip(d[:, 2] * 8.0, 0.0, 1.0)  # thin out toward the horizon
        cloud_rgb = light.sky_horizon * 1.1 + 0.15 * light.sun
        sky = sky * (1.0 - cover[:, None]) + cloud_rgb * cover[:, None]
    return sky.astype(np.float32)


def render_image(tracer: Tracer, T_world_cam: np.ndarray, camera: PinholeCamera, light: Lighting,
                 texture_offset: np.ndarray, rng: np.random.Generator, shadows: bool = True) -> CameraImage:
    """Render the camera at pose T_world_cam (4, 4). Deterministic given rng's state."""
    T_world_cam = np.asarray(T_world_cam, dtype=np.float64)
    if T_world_cam.shape != (4, 4):
        raise ValueError(f"T_world_cam must be (4, 4), got {T_world_cam.shape}")
    if camera.is_distorted:
        raise ValueError("render_image renders an ideal pinhole; got a distorted camera")
    H, W = camera.height, camera.width
    grid = _pixel_grid(W, H, np.ascontiguousarray(camera.K, dtype=np.float64).tobytes())
    R, o = T_world_cam[:3, :3].astype(np.float32), T_world_cam[:3, 3]
    d_world = rotate(R, grid.d_cam)  # (HW, 3) float32, |d_world| = grid.length >= 1
    hits = tracer.cast(np.broadcast_to(o, d_world.shape), d_world, smooth=True)
    depth = hits.t  # z in the camera frame, since d_cam has z = 1
    radiance = np.empty((H * W, 3), dtype=np.float32)
    sky = ~hits.hit
    if np.any(sky):
        radiance[sky] = sky_radiance(d_world[sky] / grid.length[sky, None], light, texture_offset)
    idx = np.nonzero(hits.hit)[0]
    if idx.size:
        radiance[idx] = _shade(tracer, hits, idx, o, d_world[idx], grid.length[idx], camera, light, texture_offset,
                               shadows)
    img = radiance.reshape(H, W, 3)  # (HW, 3) -> (H, W, 3)
    img = cv2.GaussianBlur(img, (0, 0), sigmaX=0.55, borderType=cv2.BORDER_REFLECT)  # lens blur
    img *= grid.vignette
    return CameraImage(_expose(img, rng), depth.reshape(H, W))


def _shade(tracer: Tracer, hits, idx, o, d, length, camera, light: Lighting, texture_offset,
           shadows: bool) -> np.ndarray:
    """Radiance (n, 3) of the hit pixels idx (n,); d: (n, 3) their world ray directions (z_cam = 1), length: (n,)."""
    t = hits.t[idx]
    p = o.astype(np.float32) + d * t[:, None]  # (n, 3) world hit points
    n = hits.normal[idx]
    mat = hits.material[idx]
    dist = t * length
    d_unit = d / length[:, None]
    cos_view = np.abs(n[:, 0] * d_unit[:, 0] + n[:, 1] * d_unit[:, 1] + n[:, 2] * d_unit[:, 2])
    footprint = dist / np.float32(camera.fx) / np.maximum(cos_view, np.float32(0.25))
    alb = albedo(mat, hits.color[idx], p, n, footprint, texture_offset)
    sun_dir = light.sun_dir.astype(np.float32)
    n_dot_s = _dot(n, sun_dir)
    lit = n_dot_s > 0
    vis = lit.astype(np.float32)
    if shadows and np.any(lit):
        li = np.nonzero(lit)[0]
        origin = p[li] + n[li] * np.float32(0.02) + sun_dir * np.float32(0.01)
        occ = tracer.occluded(origin, np.broadcast_to(sun_dir, (li.size, 3)))
        vis[li] = np.where(occ, 0.0, 1.0)
    up = n[:, 2:3]
    sun = (np.clip(n_dot_s, 0.0, 1.0) * vis)[:, None] * light.sun.astype(np.float32)
    bounce = (0.0375 * light.sun).astype(np.float32)  # light bounced off the ground onto down-facing surfaces
    ambient = light.ambient.astype(np.float32) * (0.55 + 0.45 * up) + bounce * (0.5 - 0.5 * up)
    rad = alb * (sun + ambient)
    shiny = (mat == GLASS) | (mat == _CAR_PAINT)
    if np.any(shiny):  # a mirror term for glass and clear-coat: the sky reflected about the normal (Schlick)
        si = np.nonzero(shiny)[0]
        dv = d_unit[si]
        nn = n[si]
        refl = dv - 2.0 * (dv * nn).sum(axis=1, keepdims=True) * nn
        f0 = np.where(mat[si] == GLASS, np.float32(0.08), np.float32(0.03))
        fres = f0 + (1.0 - f0) * (1.0 - cos_view[si]) ** 5
        refl[:, 2] = np.abs(refl[:, 2])  # reflected rays that dive into the ground see the horizon-ish sky
        rad[si] += (fres[:, None] * sky_radiance(refl, light, texture_offset) * (0.6 + 0.4 * vis[si, None]))
    haze = np.exp(-dist / np.float32(HAZE_M))[:, None]
    return rad * haze + light.sky_horizon.astype(np.float32) * (1.0 - haze)


_LUT_MAX = 16.0  # exposed linear values above this are white anyway


@functools.lru_cache(maxsize=1)
def _tone_lut() -> np.ndarray:
    """uint8 sRGB code for exposed linear value x, indexed by round(sqrt(x / _LUT_MAX) * 65535)."""
    x = (np.arange(65536, dtype=np.float64) / 65535.0) ** 2 * _LUT_MAX
    y = np.clip(x * (1.0 + x / 9.0) / (1.0 + x), 0.0, 1.0)  # Reinhard with white point 3
    srgb = np.where(y <= 0.0031308, 12.92 * y, 1.055 * np.power(y, 1.0 / 2.4) - 0.055)
    return np.clip(np.rint(srgb * 255.0), 0, 255).astype(np.uint8)


def _expose(img: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Auto exposure on the log-mean luminance, shot + read noise, a soft shoulder and sRGB encoding -> uint8."""
    lum = 0.2126 * img[..., 0] + 0.7152 * img[..., 1] + 0.0722 * img[..., 2]
    key = float(np.exp(np.log(lum[::4, ::4] + 1e-4).mean()))
    x = img * np.float32(0.22 / max(key, 1e-4))
    noise = rng.standard_normal(img.shape, dtype=np.float32)
    x = x + noise * np.sqrt(np.float32(2e-5) + np.float32(1.5e-3) * np.maximum(x, 0.0))
    i = np.rint(np.sqrt(np.clip(x, 0.0, _LUT_MAX) * np.float32(1.0 / _LUT_MAX)) * np.float32(65535.0))
    return _tone_lut()[i.astype(np.int32)]
