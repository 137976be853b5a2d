"""The calibration benchmark (``calib-app eval --protocol calib`` on frames with a reference extrinsic).

For every camera of every rig, windows of N frames of that camera (N = 1: single-frame) are calibrated from seeded
starts around the reference, at each start level (e.g. +-2 deg / +-10 cm and +-5 deg / +-25 cm per axis): the six
offsets (rotation about the camera's x, y, z, translation along them) are drawn uniformly per axis and applied in the
camera frame, ``T_init = T_delta @ T_true``. Each run calls calibrate's own function (``calibrate_moving`` and
``apply_restarts``, what ``calib-app calibrate --init`` runs) with calibrate's defaults unless told otherwise.

Motion: where a frame's meta.yaml gives ``motion_T_lidar`` (scan time -> image time), its cloud is moved by it before
scoring, so that every frame of a window projects with one static extrinsic: the unknown is ``static_T_cam_lidar``
and the truth is the rig's static extrinsic (``T_cam_lidar = static_T_cam_lidar @ motion_T_lidar``).

Errors against the truth: geodesic rotation angle (deg) and translation error (cm) of inv(T) @ T_true
(calib_app.geometry.metrics), and signed per-axis errors in the camera frame (rotation vector of R R_true^T about x
right, y down, z forward; translation of T @ inv(T_true)). A run "ended worse" when its rotation error grew by more
than ``WORSE_ROT_DEG`` or its translation error by more than ``WORSE_TRANS_CM`` over its start.

Sources: rig folders (calib_app.io.rig; a folder of rig folders), KITTI object-layout folders (calib/, image_2/,
velodyne/; every frame its own truth, so only single-frame windows) and the simulator's demo frames (``--synth N``).
"""

from __future__ import annotations

import dataclasses
import json
import math
import time
import zlib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

import numpy as np
from tqdm import tqdm

from calib_app.calibrate import (
    CalibrateConfig,
    CalibrationFailed,
    apply_restarts,
    calibrate_moving,
    check_search,
    load_learned_model,
    plan_stages,
    resolve_checkpoint,
)
from calib_app.calibrate.config import T_CAM_LIDAR_AXES, check_several_frames
from calib_app.calibrate.evidence import apply_evidence
from calib_app.calibrate.pipeline import found_start
from calib_app.edges.evidence import EvidenceConfig
from calib_app.edges.repeatability import RepeatabilityConfig
from calib_app.errors import InputError
from calib_app.geometry.metrics import rre_geodesic_deg, rte_m
from calib_app.geometry.se3 import invert, matrix_to_axis_angle
from calib_app.io.atomic import atomic_write_text
from calib_app.io.clouds import read_cloud
from calib_app.io.csv_text import rows_to_csv
from calib_app.io.deskew import check_sweep_hz, parse_frame_speeds
from calib_app.io.images import read_image
from calib_app.io.kitti import read_kitti_calib
from calib_app.io.rig import find_rigs, largest_shared_group, load_view, read_rig, same_rig_state, spread_indices
from calib_app.io.rings import rings_for
from calib_app.retrieval.frames import Frame, MultiFrame
from calib_app.retrieval.sampling import offsets_to_T
from calib_app.retrieval.schedule import load_schedule

DEFAULT_LEVELS = ((2.0, 0.10), (5.0, 0.25))  # (deg, m) per axis
WORSE_ROT_DEG = 0.05
WORSE_TRANS_CM = 0.5
ORDERS = ("file", "firing", "firing-no-ring")
CSV_FIELDS = ("rig", "camera", "frames", "n_frames", "level", "seed", "start_rot_deg", "start_trans_cm", "rot_deg",
              "trans_cm", "rx_deg", "ry_deg", "rz_deg", "tx_cm", "ty_cm", "tz_cm", "worse", "reverted", "failed",
              "crashed", "error", "method", "guard", "guard_reason", "seconds", "cpu_seconds")


