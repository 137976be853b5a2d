"""Procedural street scenes: layout, static geometry, moving cars, lighting and the ego vehicle's trajectory.

World frame: x along the main road (the ego vehicle drives toward +x), y to the left, z up, road surface at z = 0.
``build_scene(seed, n_frames)`` is a pure function of its arguments: one ``np.random.Generator`` seeded from
``seed`` makes every choice, in a fixed order.

Layouts: ``street`` (buildings both sides, parked cars, street furniture), ``junction`` (a cross street with
crosswalks and traffic lights), ``open`` (fields, trees, guard rails, few buildings) and ``parking`` (a parking lot
with rows of cars beside the road).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

import calib_app.synth.meshes as mk
from calib_app.synth.meshes import M, MeshBuilder, MeshData, srgb

LAYOUTS = ("street", "junction", "open", "parking")
FRAME_DT_S = 0.1  # KITTI's 10 Hz
LIDAR_HEIGHT_M = 1.73  # KITTI's velodyne above the road


@dataclass(frozen=True, eq=False)
class Mover:
    """A car driving straight at constant speed: mesh in its own frame, pose at time 0, speed (m/s)."""

    mesh: MeshData
    x0: float
    y0: float
    yaw: float
    speed: float

    def T_world_car(self, t: float) -> np.ndarray:
        c, s = np.cos(self.yaw), np.sin(self.yaw)
        T = np.eye(4)
        T[:3, :3] = [[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]
        T[:3, 3] = (self.x0 + c * self.speed * t, self.y0 + s * self.speed * t, 0.0)
        return T


@dataclass(frozen=True, eq=False)
class Lighting:
    """sun_dir: (3,) unit vector toward the sun (world); sun: (3,) irradiance; sky_zenith, sky_horizon: (3,)
    radiance; ambient: (3,) sky irradiance on an upward surface; cloudiness in [0, 1]."""

    sun_dir: np.ndarray
    sun: np.ndarray
    sky_zenith: np.ndarray
    sky_horizon: np.ndarray
    ambient: np.ndarray
    cloudiness: float


@dataclass(frozen=True, eq=False)
class Scene:
    """Everything a sequence's sensors see.

    static: world geometry; movers: moving cars; lighting; texture_offset: (2,) metres;
    T_world_lidar: (M, 4, 4) LiDAR pose per frame; times: (M,) seconds; layout: one of LAYOUTS.
    """

    seed: int
    layout: str
    static: MeshData
    movers: tuple[Mover, ...]
    lighting: Lighting
    texture_offset: np.ndarray
    T_world_lidar: np.ndarray
    times: np.ndarray

    def dynamic_at(self, t: float) -> MeshData:
        """The moving cars at time t (s), in the world frame."""
        return mk.concatenate([m.mesh.transformed(m.T_world_car(t)) for m in self.movers])


@dataclass(frozen=True)
class _Road:
    """Cross-section of the main road: lanes per direction, lane width, parking lanes, curb, sidewalk."""

    lanes: int
    lane_w: float
    parking: bool
    curb_h: float
    sidewalk_w: float

    @property
    def half_width(self) -> float:
        return self.lanes * self.lane_w + (2.3 if self.parking else 0.0) + 0.3

    def lane_center(self, k: int) -> float:
        """Lateral position of the k-th lane to the right of the centre line (driving on the right)."""
        return -(k + 0.5) * self.lane_w


def build_scene(seed: int, n_frames: int, layout: str | None = None) -> Scene:
    """The scene and ego trajectory of one sequence: a pure function of (seed, n_frames, layout).

    layout: one of LAYOUTS, or None to draw one from the seed.
    """
    if n_frames < 1:
        raise ValueError(f"n_frames must be >= 1, got {n_frames}")
    if layout is not None and layout not in LAYOUTS:
        raise ValueError(f"layout must be one of {LAYOUTS}, got {layout!r}")
    rng = np.random.default_rng([int(seed), 0x5CE7E])
    kind = str(rng.choice(LAYOUTS, p=[0.35, 0.25, 0.2, 0.2])) if layout is None else layout
    speed = rng.uniform(3.0, 11.0)
    length = speed * FRAME_DT_S * (n_frames - 1)
    xa, xb = -70.0, length + 130.0  # where objects are placed: a LiDAR range behind and ahead
    road = _Road(lanes=int(rng.choice([1, 1, 2])) if kind != "open" else int(rng.choice([1, 2])),
                 lane_w=rng.uniform(3.0, 3.6), parking=kind in ("street", "junction") and rng.random() < 0.7,
                 curb_h=rng.uniform(0.1, 0.16), sidewalk_w=rng.uniform(1.8, 4.5) if kind != "open" else 0.0)
    b = MeshBuilder()
    junction_x = rng.uniform(12.0, 40.0) + 0.5 * length if kind == "junction" else None
    cross_half = (rng.uniform(3.0, 3.6) * int(rng.choice([1, 2])) + 0.3) if kind == "junction" else 0.0
    _ground(b, rng, road, xa, xb, kind, junction_x, cross_half)
    _lane_marks(b, rng, road, xa, xb, junction_x, cross_half)
    movers: list[Mover] = []
    ego_lane = int(rng.integers(road.lanes))
    if kind == "street":
        for side in (-1, 1):
            _building_row(b, rng, road, xa, xb, side, skip=None)
            _sidewalk_props(b, rng, road, xa, xb, side, skip=None)
    elif kind == "junction":
        skip = (junction_x - cross_half - road.sidewalk_w - 0.5, junction_x + cross_half + road.sidewalk_w + 0.5)
        for side in (-1, 1):
            _building_row(b, rng, road, xa, xb, side, skip=skip)
            _sidewalk_props(b, rng, road, xa, xb, side, skip=skip)
        _junction_details(b, rng, road, junction_x, cross_half, movers, speed)
    elif kind == "open":
        _open_side(b, rng, road, xa, xb, -1)
        _open_side(b, rng, road, xa, xb, 1)
    else:
        lot_side = int(rng.choice([-1, 1]))
        _parking_lot(b, rng, road, xa, xb, lot_side)
        if rng.random() < 0.5:
            _building_row(b, rng, road, xa, xb, -lot_side, skip=None)
            _sidewalk_props(b, rng, road, xa, xb, -lot_side, skip=None)
        else:
            _open_side(b, rng, road, xa, xb, -lot_side)
    if road.parking:
        skip = None if junction_x is None else (junction_x - cross_half - 6.0, junction_x + cross_half + 6.0)
        _parked_cars(b, rng, road, xa, xb, skip)
    _backdrop(b, rng, xa, xb)
    _traffic(rng, road, ego_lane, speed, length, movers)
    lighting = _lighting(rng)
    T_world_lidar, times = _trajectory(rng, road, ego_lane, speed, n_frames)
    return Scene(int(seed), kind, b.build(), tuple(movers), lighting, rng.uniform(0.0, 500.0, size=2),
                 T_world_lidar, times)


# --------------------------------------------------------------------------------------------------- ground
def _ground(b: MeshBuilder, rng, road: _Road, xa, xb, kind, junction_x, cross_half) -> None:
    """Road surface, curbs, sidewalks and the raised terrain beside them (split around a cross street)."""
    far = 400.0
    H = road.half_width
    asphalt = mk.jitter_color(rng, srgb((62, 62, 64)), 0.12)
    b.quad(((xa + xb) / 2.0, 0.0, 0.0), (xb - xa + 2 * far, 2 * H), M["asphalt"], asphalt)
    terrain_mat = M["grass"] if kind == "open" or rng.random() < 0.5 else M["dirt"]
    terrain_col = mk.jitter_color(rng, srgb((75, 100, 45)) if terrain_mat == M["grass"] else srgb((110, 95, 75)), 0.1)
    paving = mk.jitter_color(rng, srgb(mk.pick(rng, [(150, 148, 140), (170, 160, 150), (130, 130, 128)])), 0.05)
    curb = mk.jitter_color(rng, srgb((165, 165, 160)), 0.05)
    hc, sw = road.curb_h, road.sidewalk_w
    x_lo, x_hi = xa - far, xb + far
    # x-intervals of the blocks on each side (the cross street cuts them)
    if junction_x is None:
        spans = [(x_lo, x_hi)]
    else:
        spans = [(x_lo, junction_x - cross_half), (junction_x + cross_half, x_hi)]
        b.quad((junction_x, 0.0, 0.0), (2 * cross_half, 2 * far), M["asphalt"], asphalt)
    for side in (-1, 1):
        for x0, x1 in spans:
            y_in, y_out = side * H, side * far
            ym = (y_in + y_out) / 2.0
            b.quad(((x0 + x1) / 2.0, ym, hc - 0.005), (x1 - x0, far - H), terrain_mat, terrain_col)
            # curbs along the main road and, at a junction, along the cross street
            b.box(((x0 + x1) / 2.0, side * (H + 0.075), (hc - 0.02) / 2.0), (x1 - x0, 0.15, hc + 0.02), M["curb"], curb)
            if sw > 0:
                b.quad(((x0 + x1) / 2.0, side * (H + 0.15 + sw / 2.0), hc), (x1 - x0, sw), M["paving"], paving)
            if junction_x is not None:
                edge = x1 if x1 < junction_x else x0
                dx = 0.075 if edge == x0 else -0.075
                b.box((edge + dx, ym, (hc - 0.02) / 2.0), (0.15, far - H, hc + 0.02), M["curb"], curb)
                if sw > 0:
                    sx = edge + (0.15 + sw / 2.0) * (1 if edge == x0 else -1)
                    b.quad((sx, side * (H + 0.15 + sw + (far - H) / 2.0), hc + 0.001), (sw, far - H - sw - 0.15),
                           M["paving"], paving)


def _lane_marks(b: MeshBuilder, rng, road: _Road, xa, xb, junction_x, cross_half) -> None:
    white = srgb((235, 235, 230))
    z = 0.003
    w = rng.uniform(0.1, 0.16)
    dash, gap = rng.uniform(2.5, 4.5), rng.uniform(4.0, 8.0)
    phase = rng.uniform(0, dash + gap)

    def clear(x0, x1):  # no paint inside the junction box
        return junction_x is None or x1 < junction_x - cross_half - 3.0 or x0 > junction_x + cross_half + 3.0

    def dashed(y):
        x = xa - 60.0 + phase
        while x < xb + 60.0:
            if clear(x, x + dash):
                b.quad((x + dash / 2.0, y, z), (dash, w), M["lane_paint"], white)
            x += dash + gap

    def solid(y):
        if junction_x is None:
            b.quad(((xa + xb) / 2.0, y, z), (xb - xa + 120.0, w), M["lane_paint"], white)
        else:
            for x0, x1 in ((xa - 60.0, junction_x - cross_half - 3.0), (junction_x + cross_half + 3.0, xb + 60.0)):
                b.quad(((x0 + x1) / 2.0, y, z), (x1 - x0, w), M["lane_paint"], white)

    if road.lanes == 1:
        (dashed if rng.random() < 0.7 else solid)(0.0)
    else:
        solid(-0.12)
        solid(0.12)
        dashed(road.lane_w)
        dashed(-road.lane_w)
    if not road.parking or rng.random() < 0.5:  # edge lines
        for side in (-1, 1):
            solid(side * (road.lanes * road.lane_w + 0.1))


# ------------------------------------------------------------------------------------------------ buildings
def _building_row(b: MeshBuilder, rng, road: _Road, xa, xb, side: int, skip) -> None:
    """Buildings along one side (side = +1 left, -1 right) with varied widths, gaps, setbacks and heights."""
    front0 = road.half_width + 0.15 + road.sidewalk_w
    x = xa
    while x < xb:
        width = rng.uniform(7.0, 26.0)
        gap = 0.0 if rng.random() < 0.55 else rng.uniform(2.0, 10.0)
        setback = 0.0 if rng.random() < 0.5 else rng.uniform(0.5, 6.0)
        depth = rng.uniform(10.0, 18.0)
        x0, x1 = x, min(x + width, xb + 20.0)
        if skip is not None and x1 > skip[0] and x0 < skip[1]:
            x = skip[1]
            continue
        front = side * (front0 + setback)
        facing = -side * np.pi / 2.0
        # local +x must run along the street: for right-side buildings (facing +y) local +x is world -x
        origin_x = x0 if side > 0 else x1
        mk.add_building(b, rng, x1 - x0, depth, mk.facade_frame(origin_x, front, facing, road.curb_h))
        if setback > 1.5:  # front yard: a low wall, fence or hedge along the sidewalk
            edge = side * (front0 + 0.2)
            r = rng.random()
            if r < 0.35:
                mk.add_wall(b, rng, (x0, edge), (x1, edge), road.curb_h)
            elif r < 0.6:
                mk.add_fence(b, rng, (x0, edge), (x1, edge), road.curb_h)
            elif r < 0.85:
                for xs in np.arange(x0 + 0.8, x1 - 0.5, 1.4):
                    mk.add_bush(b, rng, xs, edge + side * 0.5, road.curb_h)
        x = x1 + gap


def _sidewalk_props(b: MeshBuilder, rng, road: _Road, xa, xb, side: int, skip) -> None:
    """Street lights, signs, trees in pits and bollards on one sidewalk."""
    H = road.half_width
    y_near = side * (H + 0.6)
    if road.sidewalk_w <= 0:
        return

    def free(x):
        return skip is None or not (skip[0] - 1.0 < x < skip[1] + 1.0)

    spacing = rng.uniform(18.0, 35.0)
    for x in np.arange(xa + rng.uniform(0, spacing), xb, spacing):
        if free(x):
            mk.add_street_light(b, rng, x, y_near, road.curb_h, facing=-side * np.pi / 2.0)
    if road.sidewalk_w > 2.5 and rng.random() < 0.7:
        tree_sp = rng.uniform(8.0, 16.0)
        y_tree = side * (H + 0.15 + road.sidewalk_w * 0.55)
        for x in np.arange(xa + rng.uniform(0, tree_sp), xb, tree_sp):
            if free(x) and rng.random() < 0.85:
                mk.add_tree(b, rng, x + rng.uniform(-1, 1), y_tree, road.curb_h, scale=rng.uniform(0.7, 1.1))
    x = xa + rng.uniform(0, 30.0)
    while x < xb:
        if free(x):
            mk.add_sign(b, rng, x, y_near + side * 0.1, road.curb_h, facing=np.pi if rng.random() < 0.5 else 0.0)
        x += rng.uniform(15.0, 60.0)
    if rng.random() < 0.4:  # bollards
        for x in np.arange(xa + rng.uniform(0, 5), xb, rng.uniform(1.5, 3.0)):
            if free(x) and rng.random() < 0.5:
                b.cylinder((x, side * (H + 0.4), road.curb_h), 0.06, 0.9, M["metal"], srgb((60, 60, 60)), sections=8)


def _parked_cars(b: MeshBuilder, rng, road: _Road, xa, xb, skip) -> None:
    """Cars parallel-parked in the parking lane on both sides, with random gaps."""
    for side in (-1, 1):
        y = side * (road.lanes * road.lane_w + 1.15)
        x = xa + rng.uniform(0, 6)
        while x < xb:
            car = mk.car_mesh(rng)
            L = float(np.ptp(car.vertices[:, 0]))
            if (skip is None or not (skip[0] < x < skip[1])) and rng.random() < 0.75:
                yaw = (0.0 if side < 0 else np.pi) + rng.normal(scale=0.02)
                b.add_mesh(car.transformed(_T_xy_yaw(x + L / 2.0, y + rng.normal(scale=0.1), yaw)))
            x += L + rng.uniform(0.6, 3.0) + (rng.uniform(5.0, 20.0) if rng.random() < 0.2 else 0.0)


def _T_xy_yaw(x: float, y: float, yaw: float, z: float = 0.0) -> np.ndarray:
    c, s = np.cos(yaw), np.sin(yaw)
    T = np.eye(4)
    T[:3, :3] = [[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]
    T[:3, 3] = (x, y, z)
    return T


# ---------------------------------------------------------------------------------------------- other layouts
def _junction_details(b: MeshBuilder, rng, road: _Road, xj: float, cross_half: float, movers: list[Mover],
                      ego_speed: float) -> None:
    """Crosswalk stripes, stop lines, traffic lights at the corners and cars driving along the cross street."""
    H = road.half_width
    white = srgb((235, 235, 230))
    for sx in (-1, 1):  # zebra crossings over the main road on both sides of the junction
        xc = xj + sx * (cross_half + 2.0)
        for y in np.arange(-H + 0.5, H - 0.3, 1.0):
            b.quad((xc, y + 0.25, 0.003), (3.0, 0.5), M["lane_paint"], white)
        b.quad((xj + sx * (cross_half + 4.0), sx * road.lanes * road.lane_w / 2.0, 0.003),
               (0.4, road.lanes * road.lane_w), M["lane_paint"], white)
    for sy in (-1, 1):  # and over the cross street
        yc = sy * (H + 2.0)
        for x in np.arange(xj - cross_half + 0.5, xj + cross_half - 0.3, 1.0):
            b.quad((x + 0.25, yc, 0.003), (0.5, 3.0), M["lane_paint"], white)
    for sx in (-1, 1):
        for sy in (-1, 1):
            x, y = xj + sx * (cross_half + 0.6), sy * (H + 0.6)
            mk.add_traffic_light(b, x, y, road.curb_h, facing=np.pi if sx > 0 else 0.0)
    t_ego = xj / ego_speed  # when the ego vehicle crosses: keep crossing cars away from then
    speed = {-1: rng.uniform(5.0, 12.0), 1: rng.uniform(5.0, 12.0)}  # one speed per direction: no overtaking
    starts: dict[int, list[float]] = {-1: [], 1: []}
    for _ in range(int(rng.integers(1, 5))):
        sgn = int(rng.choice([-1, 1]))
        v = speed[sgn]
        for _try in range(10):
            y0 = -sgn * rng.uniform(20.0, 150.0)
            if abs(abs(y0) / v - t_ego) > 4.0 and all(abs(y0 - y) > 9.0 for y in starts[sgn]):
                starts[sgn].append(y0)
                movers.append(Mover(mk.car_mesh(rng), xj - sgn * cross_half / 2.0, y0, sgn * np.pi / 2.0, v))
                break
    for sx in (-1, 1):  # a few parked on the cross street, heading +y on its -x side (driving on the right)
        for _ in range(int(rng.integers(0, 4))):
            car = mk.car_mesh(rng)
            y = float(rng.choice([-1, 1])) * rng.uniform(H + 8.0, 80.0)
            b.add_mesh(car.transformed(_T_xy_yaw(xj + sx * (cross_half - 1.1), y, -sx * np.pi / 2.0)))


def _open_side(b: MeshBuilder, rng, road: _Road, xa, xb, side: int) -> None:
    """Open country on one side: guard rail or verge, clumps of trees, bushes, fences, power poles, a few houses."""
    H = road.half_width + 0.15
    if rng.random() < 0.6:
        mk.add_guardrail(b, xa, xb, side * (H + 0.8), road.curb_h)
    x = xa
    while x < xb:  # tree clumps
        x += rng.uniform(3.0, 25.0)
        d = rng.uniform(3.0, 30.0)
        for _ in range(int(rng.integers(1, 6))):
            mk.add_tree(b, rng, x + rng.normal(scale=3.0), side * (H + d + abs(rng.normal(scale=3.0))), road.curb_h,
                        scale=rng.uniform(0.8, 1.5))
    for _ in range(int((xb - xa) / 12)):
        mk.add_bush(b, rng, rng.uniform(xa, xb), side * (H + rng.uniform(1.5, 15.0)), road.curb_h)
    if rng.random() < 0.5:
        y = side * (H + rng.uniform(5.0, 20.0))
        mk.add_fence(b, rng, (xa, y), (xb, y), road.curb_h)
    wood = srgb((95, 75, 55))
    sp = rng.uniform(30.0, 50.0)
    y_pole = side * (H + rng.uniform(2.0, 6.0))
    for x in np.arange(xa + rng.uniform(0, sp), xb, sp):
        b.cylinder((x, y_pole, road.curb_h), 0.13, rng.uniform(8.0, 10.0), M["wood"], wood, sections=8)
    x = xa + rng.uniform(0, 40)
    while x < xb:
        if rng.random() < 0.5:
            w, d = rng.uniform(8.0, 16.0), rng.uniform(8.0, 12.0)
            front = side * (H + rng.uniform(12.0, 35.0))
            mk.add_building(b, rng, w, d, mk.facade_frame(x if side > 0 else x + w, front, -side * np.pi / 2.0,
                                                          road.curb_h))
        x += rng.uniform(25.0, 70.0)
    x = xa + rng.uniform(0, 40)
    while x < xb:
        mk.add_sign(b, rng, x, side * (H + 0.5), road.curb_h, facing=np.pi if rng.random() < 0.5 else 0.0)
        x += rng.uniform(40.0, 120.0)


def _parking_lot(b: MeshBuilder, rng, road: _Road, xa, xb, side: int) -> None:
    """A parking lot beside the sidewalk: stalls perpendicular to the road, rows of cars, lights, hedges."""
    H = road.half_width + 0.15 + road.sidewalk_w
    x0 = rng.uniform(xa, 0.0)
    x1 = rng.uniform(max(x0 + 60.0, 40.0), xb)
    depth_rows = int(rng.integers(1, 4))
    stall_w, stall_l, aisle = rng.uniform(2.4, 2.8), 5.0, 6.5
    depth = depth_rows * (2 * stall_l + aisle) + 2.0
    asphalt = mk.jitter_color(rng, srgb((70, 70, 72)), 0.1)
    b.quad(((x0 + x1) / 2.0, side * (H + 1.0 + depth / 2.0), road.curb_h + 0.002), (x1 - x0, depth), M["asphalt"],
           asphalt)
    white = srgb((230, 230, 225))
    for r in range(depth_rows):
        base = H + 1.0 + 1.0 + r * (2 * stall_l + aisle)
        for half in (0, 1):  # two rows of stalls back to back around each aisle
            yb = base + half * (stall_l + aisle)
            for x in np.arange(x0 + 1.0, x1 - stall_w, stall_w):
                b.quad((x, side * (yb + stall_l / 2.0), road.curb_h + 0.005), (0.12, stall_l), M["lane_paint"], white)
                if rng.random() < 0.6:
                    car = mk.car_mesh(rng)
                    yaw = side * np.pi / 2.0 * (1 if (half == 0) else -1) + rng.normal(scale=0.04)
                    T = _T_xy_yaw(x + stall_w / 2.0, side * (yb + stall_l / 2.0 + rng.normal(scale=0.15)), yaw,
                                  road.curb_h + 0.002)
                    b.add_mesh(car.transformed(T))
    for x in np.arange(x0 + 10.0, x1, rng.uniform(20.0, 30.0)):
        mk.add_street_light(b, rng, x, side * (H + 1.0 + depth / 2.0), road.curb_h, facing=-side * np.pi / 2.0)
    edge = side * (H + 0.5)
    if rng.random() < 0.5:
        for x in np.arange(x0, x1, 1.3):
            if rng.random() < 0.85:
                mk.add_bush(b, rng, x, edge, road.curb_h)
    beyond = side * (H + 1.0 + depth + 5.0)
    if rng.random() < 0.6:
        w = min(x1 - x0, rng.uniform(30.0, 80.0))
        mk.add_building(b, rng, w, 20.0, mk.facade_frame(x0 if side > 0 else x0 + w, beyond, -side * np.pi / 2.0,
                                                         road.curb_h))
    for x in np.arange(xa, xb, rng.uniform(8.0, 20.0)):
        if not (x0 < x < x1):
            mk.add_tree(b, rng, x, side * (H + rng.uniform(2.0, 10.0)), road.curb_h)


def _backdrop(b: MeshBuilder, rng, xa, xb) -> None:
    """Tree lines and hills far away (beyond LiDAR range) so the camera sees a horizon, not a void."""
    leaf = srgb((50, 75, 40))
    cx = (xa + xb) / 2.0
    for _ in range(60):
        a = rng.uniform(0, 2 * np.pi)
        rx, ry = (xb - xa) / 2.0 + rng.uniform(150.0, 250.0), rng.uniform(150.0, 250.0)
        r = rng.uniform(10.0, 30.0)
        b.blob((cx + rx * np.cos(a), ry * np.sin(a), 0.0), (r * 1.5, r * 1.5, r * rng.uniform(0.5, 0.9)), rng,
               M["foliage"], mk.jitter_color(rng, leaf, 0.2), subdivisions=1, bumpiness=0.15)


# ------------------------------------------------------------------------------------------------ dynamics
def _traffic(rng, road: _Road, ego_lane: int, ego_speed: float, length: float, movers: list[Mover]) -> None:
    """Oncoming cars and cars driving ahead of the ego vehicle in the same direction.

    All cars of one lane share one speed and start >= 9 m apart, so they never drive through each other.
    """
    placed: dict[tuple[int, int], list[float]] = {}

    def free(key, x0):
        return all(abs(x0 - x) > 9.0 for x in placed.setdefault(key, []))

    oncoming_speed = {k: rng.uniform(6.0, 14.0) for k in range(road.lanes)}
    same_speed = {k: ego_speed * (rng.uniform(1.0, 1.3) if k == ego_lane else rng.uniform(0.8, 1.3))
                  for k in range(road.lanes)}
    for _ in range(int(rng.integers(0, 5))):
        lane = int(rng.integers(road.lanes))
        x0 = rng.uniform(10.0, length + 250.0)
        if free((-1, lane), x0):
            placed[(-1, lane)].append(x0)
            movers.append(Mover(mk.car_mesh(rng), x0, -road.lane_center(lane), np.pi, oncoming_speed[lane]))
    for _ in range(int(rng.integers(0, 3))):
        lane = int(rng.integers(road.lanes))
        # never slower than ego in its own lane (no rear-ending); other lanes start ahead or far behind
        x0 = rng.uniform(12.0, 60.0) if lane == ego_lane else float(rng.choice([-1, 1])) * rng.uniform(10.0, 60.0)
        if lane != ego_lane and x0 < 0 and same_speed[lane] < ego_speed:
            x0 = -x0  # a slower car starting behind would never be seen; put it ahead
        if free((1, lane), x0):
            placed[(1, lane)].append(x0)
            movers.append(Mover(mk.car_mesh(rng), x0, road.lane_center(lane), 0.0, same_speed[lane]))


def _lighting(rng) -> Lighting:
    elev = np.deg2rad(rng.uniform(15.0, 65.0))
    azim = rng.uniform(0, 2 * np.pi)
    sun_dir = np.array([np.cos(elev) * np.cos(azim), np.cos(elev) * np.sin(azim), np.sin(elev)])
    cloud = float(rng.uniform(0.0, 0.8))
    warm = rng.uniform(0.0, 1.0) * (1.0 - np.sin(elev))  # low sun is warmer
    sun = (1.0 - 0.6 * cloud) * 3.2 * np.array([1.0, 0.95 - 0.1 * warm, 0.88 - 0.25 * warm])
    zenith = np.array([0.18, 0.32, 0.65]) * (1.0 - 0.5 * cloud) + cloud * 0.5 * np.array([0.6, 0.62, 0.65])
    horizon = np.array([0.75, 0.82, 0.95]) * (0.8 + 0.2 * cloud)
    ambient = 0.55 * (zenith + horizon) * (1.0 + 0.5 * cloud)
    return Lighting(sun_dir, sun, zenith, horizon, ambient, cloud)


def _trajectory(rng, road: _Road, ego_lane: int, speed: float, n_frames: int) -> tuple[np.ndarray, np.ndarray]:
    """T_world_lidar (M, 4, 4) and times (M,): lane following with a slow weave and small body pitch/roll."""
    t = np.arange(n_frames) * FRAME_DT_S
    accel = rng.uniform(-0.15, 0.15)
    x = speed * t + 0.5 * accel * t ** 2
    amp, period, ph = rng.uniform(0.0, 0.35), rng.uniform(6.0, 20.0), rng.uniform(0, 2 * np.pi)
    y0 = road.lane_center(ego_lane) + rng.uniform(-0.2, 0.2)
    y = y0 + amp * np.sin(2 * np.pi * t / period + ph)
    dy = amp * 2 * np.pi / period * np.cos(2 * np.pi * t / period + ph)
    dx = speed + accel * t
    yaw = np.arctan2(dy, dx) + rng.uniform(-0.01, 0.01)
    pitch = np.deg2rad(rng.uniform(-0.8, 0.8)) + np.deg2rad(0.3) * np.sin(2 * np.pi * t / rng.uniform(1.5, 4.0) + ph)
    roll = np.deg2rad(rng.uniform(-0.6, 0.6)) + np.deg2rad(0.2) * np.sin(2 * np.pi * t / rng.uniform(1.5, 4.0))
    z = LIDAR_HEIGHT_M + rng.uniform(-0.05, 0.05) + 0.01 * np.sin(2 * np.pi * t / 1.3)
    T = np.zeros((n_frames, 4, 4))
    for k in range(n_frames):
        cy, sy = np.cos(yaw[k]), np.sin(yaw[k])
        cp, sp = np.cos(pitch[k]), np.sin(pitch[k])
        cr, sr = np.cos(roll[k]), np.sin(roll[k])
        Rz = np.array([[cy, -sy, 0], [sy, cy, 0], [0, 0, 1]])
        Ry = np.array([[cp, 0, sp], [0, 1, 0], [-sp, 0, cp]])
        Rx = np.array([[1, 0, 0], [0, cr, -sr], [0, sr, cr]])
        T[k, :3, :3] = Rz @ Ry @ Rx
        T[k, :3, 3] = (x[k], y[k], z[k])
        T[k, 3, 3] = 1.0
    return T, t
