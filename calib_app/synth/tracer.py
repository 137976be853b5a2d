"""Ray casting against a scene with open3d's RaycastingScene: static geometry built once, moving cars per frame.

Both sensors use this, so the camera and the LiDAR see exactly the same surfaces. Casts run on one thread
(``nthreads=1``): one worker process is one core, and results do not depend on the machine's thread count.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import open3d as o3d

from calib_app.synth.meshes import MeshData

_NTHREADS = 1


@dataclass(frozen=True, eq=False)
class Hits:
    """First hits of N rays. t: (N,) float32 distance in units of the ray direction's length (inf: no hit);
    hit: (N,) bool; material: (N,) uint8; color: (N, 3) float32; reflectivity: (N,) float32;
    normal: (N, 3) float32 unit geometric normal, oriented against the ray (faces the sensor)."""

    t: np.ndarray
    hit: np.ndarray
    material: np.ndarray
    color: np.ndarray
    reflectivity: np.ndarray
    normal: np.ndarray


def rotate(R: np.ndarray, v: np.ndarray) -> np.ndarray:
    """R (3, 3) @ v (N, 3) written out per component: bit-identical whatever BLAS threading is in effect."""
    return np.stack([R[i, 0] * v[:, 0] + R[i, 1] * v[:, 1] + R[i, 2] * v[:, 2] for i in range(3)], axis=1)


def _o3d_scene(mesh: MeshData) -> o3d.t.geometry.RaycastingScene | None:
    if mesh.n_faces == 0:
        return None
    scene = o3d.t.geometry.RaycastingScene(nthreads=_NTHREADS)
    scene.add_triangles(o3d.core.Tensor(np.ascontiguousarray(mesh.vertices, dtype=np.float32)),
                        o3d.core.Tensor(np.ascontiguousarray(mesh.faces, dtype=np.uint32)))
    return scene


class Tracer:
    """Casts rays into static + dynamic geometry. Build once per sequence; call ``with_dynamic`` per frame."""

    def __init__(self, static: MeshData, dynamic: MeshData | None = None,
                 _static_scene: o3d.t.geometry.RaycastingScene | None = None) -> None:
        self.static = static
        self._static_scene = _static_scene if _static_scene is not None else _o3d_scene(static)
        self._static_smooth = np.abs(static.vertex_normals[static.faces[:, 0]]).sum(axis=1) > 0  # (F,) bool
        self.dynamic = dynamic
        self._dynamic_scene = None if dynamic is None else _o3d_scene(dynamic)

    def with_dynamic(self, dynamic: MeshData) -> "Tracer":
        """A tracer over the same static scene (not rebuilt) plus ``dynamic`` (the moving cars at one instant)."""
        return Tracer(self.static, dynamic, _static_scene=self._static_scene)

    @staticmethod
    def _rays(origins: np.ndarray, dirs: np.ndarray) -> o3d.core.Tensor:
        rays = np.empty((dirs.shape[0], 6), dtype=np.float32)  # (N, 6) ox oy oz dx dy dz
        rays[:, :3] = origins
        rays[:, 3:] = dirs
        return o3d.core.Tensor(rays)

    def cast(self, origins: np.ndarray, dirs: np.ndarray, smooth: bool = False) -> Hits:
        """origins: (N, 3) or (3,); dirs: (N, 3) (need not be unit). Returns the first hits.

        smooth: interpolate vertex normals on smooth-shaded triangles (camera shading); False gives the geometric
        normals (what a LiDAR's incidence angle depends on).
        """
        if dirs.ndim != 2 or dirs.shape[1] != 3:
            raise ValueError(f"dirs must be (N, 3), got {dirs.shape}")
        rays = self._rays(origins, dirs)
        out = self._static_scene.cast_rays(rays, nthreads=_NTHREADS)
        t = out["t_hit"].numpy()
        prim = out["primitive_ids"].numpy().astype(np.int64)
        normal = out["primitive_normals"].numpy()
        src = self.static
        hit = np.isfinite(t)
        prim = np.where(hit, prim, 0)
        material, color, refl = src.material[prim], src.color[prim], src.reflectivity[prim]
        if smooth:
            normal = _smooth_normals(src, self._static_smooth, prim, hit, out["primitive_uvs"].numpy(), normal)
        if self._dynamic_scene is not None:
            d = self._dynamic_scene.cast_rays(rays, nthreads=_NTHREADS)
            td = d["t_hit"].numpy()
            closer = td < t
            if np.any(closer):
                idx = np.nonzero(closer)[0]
                pd = d["primitive_ids"].numpy()[idx].astype(np.int64)
                t = t.copy()
                t[idx] = td[idx]
                normal = normal.copy()
                normal[idx] = d["primitive_normals"].numpy()[idx]
                material[idx] = self.dynamic.material[pd]
                color[idx] = self.dynamic.color[pd]
                refl[idx] = self.dynamic.reflectivity[pd]
                hit = np.isfinite(t)
        # face the sensor: triangles are two-sided, their stored winding is arbitrary
        facing = (normal[:, 0] * dirs[:, 0] + normal[:, 1] * dirs[:, 1] + normal[:, 2] * dirs[:, 2]) > 0
        normal = np.where(facing[:, None], -normal, normal).astype(np.float32)
        return Hits(t.astype(np.float32), hit, material, color, refl, normal)

    def occluded(self, origins: np.ndarray, dirs: np.ndarray, t_far: float = np.inf) -> np.ndarray:
        """(N,) bool: does anything lie along origin + t * dir for 0 < t < t_far (shadow rays)?"""
        rays = self._rays(origins, dirs)
        occ = self._static_scene.test_occlusions(rays, tnear=0.0, tfar=float(t_far), nthreads=_NTHREADS).numpy()
        if self._dynamic_scene is not None:
            occ = occ | self._dynamic_scene.test_occlusions(rays, tnear=0.0, tfar=float(t_far),
                                                            nthreads=_NTHREADS).numpy()
        return occ.astype(bool)


def _smooth_normals(mesh: MeshData, smooth_face: np.ndarray, prim: np.ndarray, hit: np.ndarray, uvs: np.ndarray,
                    normal: np.ndarray) -> np.ndarray:
    """Replace the geometric normal by the barycentric blend of vertex normals where the hit face is smooth.

    smooth_face: (F,) bool; prim: (N,) face ids; uvs: (N, 2) barycentrics (u weights vertex 1, v vertex 2, as
    embree); normal: (N, 3).
    """
    smooth = hit & smooth_face[prim]
    if not np.any(smooth):
        return normal
    idx = np.nonzero(smooth)[0]
    fi = mesh.faces[prim[idx]]  # (n, 3) vertex ids
    u, v = uvs[idx, 0:1], uvs[idx, 1:2]
    vn = mesh.vertex_normals
    n = (1.0 - u - v) * vn[fi[:, 0]] + u * vn[fi[:, 1]] + v * vn[fi[:, 2]]
    n /= np.linalg.norm(n, axis=1, keepdims=True) + 1e-12
    normal = normal.copy()
    normal[idx] = n
    return normal