@dataclass(frozen=True)
class BenchConfig:
    """What the benchmark runs.

    levels: start errors ((deg, m) per axis); seeds: starts per window and level (seeds first_seed ..
    first_seed + seeds - 1); n_frames: frames per calibration (a window of consecutive frames of one camera that share
    the truth); windows: at most this many windows per camera, spread evenly over its frames (None: all); spread:
    instead, one window per camera of n_frames spread evenly over its frames that share one calibration, as
    ``calibrate --rig --frames N`` picks them (``spread_window``); rigs /
    cameras: names to keep (None: all). The calibrate settings (method, checkpoint, schedule, search, restarts,
    ego_speed, sweep_hz, clockwise, refine, guard_steps) mean what they mean for ``calib-app calibrate``; order /
    rings_every change the scans first (``firing_order``, ``every_kth_ring``); no_guess: calibrate without --init
    instead (one run per window; levels and seeds do not apply; several frames: ``found_start``).
    """

    levels: tuple[tuple[float, float], ...] = DEFAULT_LEVELS
    seeds: int = 3
    first_seed: int = 0
    n_frames: int = 1
    windows: int | None = None
    spread: bool = False
    rigs: tuple[str, ...] | None = None
    cameras: tuple[str, ...] | None = None
    method: str = "auto"
    checkpoint: str | None = None
    schedule: str | None = None
    search: str | None = None
    restarts: int = 8
    ego_speed: str = "0"
    sweep_hz: float = 10.0
    clockwise: bool = True
    refine: bool = True
    order: str = "file"
    rings_every: int = 1
    guard_steps: int = 1
    no_guess: bool = False

    def __post_init__(self) -> None:
        if not self.levels:
            raise InputError(None, "--levels: give at least one DEG,CM level")
        for deg, m in self.levels:
            if not (math.isfinite(deg) and math.isfinite(m) and deg >= 0 and m >= 0):  # 0,0: start at the truth
                raise InputError(None, f"--levels: each level needs DEG >= 0 and CM >= 0, got {deg:g},{100 * m:g}")
        for name, v, low in (("--seeds", self.seeds, 1), ("--frames", self.n_frames, 1),
                             ("--rings-every", self.rings_every, 1)):
            if int(v) < low:
                raise InputError(None, f"{name} must be >= {low}, got {v}")
        if self.windows is not None and self.windows < 1:
            raise InputError(None, f"--limit must be >= 1, got {self.windows}")
        if self.spread and self.windows is not None and self.windows > 1:
            raise InputError(None, f"--spread makes one window per camera; --limit {self.windows} does not apply")
        if self.order not in ORDERS:
            raise InputError(None, f"--order must be one of {', '.join(ORDERS)}, got {self.order!r}")
        if self.guard_steps < 0:
            raise InputError(None, f"--guard-steps must be >= 0, got {self.guard_steps}")
        if self.restarts < 0 or self.restarts == 1:
            raise InputError(None, f"--restarts must be 0 (off) or >= 2, got {self.restarts}")
        check_sweep_hz(self.sweep_hz)


def parse_levels(values: list[str] | None) -> tuple[tuple[float, float], ...]:
    """['2,10', '5,25'] (deg, cm per axis) -> ((2.0, 0.10), (5.0, 0.25)); InputError on anything else."""
    if not values:
        return DEFAULT_LEVELS
    out = []
    for v in values:
        parts = str(v).split(",")
        try:
            deg, cm = (float(p) for p in parts)
        except ValueError:
            raise InputError(None, f"--levels: expected DEG,CM (e.g. 2,10), got {v!r}") from None
        out.append((deg, cm / 100.0))
    return tuple(out)


# ------------------------------------------------------------------------------------------------------- sources
@dataclass(frozen=True, eq=False)
class BenchItem:
    """One frame of one camera: name, T_true (4, 4) the extrinsic to find (static; its cloud is moved to image time
    when the rig moved), camera (PinholeCamera), load() -> Frame (retrieval Frame, LiDAR frame)."""

    name: str
    T_true: np.ndarray
    camera: Any
    load: Callable[[], Frame]


@dataclass(frozen=True, eq=False)
class BenchSource:
    """The frames of one camera of one rig, in time order."""

    rig: str
    camera: str
    items: tuple[BenchItem, ...]


