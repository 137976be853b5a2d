"""Datasets and single frames from the simulator: scene + rig + sensors, in one process or many.

Determinism: sequence s of a dataset with seed S is built from a generator seeded by (S, s); frame f's sensor noise
from (S, s, f). Every frame is rendered by the same function whether it runs in the main process or a worker, so the
output bytes do not depend on ``workers``.
"""

from __future__ import annotations

import multiprocessing as mp
import resource
import sys
import time
from collections import OrderedDict
from dataclasses import dataclass
from pathlib import Path
from typing import NamedTuple

import cv2
import numpy as np

import calib_app.synth.kitti_layout as kitti_layout
from calib_app.errors import InputError
from calib_app.geometry.camera import PinholeCamera
from calib_app.geometry.se3 import invert
from calib_app.io.atomic import atomic_write_text
from calib_app.synth.camera_render import render_image
from calib_app.synth.lidar import LidarScan, simulate_scan
from calib_app.synth.scene import LAYOUTS, Scene, build_scene
from calib_app.synth.sensors import LidarSpec, Rig, make_rig, resolve_camera, resolve_lidar
from calib_app.synth.tracer import Tracer

MAX_SEQUENCES = 100  # two-digit KITTI sequence names
MAX_FRAMES = 5000  # a sequence's scene spans its whole drive (up to ~5.5 km); KITTI's longest has 4661 frames


@dataclass(frozen=True, eq=False)
class SynthFrame:
    """One simulated frame.

    scan: LiDAR returns in the LiDAR frame; image: (H, W, 3) uint8 RGB of camera 2; depth: (H, W) float32 z (m);
    camera: camera 2's intrinsics; T_cam_lidar: (4, 4) LiDAR -> camera 2 (the ground truth, as calib.txt implies);
    T_world_lidar: (4, 4); time: seconds since the sequence's first frame.
    """

    scan: LidarScan
    image: np.ndarray
    depth: np.ndarray
    camera: PinholeCamera
    T_cam_lidar: np.ndarray
    T_world_lidar: np.ndarray
    time: float


class DemoFrame(NamedTuple):
    """points (N, 3) float32 LiDAR frame; intensity (N,) float32 in [0, 1]; image (H, W, 3) uint8 RGB;
    camera; T_cam_lidar (4, 4) true LiDAR -> camera."""

    points: np.ndarray
    intensity: np.ndarray
    image: np.ndarray
    camera: PinholeCamera
    T_cam_lidar: np.ndarray


def sequence_seed(seed: int, sequence: int) -> int:
    """The scene seed of one sequence of a dataset."""
    return int(np.random.SeedSequence([int(seed), int(sequence)]).generate_state(1)[0])


class SequenceSim:
    """One sequence: its scene, rig and ray caster (built once), and ``render(frame)``."""

    def __init__(self, seed: int, sequence: int, n_frames: int, lidar: str | LidarSpec = "hdl64",
                 camera: str | PinholeCamera = "kitti", layout: str | None = None, shadows: bool = True):
        self.seed, self.sequence = int(seed), int(sequence)
        self.lidar = resolve_lidar(lidar)
        self.camera = resolve_camera(camera)
        self.shadows = shadows
        self.scene: Scene = build_scene(sequence_seed(seed, sequence), n_frames, layout)
        self.rig: Rig = make_rig(np.random.default_rng([self.seed, self.sequence, 1]), self.camera.K)
        self._tracer: Tracer | None = None

    @property
    def n_frames(self) -> int:
        return int(self.scene.times.shape[0])

    @property
    def tracer(self) -> Tracer:
        if self._tracer is None:
            self._tracer = Tracer(self.scene.static)
        return self._tracer

    def T_cam0first_cam0(self) -> np.ndarray:
        """KITTI poses (M, 4, 4): camera 0 at frame k in camera 0's frame at frame 0."""
        T_lidar_cam0 = invert(self.rig.T_cam0_lidar)
        T_world_cam0 = self.scene.T_world_lidar @ T_lidar_cam0  # (M, 4, 4)
        T = invert(T_world_cam0[0]) @ T_world_cam0
        T[0] = np.eye(4)  # exactly, as KITTI writes it (not identity up to round-off)
        return T

    def render(self, frame: int) -> SynthFrame:
        if not 0 <= frame < self.n_frames:
            raise ValueError(f"frame must be in [0, {self.n_frames}), got {frame}")
        t = float(self.scene.times[frame])
        tracer = self.tracer.with_dynamic(self.scene.dynamic_at(t))
        T_world_lidar = self.scene.T_world_lidar[frame]
        scan = simulate_scan(tracer, T_world_lidar, self.lidar,
                             np.random.default_rng([self.seed, self.sequence, frame, 2]))
        T_cam_lidar = self.rig.T_cam_lidar(2)
        T_world_cam = T_world_lidar @ invert(T_cam_lidar)
        shot = render_image(tracer, T_world_cam, self.camera, self.scene.lighting, self.scene.texture_offset,
                            np.random.default_rng([self.seed, self.sequence, frame, 3]), shadows=self.shadows)
        return SynthFrame(scan, shot.image, shot.depth, self.camera, T_cam_lidar, T_world_lidar, t)

    def write_sequence_files(self, root: Path) -> None:
        """calib.txt, times.txt and poses/XX.txt of this sequence."""
        seq_dir = kitti_layout.sequence_dir(root, self.sequence)
        kitti_layout.write_calib(seq_dir, {i: self.rig.P(i) for i in range(4)}, self.rig.T_cam0_lidar)
        kitti_layout.write_times(seq_dir, self.scene.times)
        kitti_layout.write_poses(root, self.sequence, self.T_cam0first_cam0())

    def write_frame(self, root: Path, frame: int) -> int:
        """Render and write velodyne/NNNNNN.bin and image_2/NNNNNN.png; returns the number of points."""
        f = self.render(frame)
        seq_dir = kitti_layout.sequence_dir(root, self.sequence)
        kitti_layout.write_velodyne(seq_dir, frame, f.scan.to_kitti_bin())
        kitti_layout.write_image(seq_dir, frame, f.image)
        return int(f.scan.points.shape[0])


