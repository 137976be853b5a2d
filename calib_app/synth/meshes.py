"""Triangle meshes of the synthetic world's objects, each triangle tagged with a material, a colour and a reflectivity.

``MeshBuilder`` collects parts (trimesh primitives moved into place) into flat arrays that the ray casters consume.
The object builders (``add_box``, ``add_car``, ``add_tree``, ...) take a numpy Generator for their random details, so
a scene is a pure function of its seed.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np
import trimesh

from calib_app.synth.materials import MATERIAL_ID, REFLECTIVITY

M = MATERIAL_ID


@dataclass(frozen=True, eq=False)
class MeshData:
    """A triangle soup with per-face attributes.

    vertices: (V, 3) float64; faces: (F, 3) int32; material: (F,) uint8 ids into MATERIALS;
    color: (F, 3) float32 linear RGB base albedo; reflectivity: (F,) float32 LiDAR reflectivity.
    """

    vertices: np.ndarray
    faces: np.ndarray
    material: np.ndarray
    color: np.ndarray
    reflectivity: np.ndarray
    vertex_normals: np.ndarray  # (V, 3) float32 for smooth-shaded parts (tree crowns), zero elsewhere

    @property
    def n_faces(self) -> int:
        return int(self.faces.shape[0])

    def transformed(self, T_world_local: np.ndarray) -> "MeshData":
        """The same mesh with vertices mapped by T_world_local (4, 4)."""
        R = T_world_local[:3, :3]
        v = self.vertices @ R.T + T_world_local[:3, 3]
        return MeshData(v, self.faces, self.material, self.color, self.reflectivity,
                        (self.vertex_normals @ R.T).astype(np.float32))

    def to_trimesh(self) -> trimesh.Trimesh:
        """A trimesh view (face colours = base albedo) for inspection or export."""
        colors = np.concatenate([np.clip(self.color, 0, 1) ** (1 / 2.2) * 255, np.full((self.n_faces, 1), 255)], 1)
        return trimesh.Trimesh(self.vertices, self.faces, face_colors=colors.astype(np.uint8), process=False)


def concatenate(parts: list[MeshData]) -> MeshData:
    """One MeshData from many (face indices shifted)."""
    if not parts:
        return MeshData(np.zeros((0, 3)), np.zeros((0, 3), np.int32), np.zeros(0, np.uint8),
                        np.zeros((0, 3), np.float32), np.zeros(0, np.float32), np.zeros((0, 3), np.float32))
    offsets = np.cumsum([0] + [p.vertices.shape[0] for p in parts[:-1]])
    return MeshData(
        np.concatenate([p.vertices for p in parts]),
        np.concatenate([p.faces + o for p, o in zip(parts, offsets)]).astype(np.int32),
        np.concatenate([p.material for p in parts]),
        np.concatenate([p.color for p in parts]),
        np.concatenate([p.reflectivity for p in parts]),
        np.concatenate([p.vertex_normals for p in parts]),
    )


# ------------------------------------------------------------------------------------------- primitive templates
@functools.lru_cache(maxsize=None)
def _unit_box() -> tuple[np.ndarray, np.ndarray]:
    m = trimesh.creation.box(extents=(1.0, 1.0, 1.0))
    return np.asarray(m.vertices), np.asarray(m.faces)


@functools.lru_cache(maxsize=None)
def _unit_cylinder(sections: int) -> tuple[np.ndarray, np.ndarray]:
    """Radius 1, z from 0 to 1."""
    m = trimesh.creation.cylinder(radius=1.0, height=1.0, sections=sections)
    v = np.asarray(m.vertices).copy()
    v[:, 2] += 0.5
    return v, np.asarray(m.faces)


@functools.lru_cache(maxsize=None)
def _unit_sphere(subdivisions: int) -> tuple[np.ndarray, np.ndarray]:
    m = trimesh.creation.icosphere(subdivisions=subdivisions, radius=1.0)
    return np.asarray(m.vertices), np.asarray(m.faces)


def _yaw(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def _face_normals(v: np.ndarray, f: np.ndarray) -> np.ndarray:
    n = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])
    return n / (np.linalg.norm(n, axis=1, keepdims=True) + 1e-12)


class MeshBuilder:
    """Accumulates mesh parts; ``build()`` returns one MeshData."""

    def __init__(self) -> None:
        self._parts: list[MeshData] = []

    def add(self, vertices: np.ndarray, faces: np.ndarray, material: int | np.ndarray,
            color: np.ndarray | tuple, reflectivity: float | np.ndarray | None = None, smooth: bool = False) -> None:
        """Add triangles; material/colour/reflectivity are per part or per face (F,) / (F, 3).

        smooth: shade with interpolated vertex normals (for organic shapes) instead of flat faces.
        """
        nf = faces.shape[0]
        vertices = np.asarray(vertices, dtype=np.float64)
        faces = np.asarray(faces, dtype=np.int32)
        vn = np.zeros(vertices.shape, dtype=np.float32)
        if smooth:
            fn = np.cross(vertices[faces[:, 1]] - vertices[faces[:, 0]], vertices[faces[:, 2]] - vertices[faces[:, 0]])
            acc = np.zeros(vertices.shape)
            for k in range(3):  # area-weighted average of the adjacent faces' normals
                np.add.at(acc, faces[:, k], fn)
            vn = (acc / (np.linalg.norm(acc, axis=1, keepdims=True) + 1e-12)).astype(np.float32)
        mat = np.broadcast_to(np.asarray(material, dtype=np.uint8), (nf,)).copy()
        col = np.broadcast_to(np.asarray(color, dtype=np.float32), (nf, 3)).copy()
        refl = REFLECTIVITY[mat] if reflectivity is None else np.broadcast_to(
            np.asarray(reflectivity, dtype=np.float32), (nf,)).copy()
        self._parts.append(MeshData(vertices, faces, mat, col, refl.astype(np.float32), vn))

    def add_mesh(self, mesh: MeshData) -> None:
        self._parts.append(mesh)

    def build(self) -> MeshData:
        return concatenate(self._parts)

    # ------------------------------------------------------------------------------------------------ primitives
    def box(self, center, size, material: int, color, yaw: float = 0.0, reflectivity=None,
            face_material=None) -> None:
        """Axis-aligned (then yawed about z) box: center (3,), size (3,) metres.

        face_material: optional callable(normals (12, 3)) -> (12,) material ids, e.g. glass on the sides only.
        """
        v, f = _unit_box()
        v = (v * np.asarray(size, dtype=np.float64)) @ _yaw(yaw).T + np.asarray(center, dtype=np.float64)
        mat = material if face_material is None else face_material(_face_normals(v, f))
        self.add(v, f, mat, color, reflectivity)

    def quad(self, center, size_xy, material: int, color, yaw: float = 0.0, reflectivity=None) -> None:
        """Horizontal rectangle facing up (lane marks, parking lines): center (3,), size (2,)."""
        hx, hy = size_xy[0] / 2.0, size_xy[1] / 2.0
        v = np.array([[-hx, -hy, 0.0], [hx, -hy, 0.0], [hx, hy, 0.0], [-hx, hy, 0.0]])
        v = v @ _yaw(yaw).T + np.asarray(center, dtype=np.float64)
        self.add(v, np.array([[0, 1, 2], [0, 2, 3]]), material, color, reflectivity)

    def wall_quad(self, center, width: float, height: float, normal_yaw: float, material: int, color,
                  reflectivity=None) -> None:
        """Vertical rectangle whose normal points along yaw ``normal_yaw`` (windows, doors)."""
        t = np.array([-np.sin(normal_yaw), np.cos(normal_yaw), 0.0]) * width / 2.0
        up = np.array([0.0, 0.0, height / 2.0])
        c = np.asarray(center, dtype=np.float64)
        v = np.stack([c - t - up, c + t - up, c + t + up, c - t + up])
        self.add(v, np.array([[0, 1, 2], [0, 2, 3]]), material, color, reflectivity)

    def cylinder(self, base, radius: float, height: float, material: int, color, sections: int = 10,
                 axis: str = "z", yaw: float = 0.0, reflectivity=None) -> None:
        """Cylinder standing on ``base`` (3,) along z, or lying along the local x or y axis (then yawed)."""
        v, f = _unit_cylinder(sections)
        v = v * np.array([radius, radius, height])
        if axis == "y":  # lying: z -> y, centred on base
            v = v[:, [0, 2, 1]] - np.array([0.0, height / 2.0, 0.0])
        elif axis == "x":
            v = v[:, [2, 1, 0]] - np.array([height / 2.0, 0.0, 0.0])
        v = v @ _yaw(yaw).T + np.asarray(base, dtype=np.float64)
        self.add(v, f, material, color, reflectivity)

    def blob(self, center, radii, rng: np.random.Generator, material: int, color, subdivisions: int = 2,
             bumpiness: float = 0.22, reflectivity=None) -> None:
        """A lumpy ellipsoid (tree crowns, bushes): radii (3,), vertices pushed in/out by smooth random bumps."""
        v, f = _unit_sphere(subdivisions)
        # smooth bumps: a few random low-order harmonics of the direction
        k = rng.normal(size=(4, 3)) * 2.5
        ph = rng.uniform(0, 2 * np.pi, size=4)
        bump = np.sin(v @ k.T + ph).mean(axis=1)  # (V,)
        r = 1.0 + bumpiness * bump + rng.normal(scale=bumpiness * 0.25, size=v.shape[0])
        v = v * r[:, None] * np.asarray(radii, dtype=np.float64) + np.asarray(center, dtype=np.float64)
        self.add(v, f, material, color, reflectivity, smooth=True)

    def frustum(self, bottom: tuple[float, float, float, float, float], top: tuple[float, float, float, float, float],
                material: int, color, face_material=None, reflectivity=None) -> None:
        """A box whose bottom and top rectangles differ (a car cabin): each is (x0, x1, y0, y1, z)."""
        v, f = _unit_box()
        v = v.copy()
        out = np.empty_like(v)
        for k, (sx, sy, sz) in enumerate(v):
            x0, x1, y0, y1, z = bottom if sz < 0 else top
            out[k] = (x0 if sx < 0 else x1, y0 if sy < 0 else y1, z)
        mat = material if face_material is None else face_material(_face_normals(out, f))
        self.add(out, f, mat, color, reflectivity)


# ---------------------------------------------------------------------------------------------------- colours
def srgb(hex_or_rgb) -> np.ndarray:
    """sRGB colour (0..255 triple) -> linear RGB albedo (3,) float32."""
    c = np.asarray(hex_or_rgb, dtype=np.float64) / 255.0
    return np.where(c <= 0.04045, c / 12.92, ((c + 0.055) / 1.055) ** 2.4).astype(np.float32)


CAR_PAINTS = [srgb(c) for c in ((200, 200, 204), (30, 30, 32), (120, 122, 128), (235, 235, 235), (150, 20, 25),
                                  (20, 45, 110), (60, 70, 60), (170, 150, 120), (90, 15, 20), (40, 90, 140),
                                  (190, 160, 30), (80, 80, 90))]
BRICKS = [srgb(c) for c in ((150, 70, 50), (170, 95, 70), (120, 55, 45), (190, 150, 110), (110, 80, 70))]
PLASTERS = [srgb(c) for c in ((225, 218, 200), (240, 235, 225), (200, 190, 170), (215, 200, 160), (180, 185, 190),
                                (230, 210, 190), (170, 160, 150), (205, 215, 205))]
SIGN_COLORS = [srgb(c) for c in ((200, 20, 20), (20, 60, 170), (240, 240, 240), (240, 200, 20), (20, 120, 60))]


def pick(rng: np.random.Generator, options: list) -> np.ndarray:
    return options[int(rng.integers(len(options)))]


def jitter_color(rng: np.random.Generator, c: np.ndarray, amount: float = 0.08) -> np.ndarray:
    return np.clip(c * (1.0 + rng.uniform(-amount, amount, size=3)), 0.0, 1.0).astype(np.float32)


# -------------------------------------------------------------------------------------------------- objects
def car_mesh(rng: np.random.Generator) -> MeshData:
    """A boxy car, van or SUV in its local frame: x forward, y left, z up, origin under the centre at road level."""
    b = MeshBuilder()
    kind = rng.choice(["sedan", "hatch", "suv", "van"], p=[0.4, 0.25, 0.2, 0.15])
    L = {"sedan": 4.5, "hatch": 4.0, "suv": 4.7, "van": 5.0}[kind] + rng.uniform(-0.25, 0.25)
    W = {"sedan": 1.8, "hatch": 1.72, "suv": 1.9, "van": 1.95}[kind] + rng.uniform(-0.05, 0.05)
    clear = 0.18 if kind != "suv" else 0.25
    body_top = {"sedan": 0.95, "hatch": 0.95, "suv": 1.1, "van": 1.15}[kind] + rng.uniform(-0.05, 0.05)
    roof = {"sedan": 1.45, "hatch": 1.5, "suv": 1.75, "van": 2.05}[kind] + rng.uniform(-0.05, 0.05)
    paint = jitter_color(rng, pick(rng, CAR_PAINTS), 0.05)
    refl = float(REFLECTIVITY[M["car_paint"]] * (0.6 + 0.8 * np.clip(paint.mean() * 2.0, 0.0, 1.0)))
    b.box((0.0, 0.0, (clear + body_top) / 2.0), (L, W, body_top - clear), M["car_paint"], paint, reflectivity=refl)
    # bumpers and a dark sill
    for sx in (-1.0, 1.0):
        b.box((sx * (L / 2.0 + 0.04), 0.0, clear + 0.22), (0.1, W * 0.98, 0.22), M["plastic"], srgb((25, 25, 25)))
    # cabin: a frustum whose sloped sides are glass and whose top is painted roof
    if kind == "van":
        x0, x1, t0, t1 = -L / 2.0 + 0.1, L / 2.0 - 0.8, -L / 2.0 + 0.15, L / 2.0 - 1.3
    elif kind == "hatch":
        x0, x1, t0, t1 = -L / 2.0 + 0.2, L / 2.0 - 1.2, -L / 2.0 + 0.35, L / 2.0 - 1.9
    else:
        x0, x1, t0, t1 = -L / 2.0 + 0.6, L / 2.0 - 1.3, -L / 2.0 + 1.1, L / 2.0 - 2.0
    w0, w1 = W / 2.0 - 0.05, W / 2.0 - 0.18
    b.frustum((x0, x1, -w0, w0, body_top), (t0, t1, -w1, w1, roof), M["car_paint"], paint, reflectivity=refl,
              face_material=lambda n: np.where(np.abs(n[:, 2]) > 0.85, M["car_paint"], M["glass"]))
    # wheels
    r = rng.uniform(0.3, 0.36)
    wb = L / 2.0 - 0.75
    for sx in (-1.0, 1.0):
        for sy in (-1.0, 1.0):
            b.cylinder((sx * wb, sy * (W / 2.0 - 0.09), r), r, 0.22, M["rubber"], srgb((20, 20, 20)), sections=12,
                       axis="y")  # outer face 2 cm proud of the body side: no coplanar faces
    # lights: bright front, red rear
    for sy in (-1.0, 1.0):
        b.box((L / 2.0 + 0.005, sy * (W / 2.0 - 0.25), body_top - 0.15), (0.02, 0.3, 0.1), M["plastic"],
              srgb((230, 230, 220)), reflectivity=0.9)
        b.box((-L / 2.0 - 0.005, sy * (W / 2.0 - 0.2), body_top - 0.15), (0.02, 0.3, 0.12), M["plastic"],
              srgb((170, 20, 20)), reflectivity=0.9)
    # number plates are retro-reflective: the bright LiDAR spots on real cars
    for sx in (-1.0, 1.0):
        b.box((sx * (L / 2.0 + 0.1), 0.0, clear + 0.3), (0.01, 0.5, 0.11), M["sign"], srgb((235, 235, 235)))
    mesh = b.build()
    glass = mesh.material == M["glass"]  # the cabin's sloped faces: tinted glass, not paint
    mesh.color[glass] = jitter_color(rng, srgb((35, 40, 45)), 0.2)
    mesh.reflectivity[glass] = REFLECTIVITY[M["glass"]]
    return mesh


def add_tree(b: MeshBuilder, rng: np.random.Generator, x: float, y: float, z0: float = 0.0,
             scale: float = 1.0) -> None:
    """Trunk plus one to three blobby crowns."""
    h = rng.uniform(2.0, 4.5) * scale
    r_trunk = rng.uniform(0.1, 0.25) * scale
    bark = jitter_color(rng, srgb((85, 65, 50)), 0.15)
    b.cylinder((x, y, z0), r_trunk, h + 0.8 * scale, M["bark"], bark, sections=8)
    leaf = jitter_color(rng, srgb(pick(rng, [(60, 95, 40), (45, 80, 35), (80, 110, 45), (55, 85, 55)])), 0.15)
    n = int(rng.integers(1, 4))
    R = rng.uniform(1.6, 3.2) * scale
    for k in range(n):
        off = rng.normal(scale=0.6 * R, size=2) if k else np.zeros(2)
        rr = R * (rng.uniform(0.6, 0.85) if k else 1.0)
        b.blob((x + off[0], y + off[1], z0 + h + rr * rng.uniform(0.5, 0.9)),
               (rr, rr * rng.uniform(0.85, 1.1), rr * rng.uniform(0.8, 1.1)), rng, M["foliage"],
               jitter_color(rng, leaf, 0.1))


def add_bush(b: MeshBuilder, rng: np.random.Generator, x: float, y: float, z0: float = 0.0) -> None:
    r = rng.uniform(0.4, 1.1)
    leaf = jitter_color(rng, srgb((55, 85, 40)), 0.2)
    b.blob((x, y, z0 + r * 0.5), (r * rng.uniform(1.0, 1.8), r, r * 0.8), rng, M["foliage"], leaf, subdivisions=1,
           bumpiness=0.3)


def add_street_light(b: MeshBuilder, rng: np.random.Generator, x: float, y: float, z0: float, facing: float) -> None:
    """Pole with an arm reaching over the road (``facing``: yaw toward the road)."""
    h = rng.uniform(6.0, 8.5)
    grey = jitter_color(rng, srgb((120, 125, 130)), 0.1)
    b.cylinder((x, y, z0), 0.09, h, M["metal"], grey, sections=8)
    arm = rng.uniform(1.0, 2.2)
    d = np.array([np.cos(facing), np.sin(facing)])
    b.box((x + d[0] * arm / 2.0, y + d[1] * arm / 2.0, z0 + h - 0.05), (arm, 0.08, 0.08), M["metal"], grey, yaw=facing)
    b.box((x + d[0] * arm, y + d[1] * arm, z0 + h - 0.12), (0.6, 0.25, 0.14), M["metal"], srgb((60, 60, 65)),
          yaw=facing)


def add_sign(b: MeshBuilder, rng: np.random.Generator, x: float, y: float, z0: float, facing: float) -> None:
    """Pole with a round or rectangular plate whose front (yaw ``facing``) is retro-reflective."""
    grey = srgb((130, 130, 135))
    h = rng.uniform(2.0, 2.8)
    b.cylinder((x, y, z0), 0.035, h, M["metal"], grey, sections=6)
    color = pick(rng, SIGN_COLORS)
    front = np.array([np.cos(facing), np.sin(facing), 0.0])

    def faces(n):
        return np.where(n @ front > 0.7, M["sign"], M["metal"])

    s = rng.uniform(0.5, 0.8)
    c = (x + front[0] * 0.05, y + front[1] * 0.05, z0 + h - s / 2.0)
    if rng.random() < 0.5:
        b.box(c, (0.03, s, s * rng.uniform(0.7, 1.3)), M["sign"], color, yaw=facing, face_material=faces)
    else:  # round plate: a short lying cylinder
        v, f = _unit_cylinder(16)
        v = (v - np.array([0.0, 0.0, 0.5])) * np.array([s / 2.0, s / 2.0, 0.03])
        v = v[:, [2, 1, 0]]  # axis along local x
        v = v @ _yaw(facing).T + np.asarray(c)
        b.add(v, f, faces(_face_normals(v, f)), color)


def add_traffic_light(b: MeshBuilder, x: float, y: float, z0: float, facing: float) -> None:
    b.cylinder((x, y, z0), 0.08, 3.2, M["metal"], srgb((50, 50, 50)), sections=8)
    b.box((x, y, z0 + 3.6), (0.3, 0.35, 0.9), M["plastic"], srgb((25, 25, 25)), yaw=facing)
    d = np.array([np.cos(facing), np.sin(facing)])
    for k, col in enumerate(((200, 30, 20), (210, 160, 20), (30, 180, 60))):
        b.cylinder((x + d[0] * 0.16, y + d[1] * 0.16, z0 + 3.9 - 0.28 * k), 0.09, 0.03, M["plastic"], srgb(col),
                   sections=10, axis="x", yaw=facing, reflectivity=0.8)


def add_fence(b: MeshBuilder, rng: np.random.Generator, p0, p1, z0: float = 0.0) -> None:
    """Posts and rails (wood) or a post-and-panel metal fence along p0 -> p1 (2,)."""
    p0, p1 = np.asarray(p0, float), np.asarray(p1, float)
    length = float(np.linalg.norm(p1 - p0))
    if length < 0.5:
        return
    yaw = float(np.arctan2(*(p1 - p0)[::-1]))
    wood = rng.random() < 0.5
    h = rng.uniform(0.9, 1.8)
    mat = M["wood"] if wood else M["metal"]
    col = jitter_color(rng, srgb((120, 90, 60)) if wood else srgb((70, 80, 75)), 0.15)
    n = max(1, int(length / 2.2))
    for k in range(n + 1):
        q = p0 + (p1 - p0) * k / n
        b.box((q[0], q[1], z0 + h / 2.0), (0.08, 0.08, h), mat, col, yaw=yaw)
    mid = (p0 + p1) / 2.0
    if wood:
        for zz in (0.35 * h, 0.8 * h):
            b.box((mid[0], mid[1], z0 + zz), (length, 0.04, 0.12), mat, col, yaw=yaw)
    else:
        b.box((mid[0], mid[1], z0 + 0.1 + (h - 0.15) / 2.0), (length, 0.02, h - 0.15), mat, col, yaw=yaw,
              reflectivity=0.25)


def add_guardrail(b: MeshBuilder, x0: float, x1: float, y: float, z0: float = 0.0) -> None:
    """Road guard rail along x at lateral position y: posts every 2 m and a W-beam."""
    grey = srgb((165, 168, 170))
    for x in np.arange(x0, x1, 2.0):
        b.box((x, y, z0 + 0.35), (0.1, 0.1, 0.7), M["metal"], grey)
    b.box(((x0 + x1) / 2.0, y, z0 + 0.6), (x1 - x0, 0.06, 0.32), M["metal"], grey, reflectivity=0.55)


def add_wall(b: MeshBuilder, rng: np.random.Generator, p0, p1, z0: float = 0.0) -> None:
    p0, p1 = np.asarray(p0, float), np.asarray(p1, float)
    length = float(np.linalg.norm(p1 - p0))
    if length < 0.5:
        return
    yaw = float(np.arctan2(*(p1 - p0)[::-1]))
    h = rng.uniform(0.6, 2.4)
    kind = rng.choice(["brick", "plaster", "concrete"])
    col = pick(rng, BRICKS) if kind == "brick" else pick(rng, PLASTERS) if kind == "plaster" else srgb((150, 150, 145))
    mid = (p0 + p1) / 2.0
    b.box((mid[0], mid[1], z0 + h / 2.0), (length, rng.uniform(0.2, 0.4), h), M[str(kind)], col, yaw=yaw)


def facade_frame(x: float, y: float, facing_yaw: float, z0: float = 0.0) -> np.ndarray:
    """T_world_local (4, 4) for a facade whose local origin is (x, y, z0) and whose local -y axis (the outward
    normal) points along yaw ``facing_yaw``; the building then extends along local +x and +y."""
    T = np.eye(4)
    T[:3, :3] = _yaw(facing_yaw + np.pi / 2.0)
    T[:3, 3] = (x, y, z0)
    return T


def add_building(b: MeshBuilder, rng: np.random.Generator, width: float, depth: float,
                 T_world_local: np.ndarray) -> float:
    """A block with windows, doors and a cornice; returns its height.

    Built in a local frame (facade in the plane y = 0 facing -y, spanning x in [0, width], body in y in [0, depth],
    ground at z = 0), then moved by T_world_local (see ``facade_frame``).
    """
    lb = MeshBuilder()
    floors = int(rng.choice([1, 2, 2, 3, 3, 4, 4, 5, 6, 7]))
    floor_h = rng.uniform(2.8, 3.4)
    height = floors * floor_h + rng.uniform(0.3, 1.2)
    kind = "brick" if rng.random() < 0.4 else "plaster"
    wall = jitter_color(rng, pick(rng, BRICKS if kind == "brick" else PLASTERS), 0.06)
    cx = width / 2.0
    lb.box((cx, depth / 2.0, height / 2.0), (width, depth, height), M[kind], wall)
    roof_col = jitter_color(rng, srgb((70, 68, 66)), 0.2)
    lb.box((cx, depth / 2.0, height + 0.01), (width - 0.3, depth - 0.3, 0.02), M["roof"], roof_col)
    if rng.random() < 0.6:  # cornice
        trim = jitter_color(rng, pick(rng, PLASTERS), 0.05)
        lb.box((cx, -0.12, height - 0.25), (width, 0.3, 0.35), M["plaster"], trim)
    if rng.random() < 0.3:  # a plinth in another colour
        lb.box((cx, -0.02, 0.4), (width, 0.06, 0.8), M["plaster"], jitter_color(rng, pick(rng, PLASTERS), 0.1))
    win_w = rng.uniform(0.9, 1.6)
    win_h = rng.uniform(1.2, 1.8)
    pitch = win_w + rng.uniform(0.8, 2.0)
    n_win = max(1, int((width - 1.0) / pitch))
    xs = (width - (n_win - 1) * pitch) / 2.0 + pitch * np.arange(n_win)
    glass = jitter_color(rng, srgb((40, 50, 60)), 0.2)
    frame = srgb(pick(rng, [(235, 235, 230), (60, 50, 40), (90, 90, 95), (200, 200, 195)]))
    shop = rng.random() < 0.45
    door_k = int(rng.integers(n_win))
    facing = -np.pi / 2.0  # local -y
    for f in range(floors):
        zc = f * floor_h + (1.0 if f == 0 else 0.9) + win_h / 2.0
        for k, xw in enumerate(xs):
            if f == 0 and k == door_k:
                door = srgb(pick(rng, [(90, 60, 40), (50, 40, 35), (120, 30, 30), (40, 60, 80)]))
                lb.box((xw, -0.03, 1.1), (1.1, 0.06, 2.2), M["wood"], door)
                continue
            if f == 0 and shop:  # shop window, larger and lower
                lb.wall_quad((xw, -0.025, 1.45), min(pitch - 0.3, 2.6), 2.1, facing, M["glass"], glass)
                continue
            if rng.random() < 0.06:
                continue  # a blank bay now and then
            lb.wall_quad((xw, -0.025, zc), win_w, win_h, facing, M["glass"], glass)
            lb.box((xw, -0.05, zc - win_h / 2.0 - 0.04), (win_w + 0.2, 0.1, 0.08), M["plaster"], frame)
            lb.box((xw, -0.02, zc + win_h / 2.0 + 0.05), (win_w + 0.1, 0.04, 0.1), M["plaster"], frame)
    for x_side, yaw in ((0.0, np.pi), (width, 0.0)):  # side walls: windows too, seen at gaps and corners
        if rng.random() < 0.35:
            continue
        n_side = max(1, int((depth - 2.0) / pitch))
        ys = 1.0 + (depth - 2.0 - (n_side - 1) * pitch) / 2.0 + pitch * np.arange(n_side)
        out = 0.025 if yaw == 0.0 else -0.025
        for f in range(1, floors) if floors > 1 else range(1):
            zc = f * floor_h + 0.9 + win_h / 2.0
            for yw in ys:
                lb.wall_quad((x_side + out, yw, zc), win_w, win_h, yaw, M["glass"], glass)
    b.add_mesh(lb.build().transformed(T_world_local))
    return float(height)