def _rig_item(frame, camera: str) -> BenchItem:
    view = frame.views[camera]

    def load() -> Frame:
        lv = load_view(frame, camera)
        return Frame(points=lv.points_at_image_time(), image=lv.image, camera=lv.view.camera,
                     intensity=lv.cloud.intensity, ring=lv.cloud.ring)

    return BenchItem(frame.name, view.static_T_cam_lidar, view.camera, load)


def rig_sources(root: str | Path) -> list[BenchSource]:
    """One BenchSource per camera of every rig under ``root`` (calib_app.io.rig); InputError when a camera image has
    no reference extrinsic."""
    out = []
    for path in find_rigs(root):
        rig = read_rig(path)
        for camera in rig.cameras:
            views = rig.views(camera)
            for f, v in views:
                if v.T_cam_lidar is None:
                    raise InputError(v.image_path.parent, "no T_cam_lidar.txt: the benchmark needs each image's "
                                                          "reference extrinsic")
            out.append(BenchSource(rig.name, camera, tuple(_rig_item(f, camera) for f, _ in views)))
    return out


def kitti_object_sources(root: str | Path) -> list[BenchSource]:
    """The frames of the KITTI object-layout folder(s) under ``root``: DIR itself or each sub-folder with calib/,
    image_2/ and velodyne/ (every calib/<id>.txt with its image_2/<id>.png and velodyne/<id>.bin; camera 2)."""
    root = Path(root)
    if not root.is_dir():
        raise InputError(root, "no such folder")
    folders = [root] if (root / "calib").is_dir() else sorted(p for p in root.iterdir() if (p / "calib").is_dir())
    items = []
    for folder in folders:
        for calib_path in sorted((folder / "calib").glob("*.txt")):
            items.append(_kitti_object_item(folder, calib_path))
    if not items:
        raise InputError(root, "no KITTI object frames (expected calib/, image_2/ and velodyne/ folders)")
    return [BenchSource("kitti_object", "image_2", tuple(items))]


def _kitti_object_item(folder: Path, calib_path: Path) -> BenchItem:
    stem = calib_path.stem
    image_path = folder / "image_2" / f"{stem}.png"
    cloud_path = folder / "velodyne" / f"{stem}.bin"
    for p in (image_path, cloud_path):
        if not p.is_file():
            raise InputError(p, f"missing (frame {stem} has {calib_path})")
    calib = read_kitti_calib(calib_path, camera=2)
    image = read_image(image_path)  # the camera needs the image's size
    camera = calib.pinhole(image.shape[1], image.shape[0])

    def load() -> Frame:
        cloud = read_cloud(cloud_path)
        return Frame(points=cloud.points, image=read_image(image_path), camera=camera, intensity=cloud.intensity,
                     ring=cloud.ring)

    return BenchItem(stem, calib.T_cam_lidar, camera, load)


def synthetic_sources(n: int, lidar: str = "hdl64") -> list[BenchSource]:
    """The simulator's demo frames with seeds 0..n-1 scanned by ``lidar`` (calib_app.synth.LIDARS): one rig each."""
    from calib_app.synth import LIDARS  # the simulator (trimesh, the ray tracer) loads only for --synth
    from calib_app.synth.generate import make_demo_frame

    if lidar not in LIDARS:
        raise InputError(None, f"--lidar must be one of {', '.join(sorted(LIDARS))}, got {lidar!r}")
    if n < 1:
        raise InputError(None, f"--synth must be >= 1, got {n}")
    out = []
    for seed in range(int(n)):
        f = make_demo_frame(seed=seed, lidar=lidar)
        frame = Frame(points=f.points, image=f.image, camera=f.camera, intensity=f.intensity)
        item = BenchItem(f"synth{seed}", np.asarray(f.T_cam_lidar, dtype=np.float64), f.camera, lambda fr=frame: fr)
        out.append(BenchSource(f"synth_{lidar}", f"seed{seed}", (item,)))
    return out


def bench_sources(data: str | Path | None, synth: int | None = None, lidar: str = "hdl64") -> list[BenchSource]:
    """Sources from ``data`` (rig folders, or KITTI object-layout folders) or ``synth`` demo frames."""
    if synth is not None:
        return synthetic_sources(synth, lidar)
    root = Path(data)
    if not root.is_dir():
        raise InputError(root, "no such folder" if not root.exists() else "not a folder")
    if (root / "calib").is_dir() or any((p / "calib").is_dir() and (p / "velodyne").is_dir()
                                        for p in root.iterdir() if p.is_dir()):
        return kitti_object_sources(root)
    return rig_sources(root)