def make_demo_frame(seed: int = 0, lidar: str | LidarSpec = "hdl64", camera: str | PinholeCamera = "kitti",
                    layout: str | None = None, frame: int = 0) -> DemoFrame:
    """One synthetic frame with its true extrinsic, e.g. for the demo: (points, intensity, image, camera,
    T_cam_lidar)."""
    sim = SequenceSim(seed, 0, frame + 1, lidar, camera, layout)
    f = sim.render(frame)
    return DemoFrame(f.scan.points, f.scan.intensity, f.image, f.camera, f.T_cam_lidar)


@dataclass(frozen=True)
class DatasetSummary:
    root: str
    sequences: int
    frames_per_sequence: int
    frames: int
    points: int
    seconds: float
    workers: int
    cpu_seconds: float  # CPU time spent generating: this process plus the workers' frame tasks (user + system)

    @property
    def frames_per_s(self) -> float:
        return self.frames / self.seconds if self.seconds > 0 else float("inf")

    @property
    def frames_per_cpu_s(self) -> float:
        """Frames per CPU-second: the speed per core, unaffected by other load on a shared machine."""
        return self.frames / self.cpu_seconds if self.cpu_seconds > 0 else float("inf")


def _cpu_seconds() -> float:
    own = resource.getrusage(resource.RUSAGE_SELF)
    return own.ru_utime + own.ru_stime


# ------------------------------------------------------------------------------------------------- workers
_SIM_CACHE: "OrderedDict[tuple, SequenceSim]" = OrderedDict()


def _sim_key(seed, sequence, n_frames, lidar: LidarSpec, camera: PinholeCamera, layout, shadows) -> tuple:
    return (seed, sequence, n_frames, lidar.name, lidar.elevations_deg.tobytes(), lidar.n_columns, lidar.max_range_m,
            lidar.min_range_m, lidar.range_sigma_m, lidar.dropout, camera.width, camera.height, camera.K.tobytes(),
            layout, shadows)


def _cached_sim(seed, sequence, n_frames, lidar, camera, layout, shadows) -> SequenceSim:
    key = _sim_key(seed, sequence, n_frames, lidar, camera, layout, shadows)
    sim = _SIM_CACHE.get(key)
    if sim is None:
        sim = SequenceSim(seed, sequence, n_frames, lidar, camera, layout, shadows)
        _SIM_CACHE[key] = sim
        while len(_SIM_CACHE) > 2:
            _SIM_CACHE.popitem(last=False)
    return sim


def _frame_task(task: tuple) -> tuple[int, int, int, float]:
    """Render and write one frame; returns (sequence, frame, points, CPU seconds spent)."""
    root, seed, sequence, n_frames, lidar, camera, layout, shadows, frame = task
    c0 = time.process_time()
    sim = _cached_sim(seed, sequence, n_frames, lidar, camera, layout, shadows)
    n = sim.write_frame(Path(root), frame)
    return sequence, frame, n, time.process_time() - c0


def _init_worker() -> None:
    cv2.setNumThreads(1)  # one worker = one core


def _pool_context() -> mp.context.BaseContext:
    """Workers forked from a clean single-threaded server that has imported the simulator once (cheaper than
    spawn's per-worker imports; safer than forking this possibly multi-threaded process). Spawn where forkserver
    does not exist (Windows)."""
    if "forkserver" not in mp.get_all_start_methods():
        return mp.get_context("spawn")
    ctx = mp.get_context("forkserver")
    ctx.set_forkserver_preload(["calib_app.synth.generate"])
    return ctx


def check_output_dir(out: str | Path) -> Path:
    """The dataset folder must not exist yet, or be an empty folder (never overwrite a dataset)."""
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise InputError(out, "exists and is not a folder (--out must be a new or empty folder)")
    if out.is_dir() and any(out.iterdir()):
        raise InputError(out, "folder is not empty; give a new or empty folder for the dataset")
    return out


def generate_dataset(out: str | Path, sequences: int = 1, frames_per_sequence: int = 10, seed: int = 0,
                     lidar: str | LidarSpec = "hdl64", camera: str | PinholeCamera = "kitti", workers: int = 1,
                     layout: str | None = None, progress: bool = True, shadows: bool = True) -> DatasetSummary:
    """Write a KITTI Odometry-layout dataset to ``out`` (a new or empty folder); see kitti_layout for the files.

    Raises InputError for bad arguments. The same arguments give byte-identical files whatever ``workers`` is.
    """
    if not isinstance(sequences, (int, np.integer)) or not 1 <= sequences <= MAX_SEQUENCES:
        raise InputError(None, f"--sequences must be an integer in 1..{MAX_SEQUENCES}, got {sequences}")
    if not isinstance(frames_per_sequence, (int, np.integer)) or not 1 <= frames_per_sequence <= MAX_FRAMES:
        raise InputError(None, f"--frames-per-sequence must be an integer in 1..{MAX_FRAMES}, "
                               f"got {frames_per_sequence}")
    if not isinstance(seed, (int, np.integer)) or seed < 0:
        raise InputError(None, f"--seed must be an integer >= 0, got {seed}")
    if not isinstance(workers, (int, np.integer)) or workers < 1:
        raise InputError(None, f"--workers must be an integer >= 1, got {workers}")
    if layout is not None and layout not in LAYOUTS:
        raise InputError(None, f"layout must be one of {', '.join(LAYOUTS)}, got {layout!r}")
    try:
        lidar_spec, cam = resolve_lidar(lidar), resolve_camera(camera)
    except ValueError as e:
        raise InputError(None, str(e)) from None
    root = check_output_dir(out)
    root.mkdir(parents=True, exist_ok=True)
    from tqdm import tqdm

    t0, cpu0 = time.perf_counter(), _cpu_seconds()
    meta = ["generator: calib_app.synth", f"seed: {int(seed)}", f"sequences: {int(sequences)}",
            f"frames_per_sequence: {int(frames_per_sequence)}", f"lidar: {lidar_spec.name}",
            f"camera: {cam.width}x{cam.height} fx={cam.fx:g}", "layouts:"]
    for s in range(sequences):
        sim = _cached_sim(int(seed), s, int(frames_per_sequence), lidar_spec, cam, layout, shadows)
        sim.write_sequence_files(root)
        meta.append(f"  '{kitti_layout.sequence_name(s)}': {sim.scene.layout}")
    atomic_write_text(root / "synth.yaml", "\n".join(meta) + "\n")
    tasks = [(str(root), int(seed), s, int(frames_per_sequence), lidar_spec, cam, layout, shadows, f)
             for s in range(sequences) for f in range(frames_per_sequence)]
    n_points, worker_cpu = 0, 0.0
    bar = tqdm(total=len(tasks), desc="synth", unit="frame", file=sys.stderr, disable=not progress)
    try:
        if workers == 1:
            for task in tasks:
                n_points += _frame_task(task)[2]
                bar.update(1)
        else:
            with _pool_context().Pool(min(workers, len(tasks)), initializer=_init_worker) as pool:
                for _, _, n, cpu in pool.imap_unordered(_frame_task, tasks, chunksize=1):
                    n_points += n
                    worker_cpu += cpu
                    bar.update(1)
    finally:
        bar.close()
    return DatasetSummary(str(root), int(sequences), int(frames_per_sequence), len(tasks), n_points,
                          time.perf_counter() - t0, int(workers), _cpu_seconds() - cpu0 + worker_cpu)