def select_sources(sources: list[BenchSource], rigs: tuple[str, ...] | None,
                   cameras: tuple[str, ...] | None) -> list[BenchSource]:
    """The sources of the named rigs and cameras; InputError naming what matched nothing."""
    for what, names, have in (("--rigs", rigs, {s.rig for s in sources}),
                              ("--cameras", cameras, {s.camera for s in sources})):
        unknown = sorted(set(names or ()) - have)
        if unknown:
            raise InputError(None, f"{what}: no {unknown[0]!r} in the data (have {', '.join(sorted(have))})")
    return [s for s in sources if (rigs is None or s.rig in rigs) and (cameras is None or s.camera in cameras)]


def is_bench_data(data: str | Path | None) -> bool:
    """True when ``data`` is not a KITTI Odometry-layout dataset (those go to the PairDataset protocols)."""
    return data is None or not (Path(data) / "sequences").is_dir()


# ------------------------------------------------------------------------------------------------------- windows
def windows(source: BenchSource, n_frames: int, limit: int | None) -> list[tuple[int, ...]]:
    """Index windows of ``n_frames`` consecutive items that share the truth and the camera (size and K), at most
    ``limit`` of them spread evenly (their first frames) over the valid ones."""
    items = source.items
    valid = [i for i in range(len(items) - n_frames + 1)
             if all(_same_rig_state(items[i], items[j]) for j in range(i + 1, i + n_frames))]
    if limit is not None and len(valid) > limit:
        picks = np.linspace(0, len(valid) - 1, limit).round().astype(int)
        valid = [valid[k] for k in picks]
    return [tuple(range(i, i + n_frames)) for i in valid]


def spread_window(source: BenchSource, n_frames: int) -> list[tuple[int, ...]]:
    """One window of ``n_frames`` items spread evenly over the largest group of items that share the truth and the
    camera (the earliest of equal groups), as ``recordings.rig_folder.pick_views`` picks calibrate's frames; none when
    that group is shorter."""
    group, _ = largest_shared_group(list(source.items), _same_rig_state)
    if len(group) < n_frames:
        return []
    return [tuple(group[int(k)] for k in spread_indices(len(group), n_frames))]


def _same_rig_state(a: BenchItem, b: BenchItem) -> bool:
    return same_rig_state(a.T_true, a.camera, b.T_true, b.camera)


def start_offsets(seed: int, key: str, rot_deg: float, trans_m: float) -> np.ndarray:
    """(6,) offsets (rx, ry, rz rad, tx, ty, tz m), each uniform in +-rot_deg / +-trans_m, seeded by (seed, key)."""
    rng = np.random.default_rng([int(seed), zlib.crc32(key.encode())])
    return rng.uniform(-1.0, 1.0, 6) * np.array([math.radians(rot_deg)] * 3 + [trans_m] * 3)


def camera_axis_errors(T: np.ndarray, T_true: np.ndarray) -> np.ndarray:
    """(6,) signed errors about / along the camera axes: rotation vector of R R_true^T (deg), translation of
    T @ inv(T_true) (cm)."""
    D = np.asarray(T, dtype=np.float64) @ invert(T_true)
    return np.concatenate([np.degrees(matrix_to_axis_angle(D[:3, :3])), 100.0 * D[:3, 3]])


# ------------------------------------------------------------------------------------------------- scan changes
def firing_order(frame: Frame, keep_ring: bool = True) -> Frame:
    """The frame's scan stored as ROS drivers store it: column by column in azimuth (every laser at each firing),
    with each point's ring or without. KITTI's .bin is ring by ring, which lets the edge scorer read the rings from
    the order; this measures what a ring field is worth when it cannot."""
    rings = rings_for(frame.points, frame.ring)
    az = np.degrees(np.arctan2(frame.points[:, 1], frame.points[:, 0]))
    order = np.lexsort((rings, np.round(az / 0.17)))  # (N,): columns of ~one firing (HDL-64: 0.17 deg apart)
    return dataclasses.replace(frame, points=np.ascontiguousarray(frame.points[order]),
                               intensity=None if frame.intensity is None else frame.intensity[order],
                               ring=rings[order] if keep_ring else None)


def every_kth_ring(frame: Frame, k: int) -> Frame:
    """The frame's scan with every k-th laser ring kept (rings numbered by elevation), each point's ring carried: a
    sparser LiDAR on the same scene (an HDL-64E with k = 2 is a 32-beam scan, k = 4 a 16-beam one)."""
    if k < 1:
        raise ValueError(f"k must be >= 1, got {k}")
    rings = rings_for(frame.points, frame.ring)
    keep = rings % int(k) == 0
    return dataclasses.replace(frame, points=np.ascontiguousarray(frame.points[keep]),
                               intensity=None if frame.intensity is None else frame.intensity[keep],
                               ring=rings[keep] // int(k))


def changed_scan(frame: Frame, config: BenchConfig) -> Frame:
    """The frame with ``config``'s scan changes (rings_every, then order) applied."""
    if config.rings_every > 1:
        frame = every_kth_ring(frame, config.rings_every)
    if config.order != "file":
        frame = firing_order(frame, keep_ring=config.order == "firing")
    return frame


# ------------------------------------------------------------------------------------------------------ one run
@dataclass(frozen=True, eq=False)
class CalibrateSettings:
    """calibrate's settings resolved once for the whole benchmark: the model (or None), schedule, search, speeds,
    the restarts config."""

    model: Any
    schedule: Any
    search: str
    speeds: tuple
    repeat: RepeatabilityConfig


def resolve_settings(config: BenchConfig) -> CalibrateSettings:
    """Check calibrate's settings as ``run_calibrate`` does (InputError) and load what they need."""
    try:
        speeds = parse_frame_speeds(config.ego_speed, config.n_frames)
    except ValueError as e:
        raise InputError(None, f"--ego-speed: {e}") from None
    guess = not config.no_guess
    search = check_search(config.search, guess, config.method, config.n_frames)
    sched = None if config.schedule is None else load_schedule(config.schedule)
    ckpt = resolve_checkpoint(config.method, config.checkpoint, guess)
    model = None if ckpt is None else load_learned_model(ckpt)
    stages = plan_stages(config.method, guess or config.method == "auto", model is not None, sched)
    if config.n_frames > 1:
        check_several_frames(stages, config.method)
    return CalibrateSettings(model, sched, search, speeds, RepeatabilityConfig(restarts=config.restarts))


def calibrate_views(frames: list[Frame], T_init: np.ndarray | None, config: BenchConfig,
                    settings: CalibrateSettings):
    """calibrate --init on these frames (one camera, one extrinsic): calibrate_moving, apply_restarts, then the
    held-out guard (apply_evidence) as calibrate applies them; T_init None: calibrate without --init (several
    frames with auto: the start ``found_start`` picks, then the same)."""
    frame = frames[0] if len(frames) == 1 else MultiFrame(tuple(frames))
    calib = CalibrateConfig(method=config.method, schedule=settings.schedule, search=settings.search,
                            refine=config.refine)
    if T_init is None and len(frames) > 1 and config.method == "auto":
        T_init, calib = found_start(frame, settings.speeds, config.sweep_hz, config.clockwise, config=calib,
                                    model=settings.model, search=config.search)[:2]
    result = calibrate_moving(frame, T_init, settings.speeds, config.sweep_hz, config.clockwise, config=calib,
                              model=settings.model)
    apply_restarts(result, settings.repeat)
    if config.guard_steps > 0:
        apply_evidence(result, EvidenceConfig(steps=config.guard_steps), frames)
    return result


def run_one(frames: list[Frame], T_true: np.ndarray, T_init: np.ndarray, config: BenchConfig,
            settings: CalibrateSettings) -> dict[str, Any]:
    """One calibration and its errors (a row without the rig/camera/level keys)."""
    t0, c0 = time.perf_counter(), time.process_time()
    T_start = T_CAM_LIDAR_AXES if T_init is None else T_init  # without a guess: where calibrate's search starts
    row: dict[str, Any] = {"start_rot_deg": float(rre_geodesic_deg(T_start, T_true)),
                           "start_trans_cm": 100.0 * float(rte_m(T_start, T_true)), "failed": False, "error": ""}
    try:
        res = calibrate_views(frames, T_init, config, settings)
        T, row["reverted"], row["method"] = res.T_cam_lidar, bool(res.reverted), res.method
        row["guard"] = (res.evidence or {}).get("kept", "")
        row["guard_reason"] = (res.evidence or {}).get("reason", "")
        rep = res.repeatability or {}
        row["restarts"] = int(rep.get("restarts", 0))
        if rep.get("rot_deg"):
            row["spread"] = [*rep["rot_deg"], *(100.0 * np.asarray(rep["trans_m"])).tolist()]
            row["loose_axes"] = list(rep.get("loose_axes", []))
    except CalibrationFailed as e:  # exit 1 in calibrate: the start is what the user keeps
        T, row["reverted"], row["method"], row["failed"], row["error"] = T_start, True, "", True, str(e)
        row["restarts"] = 0
    except Exception as e:  # a bug on this input: recorded (the command exits 1 naming it), the benchmark goes on
        T, row["reverted"], row["method"], row["failed"] = T_start, True, "", True
        row["error"], row["restarts"], row["crashed"] = f"{type(e).__name__}: {e}", 0, True
    row["seconds"] = time.perf_counter() - t0
    row["cpu_seconds"] = time.process_time() - c0  # all threads; beside the wall time on a shared machine
    row["rot_deg"] = float(rre_geodesic_deg(T, T_true))
    row["trans_cm"] = 100.0 * float(rte_m(T, T_true))
    row.update(zip(("rx_deg", "ry_deg", "rz_deg", "tx_cm", "ty_cm", "tz_cm"),
                   map(float, camera_axis_errors(T, T_true))))
    row["worse"] = bool(row["rot_deg"] > row["start_rot_deg"] + WORSE_ROT_DEG
                        or row["trans_cm"] > row["start_trans_cm"] + WORSE_TRANS_CM)
    row["T_cam_lidar"] = np.asarray(T).tolist()
    return row


# ------------------------------------------------------------------------------------------------------ the job
@dataclass
class BenchReport:
    """settings, summaries (one per rig/camera/frames/level group; ``summary_rows``) and runs (one dict each)."""

    settings: dict[str, Any]
    runs: list[dict[str, Any]] = field(default_factory=list)

    @property
    def summaries(self) -> list[dict[str, Any]]:
        return summary_rows(self.runs)

    def to_json(self) -> dict:
        return {"settings": self.settings, "summaries": self.summaries, "runs": self.runs}


def plan_runs(sources: list[BenchSource], config: BenchConfig) -> list[tuple[BenchSource, tuple[int, ...], int, int]]:
    """Every (source, window, level index, seed) the benchmark runs, in order."""
    plan = []
    for src in sources:
        wins = spread_window(src, config.n_frames) if config.spread else windows(src, config.n_frames, config.windows)
        for win in wins:
            if config.no_guess:  # one run: nothing is drawn
                plan.append((src, win, -1, config.first_seed))
                continue
            for li in range(len(config.levels)):
                for seed in range(config.first_seed, config.first_seed + config.seeds):
                    plan.append((src, win, li, seed))
    return plan


def run_bench(sources: list[BenchSource], config: BenchConfig, progress: bool = True,
              on_run: Callable[[BenchReport], None] | None = None) -> BenchReport:
    """Run the benchmark; ``on_run(report)`` after every run (the command saves the JSON there)."""
    settings = resolve_settings(config)
    plan = plan_runs(sources, config)
    if not plan:
        raise InputError(None, f"no window of {config.n_frames} {'' if config.spread else 'consecutive '}frames "
                               "sharing one extrinsic in the selected data")
    report = BenchReport(settings={**_config_json(config), "search": settings.search, "planned_runs": len(plan)})
    cache: dict[tuple[str, str, int], Frame] = {}
    t_all = time.perf_counter()
    for src, win, li, seed in tqdm(plan, desc="eval", unit="run", disable=not progress):
        frames = [_loaded(cache, src, i, config) for i in win]
        T_true = src.items[win[0]].T_true
        names = "+".join(src.items[i].name for i in win)
        T_init, level = None, "no guess"
        if li >= 0:
            deg, m = config.levels[li]
            d = start_offsets(seed, f"{src.rig}/{src.camera}/{names}/{li}", deg, m)
            T_init, level = offsets_to_T(d[None])[0] @ T_true, _level_name(deg, m)
        row = run_one(frames, T_true, T_init, config, settings)
        report.runs.append({"rig": src.rig, "camera": src.camera, "frames": names, "n_frames": len(win),
                            "level": level, "seed": seed, **row})
        report.settings["seconds"] = time.perf_counter() - t_all
        if on_run is not None:
            on_run(report)
    return report


def _loaded(cache: dict, src: BenchSource, i: int, config: BenchConfig) -> Frame:
    key = (src.rig, src.camera, i)
    if key not in cache:
        if len(cache) > 64:  # one camera's window at a time is what is reused
            cache.clear()
        cache[key] = changed_scan(src.items[i].load(), config)
    return cache[key]


def _level_name(deg: float, m: float) -> str:
    return f"±{deg:g}°/±{100 * m:g}cm"


def _config_json(config: BenchConfig) -> dict[str, Any]:
    out = dataclasses.asdict(config)
    out["levels"] = [_level_name(d, m) for d, m in config.levels]
    return out


# -------------------------------------------------------------------------------------------------- summaries
def summarize_runs(runs: list[dict[str, Any]]) -> dict[str, Any]:
    """median / p90 / worst of the rotation (deg) and translation (cm) errors, the start's medians, the median
    |error| per camera axis, how many ended worse than they started, reverted and failed counts, median seconds."""
    rot = np.array([r["rot_deg"] for r in runs])
    tr = np.array([r["trans_cm"] for r in runs])
    axes = np.abs(np.array([[r[k] for k in ("rx_deg", "ry_deg", "rz_deg", "tx_cm", "ty_cm", "tz_cm")] for r in runs]))
    return {"runs": len(runs),
            "start_rot_deg_median": float(np.median([r["start_rot_deg"] for r in runs])),
            "start_trans_cm_median": float(np.median([r["start_trans_cm"] for r in runs])),
            "rot_deg_median": float(np.median(rot)), "rot_deg_p90": float(np.percentile(rot, 90)),
            "rot_deg_max": float(rot.max()),
            "trans_cm_median": float(np.median(tr)), "trans_cm_p90": float(np.percentile(tr, 90)),
            "trans_cm_max": float(tr.max()),
            "axes_abs_median": np.median(axes, axis=0).tolist(),  # rx ry rz (deg), tx ty tz (cm)
            "worse": int(sum(r["worse"] for r in runs)), "reverted": int(sum(bool(r["reverted"]) for r in runs)),
            "failed": int(sum(r["failed"] for r in runs)),
            "seconds_median": float(np.median([r["seconds"] for r in runs])),
            "cpu_seconds_median": float(np.median([r.get("cpu_seconds", np.nan) for r in runs])),
            "seconds_max": float(max(r["seconds"] for r in runs))}


def summary_rows(runs: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """One summary per (rig, camera, n_frames, level) and, for rigs with several cameras, one over all of the rig's
    cameras after them; rigs, cameras, frame counts and levels in the order the runs came."""
    groups: dict[tuple, list[dict]] = {}
    for r in runs:
        groups.setdefault((r["rig"], r["n_frames"], r["level"], r["camera"]), []).append(r)
    out = []
    for rig, n, level in dict.fromkeys(k[:3] for k in groups):
        cams = [k for k in groups if k[:3] == (rig, n, level)]
        for key in cams:
            out.append({"rig": rig, "camera": key[3], "n_frames": n, "level": level, **summarize_runs(groups[key])})
        if len(cams) > 1:
            every = [r for key in cams for r in groups[key]]
            out.append({"rig": rig, "camera": "all", "n_frames": n, "level": level, **summarize_runs(every)})
    return out


def format_tables(report: BenchReport) -> str:
    """The summaries as a markdown table (one row per summary)."""
    head = ("| rig | camera | frames | start | runs | start median (°, cm) | rotation median / p90 / worst (°) | "
            "translation median / p90 / worst (cm) | median abs error rx ry rz (°) / tx ty tz (cm) | worse | "
            "reverted | s/run |")
    lines = [head, "|" + "---|" * 12]
    for s in report.summaries:
        ax = s["axes_abs_median"]
        lines.append(f"| {s['rig']} | {s['camera']} | {s['n_frames']} | {s['level']} | {s['runs']} | "
                     f"{s['start_rot_deg_median']:.2f}, {s['start_trans_cm_median']:.1f} | "
                     f"{s['rot_deg_median']:.2f} / {s['rot_deg_p90']:.2f} / {s['rot_deg_max']:.2f} | "
                     f"{s['trans_cm_median']:.1f} / {s['trans_cm_p90']:.1f} / {s['trans_cm_max']:.1f} | "
                     f"{ax[0]:.2f} {ax[1]:.2f} {ax[2]:.2f} / {ax[3]:.1f} {ax[4]:.1f} {ax[5]:.1f} | "
                     f"{s['worse']} | {s['reverted']} | {s['seconds_median']:.1f} |")
    return "\n".join(lines)


def format_spread(report: BenchReport, rot_deg: float = 0.5, trans_cm: float = 5.0) -> str:
    """Per rig and camera, with restarts: the median restart spread per camera axis against the median |error|, how
    often an axis's |error| is within 2x its spread, and in how many runs the spread flags a loose axis (calibrate's
    note), split by whether the run ended off (> rot_deg or > trans_cm) or within (markdown)."""
    head = ("| rig | camera | runs | median spread rx ry rz (°) / tx ty tz (cm) | median abs error | abs error <= 2x "
            f"spread (rot, trans axes) | runs off (> {rot_deg:g}° or > {trans_cm:g} cm): flagged | runs within: "
            "flagged |")
    lines = [head, "|" + "---|" * 8]
    groups: dict[tuple[str, str], list[dict]] = {}
    for r in report.runs:
        if "spread" in r:
            groups.setdefault((r["rig"], r["camera"]), []).append(r)
    for (rig, camera), rows in groups.items():
        S = np.array([r["spread"] for r in rows])
        E = np.abs(np.array([[r[k] for k in ("rx_deg", "ry_deg", "rz_deg", "tx_cm", "ty_cm", "tz_cm")]
                             for r in rows]))
        s, e, within = np.median(S, axis=0), np.median(E, axis=0), E <= 2.0 * S
        off = np.array([r["rot_deg"] > rot_deg or r["trans_cm"] > trans_cm for r in rows])
        flagged = np.array([bool(r.get("loose_axes")) for r in rows])
        lines.append(f"| {rig} | {camera} | {len(rows)} | {s[0]:.2f} {s[1]:.2f} {s[2]:.2f} / {s[3]:.1f} {s[4]:.1f} "
                     f"{s[5]:.1f} | {e[0]:.2f} {e[1]:.2f} {e[2]:.2f} / {e[3]:.1f} {e[4]:.1f} {e[5]:.1f} | "
                     f"{100 * within[:, :3].mean():.0f}%, {100 * within[:, 3:].mean():.0f}% | "
                     f"{int(off.sum())}: {int((off & flagged).sum())} | {int((~off).sum())}: "
                     f"{int((~off & flagged).sum())} |")
    return "\n".join(lines)


def runs_csv(runs: list[dict[str, Any]]) -> str:
    return rows_to_csv(runs, CSV_FIELDS, 6)


def write_report(report: BenchReport, out: str | Path) -> list[Path]:
    """DIR/calib_bench.json (settings, summaries, runs), .csv (one row per run) and .md (the tables), atomically."""
    out = Path(out)
    body = format_tables(report)
    spread = format_spread(report)
    if spread.count("\n") > 1:
        body += "\n\n" + spread
    return [atomic_write_text(out / "calib_bench.json", json.dumps(report.to_json(), indent=1, allow_nan=True) + "\n"),
            atomic_write_text(out / "calib_bench.csv", runs_csv(report.runs)),
            atomic_write_text(out / "calib_bench.md", body + "\n")]
