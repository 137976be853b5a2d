"""The calibrate job: files -> Frame -> scorer(s) -> pose retrieval -> calibration YAML, trace and a JSON result.

Stages (``plan_stages``), each one ``calib_app.retrieval.retrieve`` run with one scorer and one schedule:

    method     no initial guess (--init absent)             with an initial guess
    learned    learned, paper schedule (global)             learned, fine schedule (6-DoF)
    edge       edge, paper schedule                         edge, fine schedule (+ refine)
    distance   distance, paper schedule                     distance, fine schedule
    auto       learned paper (edge paper when no            edge fine (+ refine)
               checkpoint is found), then edge fine (+ refine)

Without an initial guess the search starts from ``T_CAM_LIDAR_AXES``: the camera looking along the LiDAR's +x axis
with LiDAR z up (camera y down) and both at the same place; the paper schedule then searches the full circle of yaw
and +-10 m on the ground plane, as MaFreeI2P does. "+ refine": when ``calib_app.edges.refine`` exists (its
``refine_point_to_line``: robust point-to-line LM on LiDAR outlines vs image edges), it follows an edge fine stage
(the training-free method is grid + LM: the edge scorer's own schedule leaves translation to it). The edge stage's
default schedule is ``calib_app.edges.scorer.fine_schedule()`` when that module
offers one (the scorer's own coarse-to-fine plan), else the engine's ``fine``.

Inputs per scorer (one Frame each, all in the LiDAR frame so that every stage searches T_cam_lidar directly):
    edge       the whole scan and the full image with the camera as read; a distorted camera is passed as is (the
               edge scorer projects with the distortion model).
    learned,   the checkpoint's protocol view: the image undistorted with cv2 (same K), resized and centre-cropped
    distance   as the network was trained (train_config.data: e.g. x0.25 and 80x256), the scan voxelised and sampled
               to ``num_points``. The network sees the points in the stage's start camera frame (``p = T_start @
               p_lidar``, as in the ``paper``/``calib`` protocols; a fine stage also levels them on their fitted
               ground), the engine projects the LiDAR-frame points.
The guard: after the last stage the result is scored against its reference pose with the last stage's scorer at its
last level; the reference is kept (and ``reverted`` set) if it scores better, so a run never ends worse, in the
scorer's terms, than it started. The reference is the starting pose, except after a global stage: there it is the
global stage's result (the fine stages' start; the global stage's own guard already compared it with the start in
its scorer's terms). The edge scorer rates poses on the outline points visible from the reference pose, so a
start 90 deg away would be judged on points the result does not even see. After a global stage the fine stages
must also stay within ``GLOBAL_TRUST_ROT_DEG`` of its rotation, else its result is kept (``guard_note`` says why).
"""

from __future__ import annotations

import dataclasses
import json
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Sequence

import numpy as np

from calib_app.errors import InputError
from calib_app.geometry.camera import PinholeCamera

METHODS = ("learned", "edge", "distance", "auto")
SEARCHES = ("fine", "wide")  # the stages alone, or the wide-basin edge search before the edge fine stage
GLOBAL_HYPOTHESES = 3  # paths a global (paper-schedule) stage follows from its first iteration (solver.retrieve)
GLOBAL_TAIL_RESTARTS = 6  # reruns of a global stage's last levels averaged into its result (tail_consensus)
GLOBAL_TAIL_VIEWS = 2  # image phase views those reruns spread over (phase_views.py; README model section)
# After a global stage the fine stages may turn the camera at most this far from its result: the global rotation
# error is within 4 deg on 98% of the successful selection-set pairs (seed 2 + sel2, 3 hypotheses; p95 / p99: run r,
# shipped when this was set, 2.4 / 5.2 deg; run s 2.7 / 5.5; run w, 100% within 4 deg, 2.3 / 3.3); an edge result
# further away has locked onto other outlines (README section calibrate).
GLOBAL_TRUST_ROT_DEG = 4.0
FEATURE_SCORERS = ("learned", "distance")  # scorers that need the network's features (a checkpoint)
SHIPPED_CHECKPOINT = Path(__file__).resolve().parents[1] / "static" / "checkpoints" / "mafree_small_synth.pt"

# LiDAR (x forward, y left, z up) -> camera (x right, y down, z forward) at the same origin: the global search's start.
T_CAM_LIDAR_AXES = np.array([[0.0, -1.0, 0.0, 0.0],
                             [0.0, 0.0, -1.0, 0.0],
                             [1.0, 0.0, 0.0, 0.0],
                             [0.0, 0.0, 0.0, 1.0]])

Progress = Callable[[int, int], None]


class CalibrationFailed(Exception):
    """The task itself failed (exit code 1): e.g. every candidate of every iteration scored the same (no signal)."""


# ---------------------------------------------------------------------------------------------------------- inputs
@dataclass(frozen=True, eq=False)
class CalibrationInputs:
    """What ``calibrate`` reads: cloud (io.clouds.Cloud), image (H, W, 3) uint8 RGB, camera, T_init (4, 4) or None,
    paths {role: path}."""

    cloud: Any
    image: np.ndarray
    camera: PinholeCamera
    T_init: np.ndarray | None
    paths: dict[str, str]

    def frame(self):
        from calib_app.retrieval.frames import Frame

        return Frame(points=self.cloud.points, image=self.image, camera=self.camera, intensity=self.cloud.intensity,
                     ring=self.cloud.ring)


def load_inputs(cloud: str | Path, image: str | Path, intrinsics: str | Path,
                init: str | Path | None = None) -> CalibrationInputs:
    """Read and cross-check the input files; InputError (naming the file) on any problem."""
    from calib_app.io.clouds import read_cloud
    from calib_app.io.extrinsics import read_extrinsic
    from calib_app.io.images import read_image
    from calib_app.io.intrinsics import check_image_matches, read_intrinsics

    c = read_cloud(cloud)
    img = read_image(image)
    h, w = img.shape[:2]
    camera = read_intrinsics(intrinsics, image_size=(w, h))
    check_image_matches(camera, img, image, intrinsics)
    T_init = None if init is None else read_extrinsic(init)
    paths = {"cloud": str(cloud), "image": str(image), "intrinsics": str(intrinsics)}
    if init is not None:
        paths["init"] = str(init)
    return CalibrationInputs(c, img, camera, T_init, paths)


# ----------------------------------------------------------------------------------------------------------- model
@dataclass(frozen=True, eq=False)
class LearnedModel:
    """A loaded MaFreeI2P network and the protocol view it was trained on (``data``: a ProtocolConfig)."""

    model: Any
    data: Any
    path: str


def default_checkpoint() -> Path | None:
    """The shipped checkpoint (static/checkpoints/mafree_small_synth.pt) when present."""
    return SHIPPED_CHECKPOINT if SHIPPED_CHECKPOINT.is_file() else None


def load_learned_model(path: str | Path) -> LearnedModel:
    """Load a checkpoint (torch.load weights_only=True); InputError when it is missing or unreadable."""
    from calib_app.data.protocol import ProtocolConfig, protocol_config
    from calib_app.mafree.model.mafree import load_model, read_checkpoint

    path = Path(path)
    ckpt = read_checkpoint(path)  # InputError for missing / foreign / non-weights_only files
    model = load_model(path)
    data = (ckpt.get("train_config") or {}).get("data")
    cfg = ProtocolConfig.from_dict(data, f"{path}:train_config.data") if data else protocol_config("paper", "small")
    return LearnedModel(model, cfg, str(path))


def resolve_checkpoint(method: str, checkpoint: str | Path | None, has_init: bool) -> Path | None:
    """The checkpoint a run will use: the one given, else the shipped one when the plan wants the network.

    InputError when ``method`` needs the network (learned, distance) and no checkpoint exists."""
    if checkpoint is not None:
        return Path(checkpoint)
    if method in FEATURE_SCORERS:
        found = default_checkpoint()
        if found is None:
            raise InputError(None, f"--method {method} needs a model checkpoint: pass --checkpoint FILE (the shipped "
                                   f"{SHIPPED_CHECKPOINT.relative_to(SHIPPED_CHECKPOINT.parents[2])} is missing)")
        return found
    if method == "auto" and not has_init:
        return default_checkpoint()
    return None


# ----------------------------------------------------------------------------------------------------------- plans
@dataclass(frozen=True)
class Stage:
    """One retrieval run: the scorer's name (learned, edge, distance), its schedule and its role (global, fine)."""

    scorer: str
    schedule: Any  # calib_app.retrieval.Schedule
    role: str


def plan_stages(method: str, has_init: bool, has_model: bool, schedule: Any = None) -> list[Stage]:
    """The stages of a run (see the module docstring). ``schedule`` (a Schedule, name or path) replaces the
    schedule of a single-stage method, and of the fine stage of ``auto``."""
    from calib_app.retrieval.schedule import load_schedule

    if method not in METHODS:
        raise InputError(None, f"unknown --method {method!r}; expected one of {', '.join(METHODS)}")
    if method in FEATURE_SCORERS and not has_model:
        raise InputError(None, f"--method {method} needs a model checkpoint (--checkpoint FILE)")
    custom = None if schedule is None else load_schedule(schedule)
    if method != "auto":
        role = "fine" if has_init else "global"
        return [Stage(method, custom or (default_fine_schedule(method) if has_init else load_schedule("paper")), role)]
    fine = Stage("edge", custom or default_fine_schedule("edge"), "fine")
    if has_init:
        return [fine]
    return [Stage("learned" if has_model else "edge", load_schedule("paper"), "global"), fine]


def default_fine_schedule(scorer: str):
    """The fine stage's schedule for ``scorer``: the edge method's own plan (``edges.scorer.fine_schedule()``) for
    ``edge``, else the engine's ``fine``."""
    from calib_app.edges.scorer import fine_schedule as edge_fine_schedule
    from calib_app.retrieval.schedule import load_schedule

    return load_schedule(edge_fine_schedule() if scorer == "edge" else "fine")


# ----------------------------------------------------------------------------------------------------- scorer views
def undistorted_image(image: np.ndarray, camera: PinholeCamera) -> tuple[np.ndarray, PinholeCamera]:
    """The image undistorted with cv2 keeping K (plumb_bob: cv2.undistort; equidistant: cv2.fisheye), and its
    pinhole camera; an undistorted camera is returned as is."""
    if not camera.is_distorted:
        return image, camera
    import cv2

    if camera.distortion_model == "equidistant":
        out = cv2.fisheye.undistortImage(image, camera.K, camera.dist.reshape(4, 1), Knew=camera.K)
    else:
        out = cv2.undistort(image, camera.K, camera.opencv_dist())
    return np.ascontiguousarray(out), camera.undistorted()


def learned_frame(frame, data, seed: int = 0):
    """The network's view of a raw Frame (LiDAR frame, full image): undistorted, resized by ``data.resize`` (or by
    the smallest factor that still covers the crop, when that is larger) and centre-cropped to ``data.crop``; the
    scan voxelised (``data.voxel_size``) and sampled to ``data.num_points`` with a generator seeded by ``seed``.
    Points stay in the LiDAR frame."""
    from calib_app.data.protocol import resize_crop, sample_fixed, voxel_downsample
    from calib_app.retrieval.frames import Frame

    img, cam = undistorted_image(frame.image, frame.camera)
    ch, cw = data.crop
    # the trained scale, or the smallest one whose image still covers the crop (images smaller than KITTI's)
    scale = max(float(data.resize), cw / cam.width, ch / cam.height)
    img, cam = resize_crop(img, cam, scale, (ch, cw), None)
    pts, inten = voxel_downsample(frame.points, frame.intensity, data.voxel_size)
    keep = sample_fixed(len(pts), data.num_points, np.random.default_rng(seed))
    return Frame(points=pts[keep], image=img, camera=cam, intensity=inten[keep])


class PointsInStartFrame:
    """Backbone adapter: the engine passes LiDAR-frame points, the network gets ``T_start @ p`` (the camera frame of
    the stage's start pose, the frame it was trained in). F3d keeps the point order, so nothing else changes.

    ``level``: also turn the points so that their fitted ground is level (``geometry.ground.level_rotation``). The
    network saw only clouds turned about camera y; a start guess tilted by a few degrees (a calibration ``--init``)
    moves heights by metres at range and its features with them (README section model, learned refinement). The
    rotation changes what the network reads, not where the engine projects the points."""

    def __init__(self, features: Callable, T_start_lidar: np.ndarray, level: bool = False):
        self.features = features
        self.T = np.asarray(T_start_lidar, dtype=np.float64)
        self.level = bool(level)

    def __call__(self, image, points):
        import torch

        T = torch.as_tensor(self.T)
        p = points.to(torch.float64) @ T[:3, :3].T + T[:3, 3]  # (N, 3) in the start camera frame
        if self.level:
            from calib_app.geometry.ground import level_rotation

            R = level_rotation(p.detach().cpu().numpy())  # (3, 3)
            p = p @ torch.as_tensor(R, dtype=p.dtype, device=p.device).T
        return self.features(image, p.to(torch.float32))


def make_scorer(name: str, model: LearnedModel | None, T_start: np.ndarray, cost_volume: Any = None,
                features: dict | None = None, level: bool = False):
    """A scorer for one stage. ``features`` (precomputed F2d/F3d/y2d/y3d) skips the network (used by ablations);
    ``level``: the network reads the start-frame points levelled (``PointsInStartFrame``; fine stages)."""
    from calib_app.mafree.cost_volume import CostVolumeConfig
    from calib_app.mafree.scorers import FixedFeatures
    from calib_app.retrieval.scorers import build_scorer

    if name not in FEATURE_SCORERS:
        return build_scorer(name)
    if model is None and features is None:
        raise InputError(None, f"the {name} scorer needs a model checkpoint")
    backbone = (FixedFeatures(**features) if features is not None
                else PointsInStartFrame(model.model.features, T_start, level=level))
    config = cost_volume or CostVolumeConfig()
    if name == "learned":
        return build_scorer("learned", backbone=backbone, similarity=model.model.similarity, config=config)
    return build_scorer("distance", backbone=backbone, config=config)


# ------------------------------------------------------------------------------------------------------------ result
@dataclass
class StageRun:
    """One executed stage: its plan, trace and wall time (seconds, preparation included)."""

    stage: Stage
    trace: Any
    seconds: float


@dataclass
class CalibrationResult:
    """The outcome of ``calibrate_frame``.

    T_cam_lidar: (4, 4) the result; T_start: where the search started (T_init or T_CAM_LIDAR_AXES); T_init: the
    given guess or None; score / start_score: the last stage's scores of T_cam_lidar and of the guard's reference
    (T_start; after a global stage its result, T_guard) at its last level; reverted: True when the reference was
    kept because it scored better (found_score: the score of what the search had found); stages: what ran;
    timings: seconds.
    """

    T_cam_lidar: np.ndarray
    T_start: np.ndarray
    T_init: np.ndarray | None
    score: float
    start_score: float
    reverted: bool
    stages: list[StageRun]
    timings: dict[str, float] = field(default_factory=dict)
    T_gt: np.ndarray | None = None
    found_score: float = float("nan")
    refine: dict | None = None
    wide: dict | None = None  # the wide-basin search's summary (search="wide"), see calib_app.edges.wide
    T_guard: np.ndarray | None = None  # the guard's reference pose (None = T_start)
    guard_note: str = ""  # why the reference was kept, when the scores were not the reason
    ego_speed_mps: float | list = 0.0  # the forward speed the cloud was de-skewed for (retrieval.deskew); per frame
    ego_speed_scores: dict | None = None  # with several speeds tried: {speed: edge score of its result}
    start_choice: dict | None = None  # auto without a guess: which path was kept (``keep_better_start``)
    heading_choice: dict | None = None  # auto's global path or that camera turned round (``keep_better_heading``)
    repeatability: dict | None = None  # the edge plan restarted near the result: spread, kept end (apply_restarts)
    note: str = ""  # for the user, e.g. Repeatability.note()
    edge_state: tuple | None = field(default=None, repr=False)  # (EdgeScorer, prepared) of the last edge stage

    @property
    def method(self) -> str:
        """e.g. ``mafreei2p-edge`` or ``mafreei2p-learned+wide+edge+refine`` (the calibration YAML's method): the
        stages in run order, ``wide`` just before the edge fine stage it fed."""
        names = []
        for s in self.stages:
            if self.wide and s.stage.scorer == "edge" and s.stage.role == "fine" and "wide" not in names:
                names.append("wide")
            names.append(s.stage.scorer)
        return "mafreei2p-" + "+".join(names + (["refine"] if self.refine else []))

    @property
    def iterations(self) -> int:
        return int(sum(s.trace.n_iterations for s in self.stages))

    def iteration_poses(self) -> np.ndarray:
        """(K, 4, 4): the pose chosen after each retrieval iteration, stages chained (the seed's Table 3 rows)."""
        Ts = [it.T_chosen for s in self.stages for it in s.trace.iterations]
        return np.stack(Ts) if Ts else np.zeros((0, 4, 4))

    def stage_summary(self) -> list[dict]:
        from calib_app.retrieval.tail_consensus import end_spread

        out, first = [], 0
        for s in self.stages:
            n = s.trace.n_iterations
            out.append({"scorer": s.stage.scorer, "role": s.stage.role, "schedule": s.stage.schedule.name,
                        "iterations": [first, first + n], "seconds": s.seconds, "guard": dict(s.trace.guard)})
            if s.trace.hypotheses:
                out[-1]["hypotheses"] = s.trace.hypotheses_json()
            if s.trace.consensus:
                out[-1]["tail_restarts"] = s.trace.consensus["restarts"]
                out[-1]["tail_from_level"] = s.trace.consensus["from_level"]
                out[-1]["tail_views"] = int(s.trace.consensus.get("views", 1))
                out[-1]["tail_spread_m"] = end_spread(np.asarray(s.trace.consensus["ends"]))  # RMS about the mean
            first += n
        return out

    def merged_trace(self):
        """All retrieval stages as one Trace (schedule levels and iterations concatenated, e.g. ``paper+fine``);
        its guard is the whole run's (init_score = T_start's score, final_score = the result's)."""
        from calib_app.retrieval.schedule import Schedule
        from calib_app.retrieval.trace import Trace

        runs = self.stages
        if len(runs) == 1 and not self.reverted and np.array_equal(runs[0].trace.T_final, self.T_cam_lidar):
            return runs[0].trace
        levels, iterations = [], []
        for s in runs:
            levels.extend(s.trace.schedule.levels)
            iterations.extend(dataclasses.replace(it, index=len(iterations) + k)
                              for k, it in enumerate(s.trace.iterations))
        schedule = Schedule(name="+".join(s.trace.schedule.name for s in runs), levels=tuple(levels))
        return Trace(method="+".join(s.trace.method for s in runs), schedule=schedule, T_init=self.T_start.copy(),
                     T_final=self.T_cam_lidar.copy(), iterations=iterations, T_gt=self.T_gt,
                     guard={"init_score": self.start_score, "final_score": self.score, "reverted": self.reverted},
                     t_prepare_s=float(sum(s.trace.t_prepare_s for s in runs)),
                     hypotheses=list(runs[0].trace.hypotheses),  # seeds index the first stage's iteration 0
                     consensus=dict(runs[0].trace.consensus))  # only a global (first) stage has a tail

    def to_json(self, paths: dict[str, Any] | None = None) -> dict:
        from calib_app.io.calibration import path_text

        return {"T_cam_lidar": self.T_cam_lidar.tolist(), "score": self.score, "method": self.method,
                "iterations": self.iterations, "reverted": self.reverted, "start_score": self.start_score,
                "found_score": self.found_score,
                "T_start": self.T_start.tolist(), "T_init": None if self.T_init is None else self.T_init.tolist(),
                "T_guard": None if self.T_guard is None else self.T_guard.tolist(), "guard_note": self.guard_note,
                "stages": self.stage_summary(), "refine": self.refine, "timings": dict(self.timings),
                "wide": self.wide, "ego_speed_mps": self.ego_speed_mps, "ego_speed_scores": self.ego_speed_scores,
                "start_choice": self.start_choice, "heading_choice": self.heading_choice,
                "repeatability": self.repeatability, "note": self.note,
                "paths": {k: None if v is None else path_text(v) for k, v in (paths or {}).items()}}


# --------------------------------------------------------------------------------------------------------- running
def search_level(schedule: Any, k: int, T_center: np.ndarray | None = None):
    """The engine's SearchLevel of level k of ``schedule`` around T_center (what scale-aware scorers are told)."""

    from calib_app.retrieval.scorers import SearchLevel

    lv = schedule.levels[k]
    return SearchLevel(iteration=k, n_iterations=schedule.n_iterations, rot_range_deg=lv.rot_range_deg,
                       rot_step_deg=lv.rot_step_deg, trans_range_m=lv.trans_range_m, trans_step_m=lv.trans_step_m,
                       T_center=None if T_center is None else np.asarray(T_center, dtype=np.float64))


def default_search(method: str, has_init: bool) -> str:
    """``wide`` for ``auto`` without an initial guess, else ``fine``.

    The learned global stage ends ~0.6 m and ~1 deg off (README model section), outside the edge fine plan's
    few-cm basin but inside the wide search's grid (``wide.after_global_config``, +-0.825 m after a global stage);
    measured in README section calibrate (synthetic test set, run w: median 5.6 cm; the global stage alone 62 cm).
    With --init the guess is the user's, so the fast plan stays the default."""
    return "wide" if method == "auto" and not has_init else "fine"


def check_search(search: str | None, has_init: bool, method: str) -> str:
    """The run's search (None: ``default_search``); InputError unless it fits the run: ``wide`` runs the edge
    scorer's wide-basin search just before an edge fine stage, so it needs a plan with one: --method edge or auto
    with --init, or auto without (after its global stage)."""
    if search is None:
        return default_search(method, has_init)
    if search not in SEARCHES:
        raise InputError(None, f"unknown --search {search!r}; expected one of {', '.join(SEARCHES)}")
    if search == "wide" and not (method == "auto" or (has_init and method == "edge")):
        raise InputError(None, "--search wide refines a rough pose with the edge scorer before its fine stage: it "
                               "needs --method auto, or --method edge with --init")
    return search


def check_tail_restarts(restarts: int, from_level: int | None = None, views: int = GLOBAL_TAIL_VIEWS):
    """A TailConfig with ``restarts`` reruns of the levels from index ``from_level`` on (None: TailConfig's
    default), spread over ``views`` image phase views -- None for 0 restarts; InputError unless restarts >= 0,
    from_level >= 1 and views is 1, 2 or 4."""
    from calib_app.retrieval.tail_consensus import TailConfig

    if int(restarts) < 0:
        raise InputError("--tail-restarts", f"must be >= 0, got {restarts}")
    if from_level is not None and int(from_level) < 1:
        raise InputError("--tail-from-level", f"must be >= 1 (level 0 is the global first look), got {from_level}")
    if int(views) not in (1, 2, 4):
        raise InputError("--tail-views", f"must be 1, 2 or 4, got {views}")
    level = TailConfig.from_level if from_level is None else int(from_level)
    return TailConfig(restarts=int(restarts), from_level=level, views=int(views)) if int(restarts) else None


def check_hypotheses(hypotheses: int) -> int:
    """``hypotheses`` as an int; InputError unless it is >= 1."""
    if int(hypotheses) < 1:
        raise InputError("--hypotheses", f"must be >= 1, got {hypotheses}")
    return int(hypotheses)


def check_several_frames(stages: list, method: str) -> None:
    """InputError unless every stage is the edge scorer: only it scores several frames (retrieval.multi_frame)."""
    if any(st.scorer != "edge" for st in stages):
        raise InputError(None, f"several frames are scored by the edge scorer only (--method edge, or auto with "
                               f"--init); --method {method} plans {', '.join(st.scorer for st in stages)}")


def _flat(trace) -> bool:
    """True when every iteration scored all its candidates the same (no information in the scores)."""
    for it in trace.iterations:
        s = np.asarray(it.scores)
        s = s[np.isfinite(s)]
        if s.size and s.max() > s.min():
            return False
    return True


def _refine_function() -> Callable:
    """``refine_point_to_line(scorer, prepared, T) -> result with .T_cam_lidar``: the edge method's continuous stage."""
    from calib_app.edges.refine import refine_point_to_line

    return refine_point_to_line


def _is_edge_scorer(scorer) -> bool:
    from calib_app.edges.multi_frame import MultiFrameEdgeScorer
    from calib_app.edges.scorer import EdgeScorer

    return isinstance(scorer, (EdgeScorer, MultiFrameEdgeScorer))


def _half_bar(progress: Progress | None, k: int) -> Progress | None:
    """For path k (0, 1) of two run one after the other: its half of one progress bar (their totals differ)."""
    return None if progress is None else (lambda d, n: progress(k * 1000 + (1000 * d) // max(n, 1), 2000))


def calibrate_frame(frame, T_init: np.ndarray | None = None, method: str = "auto", model: LearnedModel | None = None,
                    schedule: Any = None, *, n_iterations: int | None = None, T_gt: np.ndarray | None = None,
                    net_frame=None, cost_volume: Any = None, features: dict | None = None, seed: int = 0,
                    progress: Progress | None = None, refine: bool = True,
                    global_search: bool | None = None, search: str | None = None,
                    hypotheses: int = GLOBAL_HYPOTHESES, wide_config: Any = None,
                    start_hypothesis: bool = True, heading_flip: bool = True,
                    tail_restarts: int = GLOBAL_TAIL_RESTARTS, tail_from_level: int | None = None,
                    tail_views: int = GLOBAL_TAIL_VIEWS) -> CalibrationResult:
    """Run the stages of ``method`` on one Frame (LiDAR-frame points, full image) and apply the guard.

    ``frame`` may also be a retrieval.multi_frame.MultiFrame (several frames of the rig, one extrinsic): only the
    edge scorer runs on it (method edge, or auto with T_init).

    T_init: (4, 4) initial T_cam_lidar or None (global search from T_CAM_LIDAR_AXES); model: the network for the
    learned / distance scorers; schedule: see ``plan_stages``; n_iterations: run only the first levels of every
    stage's schedule; net_frame: the network's view (default ``learned_frame(frame, model.data, seed)``; eval passes
    the protocol's item); search: ``fine`` (the stages alone) or ``wide`` (the edge scorer's wide-basin search,
    calib_app.edges.wide, just before the edge fine stage: around T_init for a rough guess, or around the
    global stage's result for ``auto`` without one; see ``check_search``; None = ``default_search``);
    wide_config: its WideConfig (default: ``wide.after_global_config()`` after a global stage, else ``WideConfig()``);
    cost_volume: CostVolumeConfig for the feature scorers (the ablation switches);
    features: precomputed network outputs for ``net_frame`` (skips the network); progress(done, total) per iteration;
    refine: use calib_app.edges.refine after an edge fine stage when it exists; global_search: plan as
    without an initial guess but start at T_init (eval's ``paper`` protocol), default ``T_init is None``;
    hypotheses: paths a global stage follows from its first iteration (1 = the seed's single path; fine stages
    always follow one). start_hypothesis: for ``auto`` without T_init and with the wide search, also run the edge
    path from the default start as if it were a rough guess and keep the better of the two (``keep_better_start``).
    heading_flip: for ``auto`` with a global stage and the wide search, also run the edge path from the result
    turned 180 deg about the camera's own y axis and keep the better (``keep_better_heading``).
    tail_restarts: a global stage's result becomes the mean of its end and this many reruns of its last levels
    (calib_app.retrieval.tail_consensus; 0 = off), those from index tail_from_level on (None: TailConfig's default),
    spread over tail_views image phase views of a feature scorer (calib_app.mafree.phase_views; 1 = the image alone).
    Raises CalibrationFailed when every stage's scores were flat.
    """
    from calib_app.edges.multi_frame import edge_scorer_for
    from calib_app.geometry.metrics import rre_geodesic_deg
    from calib_app.retrieval.frames import MultiFrame
    from calib_app.retrieval.solver import iterations_run, retrieve

    if (T_init is None and start_hypothesis and method == "auto" and not isinstance(frame, MultiFrame)
            and global_search in (None, True) and check_search(search, False, method) == "wide"):
        common = dict(schedule=schedule, n_iterations=n_iterations, T_gt=T_gt, seed=seed, refine=refine)
        via_global = calibrate_frame(frame, None, method, model, net_frame=net_frame, cost_volume=cost_volume,
                                     features=features, search=search, hypotheses=hypotheses,
                                     wide_config=wide_config, start_hypothesis=False, heading_flip=heading_flip,
                                     progress=_half_bar(progress, 0), tail_restarts=tail_restarts,
                                     tail_from_level=tail_from_level, tail_views=tail_views, **common)
        via_start = calibrate_frame(frame, T_CAM_LIDAR_AXES, "edge", None, search="wide",
                                    progress=_half_bar(progress, 1), start_hypothesis=False, **common)
        return keep_better_start(frame, via_global, via_start)
    if (heading_flip and method == "auto" and not isinstance(frame, MultiFrame)
            and (T_init is None if global_search is None else global_search)
            and check_search(search, False, method) == "wide"):
        common = dict(schedule=schedule, n_iterations=n_iterations, T_gt=T_gt, seed=seed, refine=refine,
                      start_hypothesis=False, heading_flip=False)
        found = calibrate_frame(frame, T_init, method, model, net_frame=net_frame, cost_volume=cost_volume,
                                features=features, global_search=global_search, search=search,
                                hypotheses=hypotheses, wide_config=wide_config, progress=_half_bar(progress, 0),
                                tail_restarts=tail_restarts, tail_from_level=tail_from_level,
                                tail_views=tail_views, **common)
        try:
            turned = calibrate_frame(frame, turned_round(found.T_cam_lidar), "edge", None, search="wide",
                                     progress=_half_bar(progress, 1), **common)
        except CalibrationFailed:  # nothing of the scan in view behind (a forward-looking LiDAR): keep the found one
            found.heading_choice = {"kept": "found", "edge_self_scores": None, "other_T_cam_lidar": None}
            if progress is not None:
                progress(2000, 2000)
            return found
        return keep_better_heading(frame, found, turned)
    t_all = time.perf_counter()
    T_start = T_CAM_LIDAR_AXES.copy() if T_init is None else np.asarray(T_init, dtype=np.float64)
    global_search = T_init is None if global_search is None else bool(global_search)
    stages = plan_stages(method, not global_search, model is not None or features is not None, schedule)
    if features is not None and any(s.scorer in FEATURE_SCORERS for s in stages[1:]):
        raise ValueError("precomputed features only fit a first stage (they were computed at T_init)")
    if n_iterations is not None:
        stages = [dataclasses.replace(s, schedule=s.schedule.replace(
            levels=s.schedule.levels[:max(1, min(n_iterations, s.schedule.n_iterations))])) for s in stages]
    search = check_search(search, not global_search, method)
    if isinstance(frame, MultiFrame):
        check_several_frames(stages, method)
    wide_cfg = None
    if search == "wide":
        from calib_app.edges.wide import WideConfig, after_global_config

        wide_cfg = wide_config or (after_global_config() if global_search else WideConfig())
    n_wide = 0 if wide_cfg is None else wide_cfg.trans_counts ** 3 + wide_cfg.top_k
    hypotheses = check_hypotheses(hypotheses)
    paths = [hypotheses if s.role == "global" else 1 for s in stages]  # fine stages follow one path
    tail = check_tail_restarts(tail_restarts, tail_from_level, tail_views)
    tails = [tail if s.role == "global" else None for s in stages]
    total = sum(iterations_run(s.schedule, k, tl) for s, k, tl in zip(stages, paths, tails)) + n_wide
    done = [0]
    runs: list[StageRun] = []
    timings = {"views_s": 0.0, "prepare_s": 0.0, "retrieve_s": 0.0, "refine_s": 0.0}
    T = T_start
    wide = None
    edge_state = None  # (EdgeScorer, its prepared frame) of the wide search, reused by the edge stage
    last = None  # (scorer, prepared, schedule) of the last retrieval stage, for the guard
    T_guard = None  # the global stage's result, once a fine stage follows one: the guard's reference (docstring)
    for stage, n_paths, stage_tail in zip(stages, paths, tails):
        if stage.role == "fine" and runs and runs[-1].stage.role == "global":
            T_guard = T
        if wide_cfg is not None and stage.scorer == "edge" and stage.role == "fine":
            # the wide-basin search from T (the start, or the global stage's result), then this stage from its result
            from calib_app.edges.wide import wide_search

            t0 = time.perf_counter()
            edge = edge_scorer_for(frame)
            edge_state = (edge, edge.prepare(frame))
            base = done[0]
            res = wide_search(edge, edge_state[1], T, wide_cfg, progress=None if progress is None else
                              (lambda d, n, base=base: progress(base + d, total)))
            T = res.T_cam_lidar
            wide = res.summary()
            timings["wide_s"] = time.perf_counter() - t0
            done[0] += n_wide
        t0 = time.perf_counter()
        if stage.scorer in FEATURE_SCORERS:
            if net_frame is None:
                net_frame = learned_frame(frame, model.data, seed)
            view = net_frame
        else:
            view = frame
        timings["views_s"] += time.perf_counter() - t0
        t0 = time.perf_counter()
        if stage.scorer == "edge" and edge_state is not None:
            scorer, prepared = edge_state  # the same scorer and frame: edge detection already done
        else:
            scorer = (edge_scorer_for(frame) if isinstance(frame, MultiFrame)
                      else make_scorer(stage.scorer, model, T, cost_volume, features, level=stage.role == "fine"))
            if stage_tail is not None and stage_tail.views > 1 and stage.scorer in FEATURE_SCORERS and features is None:
                from calib_app.mafree.phase_views import PhaseViewScorer, phase_offsets

                scorer = PhaseViewScorer(scorer, phase_offsets(stage_tail.views, model.model.cfg.feature_stride))
            prepared = scorer.prepare(view)
        t_prepare = time.perf_counter() - t0
        timings["prepare_s"] += t_prepare

        def step(k: int, n: int, base: int = done[0]) -> None:
            if progress is not None:
                progress(base + k, total)

        t0 = time.perf_counter()
        trace = retrieve(scorer, None, T, stage.schedule, prepared=prepared, T_gt=T_gt, method=stage.scorer,
                         progress=step, hypotheses=n_paths, tail=stage_tail)
        timings["retrieve_s"] += time.perf_counter() - t0
        done[0] += iterations_run(stage.schedule, n_paths, stage_tail)
        trace.t_prepare_s = t_prepare
        runs.append(StageRun(stage, trace, time.perf_counter() - t0 + t_prepare))
        T = trace.T_final
        last = (scorer, prepared, stage.schedule)
    if all(_flat(r.trace) for r in runs):
        raise CalibrationFailed("every candidate scored the same in every iteration: no usable signal (is the scan "
                                "in view at the start pose? check --init and the intrinsics; with a network: is the "
                                "checkpoint trained?)")
    refined = None
    fn = _refine_function() if (refine and stages[-1].scorer == "edge" and stages[-1].role == "fine") else None
    if fn is not None and _is_edge_scorer(last[0]):
        t0 = time.perf_counter()
        res = fn(last[0], last[1], T)
        timings["refine_s"] = time.perf_counter() - t0
        T_refined = np.asarray(getattr(res, "T_cam_lidar", res), dtype=np.float64)
        refined = {"moved_from_grid": not np.array_equal(T_refined, T), "guard": dict(getattr(res, "guard", {})),
                   "rounds": len(getattr(res, "rounds", []))}
        T = T_refined
    scorer, prepared, sched = last
    T_ref = T_start if T_guard is None else T_guard
    final_s, start_s = np.asarray(scorer.score(prepared, np.stack([T, T_ref]),
                                               level=search_level(sched, sched.n_iterations - 1, T_ref)),
                                   dtype=np.float64)
    final_s = -np.inf if np.isnan(final_s) else float(final_s)
    start_s = -np.inf if np.isnan(start_s) else float(start_s)
    found_s = final_s
    reverted = bool(start_s > final_s) and not np.array_equal(T, T_ref)
    note = ""
    if not reverted and T_guard is not None:
        moved = float(rre_geodesic_deg(T, T_ref))
        if moved > GLOBAL_TRUST_ROT_DEG:
            reverted = True
            note = (f"the fine stages turned the camera {moved:.1f} deg from the global stage's result (more than "
                    f"{GLOBAL_TRUST_ROT_DEG:g}); kept that result")
    if reverted:
        T = T_ref
    elif np.array_equal(T, T_ref) and any(r.trace.guard.get("reverted") for r in runs):
        reverted = True  # a stage's own guard already went back to the start
        found_s = min(float(r.trace.guard.get("final_score", final_s)) for r in runs if r.trace.guard.get("reverted"))
    timings["total_s"] = time.perf_counter() - t_all
    return CalibrationResult(T_cam_lidar=np.array(T, dtype=np.float64, copy=True), T_start=T_start.copy(),
                             T_init=None if T_init is None else T_start.copy(),
                             score=start_s if reverted else final_s, start_score=start_s, reverted=reverted,
                             stages=runs, timings=timings,
                             T_gt=None if T_gt is None else np.asarray(T_gt, dtype=np.float64), found_score=found_s,
                             refine=refined, wide=wide, T_guard=None if T_guard is None else T_guard.copy(),
                             guard_note=note,
                             edge_state=(scorer, prepared) if _is_edge_scorer(scorer) else None)


def start_guard(scorer, prepared, schedule, T_ref: np.ndarray,
                T_guard: np.ndarray | None = None) -> Callable[[np.ndarray], bool]:
    """``calibrate_frame``'s final check as a test of another pose T (4, 4): it must score at least T_ref (the start,
    or the global stage's result T_guard) by the last stage's scorer at the schedule's last level, anchored at
    T_ref, and, after a global stage, turn at most GLOBAL_TRUST_ROT_DEG from T_guard."""
    from calib_app.geometry.metrics import rre_geodesic_deg

    level = search_level(schedule, schedule.n_iterations - 1, T_ref)

    def accept(T: np.ndarray) -> bool:
        s = np.asarray(scorer.score(prepared, np.stack([T, T_ref]), level=level), dtype=np.float64)
        if not (np.isfinite(s[0]) and (s[0] >= s[1] or not np.isfinite(s[1]))):
            return False
        return T_guard is None or float(rre_geodesic_deg(T, T_guard)) <= GLOBAL_TRUST_ROT_DEG

    return accept


def keep_best_restart(result: CalibrationResult, rep) -> None:
    """After ``repeatability.repeatability`` on result (its ``edge_state``): keep the best-rated of the result and
    the restarts' ends (``best_of_restarts``) that passes the run's own guard (``start_guard``); records ``kept``
    and ``self_scores`` in ``result.repeatability``. A run that kept its start (reverted) stays as it is."""
    from calib_app.edges.repeatability import best_of_restarts

    if result.reverted or result.edge_state is None or not result.stages:
        return
    scorer, prepared = result.edge_state
    sched = result.stages[-1].stage.schedule
    T_ref = result.T_start if result.T_guard is None else result.T_guard
    accept = start_guard(scorer, prepared, sched, T_ref, result.T_guard)
    k, scores = best_of_restarts(scorer, prepared, result.T_cam_lidar, rep, accept)
    result.repeatability = {**(result.repeatability or rep.to_json()), "kept": k, "self_scores": scores}
    if k:
        T = rep.ends[k - 1]
        level = search_level(sched, sched.n_iterations - 1, T_ref)
        result.T_cam_lidar = np.array(T, dtype=np.float64, copy=True)
        result.score = result.found_score = float(np.asarray(scorer.score(prepared, T[None], level=level))[0])


def apply_restarts(result: CalibrationResult, config=None):
    """After an edge stage: restart the edge plan near the result (``repeatability.repeatability`` on its
    ``edge_state``, with the last stage's schedule) and, with ``config.keep_best``, keep the best end
    (``keep_best_restart``). Sets ``result.repeatability``, ``result.note`` and ``timings["repeatability_s"]``.
    config: a RepeatabilityConfig (default: 8 restarts). Returns the Repeatability, or None (no edge stage, or 0
    restarts)."""
    from calib_app.edges.repeatability import RepeatabilityConfig, repeatability

    config = RepeatabilityConfig() if config is None else config
    if not config.restarts or result.edge_state is None:
        return None
    t0 = time.perf_counter()
    rep = repeatability(*result.edge_state, result.T_cam_lidar, config, schedule=result.stages[-1].stage.schedule)
    result.repeatability, result.note = rep.to_json(), rep.note() or ""
    if config.keep_best:
        keep_best_restart(result, rep)
    result.timings["repeatability_s"] = time.perf_counter() - t0
    return rep


def _pick_by_edge(frame, results: tuple[CalibrationResult, CalibrationResult]) -> tuple[int, list[float]]:
    """Which of two results of one frame the edge scorer rates best (``deskew.pick_by_edge_score``: the fraction of
    each pose's outline weight on image edges, each anchored at itself), and both scores; reuses an edge stage's
    prepared frame when one ran."""
    from calib_app.edges.multi_frame import edge_scorer_for
    from calib_app.edges.pick import pick_by_edge_score

    state = results[1].edge_state or results[0].edge_state
    scorer, prepared = state if state is not None else (edge_scorer_for(frame), None)
    prepared = scorer.prepare(frame) if prepared is None else prepared
    return pick_by_edge_score(scorer, [(prepared, r.T_cam_lidar) for r in results])


def keep_better_start(frame, via_global: CalibrationResult, via_start: CalibrationResult) -> CalibrationResult:
    """Of ``auto``'s two paths without a guess, the one whose result the edge scorer rates best (``_pick_by_edge``).

    via_global: the learned (or edge) global stage, the wide search around its result, the edge plan; via_start:
    the wide search and the edge plan around the default start T_CAM_LIDAR_AXES (camera along LiDAR +x), as for a
    rough guess. On synthetic scenes the first finds the pose from anywhere; on the real KITTI frames the shipped
    network, trained on synthetic scenes only, ends 12-81 deg off while their cameras do look along LiDAR +x
    (README, calibrate section). The kept result says which it was in ``start_choice``."""
    best, scores = _pick_by_edge(frame, (via_global, via_start))
    kept = (via_global, via_start)[best]
    kept.start_choice = {"kept": ("global", "start")[best], "edge_self_scores": {"global": scores[0],
                                                                                  "start": scores[1]},
                         "other_T_cam_lidar": (via_start, via_global)[best].T_cam_lidar.tolist()}
    kept.T_init = None  # the default start was not the user's guess
    kept.timings["total_s"] = float(via_global.timings.get("total_s", 0.0) + via_start.timings.get("total_s", 0.0))
    return kept


def turned_round(T_cam_lidar: np.ndarray) -> np.ndarray:
    """(4, 4) the same camera centre, the camera turned 180 deg about its own y axis (down): looking behind."""
    return np.diag([-1.0, 1.0, -1.0, 1.0]) @ np.asarray(T_cam_lidar, dtype=np.float64)


def keep_better_heading(frame, found: CalibrationResult, turned: CalibrationResult) -> CalibrationResult:
    """Of ``auto``'s global path and the edge path from its result turned round, the one the edge scorer rates best
    (``_pick_by_edge``).

    A street or a parking lot looks alike ahead and behind at the network's 20x64 maps: on two unseen synthetic
    sets every paper-protocol failure of the learned global stage (12 of 100 each) ends 146-179 deg off (README
    model section), with the camera centre near the truth. The edge scorer, at full resolution, tells the two
    headings apart. The kept result says which it was in ``heading_choice``; T_init stays the caller's, and a kept
    turned path's stages begin with the global stage it was turned from, so its iterations are the found path's
    in number (the trace steps from the global stage's end to the turned start)."""
    best, scores = _pick_by_edge(frame, (found, turned))
    kept = (found, turned)[best]
    if best:  # the run is the global stage, then the edge path from its result turned round (traces, eval's rows)
        kept.stages = [s for s in found.stages if s.stage.role == "global"] + kept.stages
        kept.T_guard = kept.T_start  # the turned start: what its guard compared with (it has no global stage)
        kept.T_start = found.T_start
    kept.heading_choice = {"kept": ("found", "turned")[best], "edge_self_scores": {"found": scores[0],
                                                                                    "turned": scores[1]},
                           "other_T_cam_lidar": (turned, found)[best].T_cam_lidar.tolist()}
    kept.T_init = found.T_init
    kept.timings["total_s"] = float(found.timings.get("total_s", 0.0) + turned.timings.get("total_s", 0.0))
    return kept


def calibrate_moving(frame, T_init: np.ndarray | None = None, speeds: tuple[float, ...] = (0.0,),
                     sweep_hz: float = 10.0, clockwise: bool = True, progress: Progress | None = None,
                     **kwargs) -> CalibrationResult:
    """``calibrate_frame`` on the cloud de-skewed for a rig moving forward (calib_app.io.deskew).

    speeds: the settings to try, each a forward speed in m/s for every frame or a tuple with one per frame
    (``deskew.parse_frame_speeds``); one setting runs once, several run once each and the result whose outlines the
    edge scorer rates best (``deskew.pick_by_edge_score``) is kept. kwargs go to ``calibrate_frame``."""
    from calib_app.edges.multi_frame import edge_scorer_for
    from calib_app.edges.pick import pick_by_edge_score
    from calib_app.retrieval.frames import deskewed_frames

    speeds = tuple(tuple(float(x) for x in v) if isinstance(v, tuple) else float(v) for v in speeds) or (0.0,)
    views = [deskewed_frames(frame, v, sweep_hz, clockwise) for v in speeds]
    results = []
    for k, view in enumerate(views):
        step = None if progress is None else (lambda d, n, k=k: progress(k * n + d, len(views) * n))
        results.append(calibrate_frame(view, T_init, progress=step, **kwargs))
    best, scores = 0, None
    if len(results) > 1:
        scorer = edge_scorer_for(frame)
        states = [r.edge_state[1] if r.edge_state is not None else scorer.prepare(v) for v, r in zip(views, results)]
        best, s = pick_by_edge_score(scorer, [(p, r.T_cam_lidar) for p, r in zip(states, results)])
        scores = {str(v): sc for v, sc in zip(speeds, s)}
    result = results[best]
    chosen = speeds[best]
    result.ego_speed_mps, result.ego_speed_scores = list(chosen) if isinstance(chosen, tuple) else chosen, scores
    result.timings["total_s"] = float(sum(r.timings.get("total_s", 0.0) for r in results))
    return result


# ------------------------------------------------------------------------------------------------------------- job
def check_output(path: str | Path, suffixes: tuple[str, ...], what: str) -> Path:
    """An output path we may write: the right extension, not a folder, and a parent that is (or can be made) a
    folder. Missing parent folders are created when writing."""
    path = Path(path)
    if path.suffix.lower() not in suffixes:
        raise InputError(path, f"{what} must end in {' or '.join(suffixes)}")
    if path.is_dir():
        raise InputError(path, f"{what} is a folder; give a file name")
    for parent in path.parents:
        if parent.exists():
            if not parent.is_dir():
                raise InputError(path, f"cannot create it: {parent} is not a folder")
            break
    return path


def _save_trace(result: CalibrationResult, path: Path) -> Path:
    """The merged trace (.npz + .json); the JSON summary also gets the stage list (which iterations each ran)."""
    from calib_app.io.atomic import atomic_write_text

    result.merged_trace().save(path)
    summary_path = path.with_suffix(".json")
    summary = json.loads(summary_path.read_text())
    summary["stages"] = result.stage_summary()
    summary["reverted"] = result.reverted
    atomic_write_text(summary_path, json.dumps(summary, indent=1, allow_nan=True) + "\n")
    return summary_path


def run_calibrate(cloud: str | Path | Sequence[str | Path], image: str | Path | Sequence[str | Path],
                  intrinsics: str | Path, out: str | Path,
                  init: str | Path | None = None, method: str = "auto", checkpoint: str | Path | None = None,
                  schedule: str | None = None, trace: str | Path | None = None,
                  progress: Progress | None = None, ego_speed: str | float | None = None,
                  sweep_hz: float = 10.0, clockwise: bool = True,
                  search: str | None = None, hypotheses: int = GLOBAL_HYPOTHESES, restarts: int = 8,
                  tail_restarts: int = GLOBAL_TAIL_RESTARTS, tail_from_level: int | None = None,
                  tail_views: int = GLOBAL_TAIL_VIEWS) -> tuple[CalibrationResult, dict[str, Any]]:
    """The whole ``calib-app calibrate`` job. Every input is read and checked before anything is written.

    cloud / image: one path each, or equally long lists: several frames of one rig (same camera, one extrinsic),
    calibrated together by the edge scorer (calib_app.edges.multi_frame).

    search: fine, wide or None (``default_search``), hypotheses, tail_restarts, tail_from_level: of a global stage (see
    ``calibrate_frame``); ego_speed: None / 0 (a static rig), a forward speed in m/s, one per frame comma-separated
    ('9,7.5'), or 'auto' (try deskew.AUTO_SPEEDS_MPS and keep the best-scoring result); sweep_hz / clockwise
    describe the spinning LiDAR (KITTI's Velodyne: 10 Hz, clockwise); restarts: after an edge stage, the edge plan
    restarted this many times near the result, the best-rated end kept and the spread reported
    (``apply_restarts``; 0 = off).

    Returns (result, paths) where paths = {out, trace, trace_json, inputs...}. Raises InputError (bad input,
    nothing written) or CalibrationFailed (nothing written)."""
    from calib_app.edges.repeatability import RepeatabilityConfig
    from calib_app.io.calibration import Calibration, make_provenance, write_calibration
    from calib_app.io.deskew import check_sweep_hz, parse_frame_speeds
    from calib_app.retrieval.schedule import load_schedule

    out = check_output(out, (".yaml", ".yml"), "--out")
    trace_path = None if trace is None else check_output(trace, (".npz",), "--trace")
    if trace_path is not None and (trace_path.resolve() == out.resolve()
                                   or trace_path.with_suffix(".json").resolve() == out.resolve()):
        raise InputError(trace_path, "--trace and its .json summary must differ from --out")
    if method not in METHODS:
        raise InputError(None, f"unknown --method {method!r}; expected one of {', '.join(METHODS)}")
    n_frames = 1 if isinstance(cloud, (str, Path)) else len(list(cloud))
    try:
        speeds = parse_frame_speeds(ego_speed, n_frames)
    except ValueError as e:
        raise InputError(None, f"--ego-speed: {e}") from None
    check_sweep_hz(sweep_hz)
    search = check_search(search, init is not None, method)
    check_hypotheses(hypotheses)
    check_tail_restarts(tail_restarts, tail_from_level, tail_views)
    try:
        repeat_cfg = RepeatabilityConfig(restarts=restarts)
    except ValueError as e:
        raise InputError(None, f"--restarts: {e}") from None
    sched = None if schedule is None else load_schedule(schedule)
    clouds = [cloud] if isinstance(cloud, (str, Path)) else list(cloud)
    images = [image] if isinstance(image, (str, Path)) else list(image)
    if len(clouds) != len(images) or not clouds:
        raise InputError(None, f"give one --image per --cloud (got {len(clouds)} clouds and {len(images)} images)")
    frames_in = [load_inputs(c, i, intrinsics, init) for c, i in zip(clouds, images)]
    inputs = frames_in[0]
    if len(frames_in) > 1:
        from calib_app.retrieval.frames import MultiFrame

        for i, f in zip(images, frames_in):
            if (f.camera.width, f.camera.height) != (inputs.camera.width, inputs.camera.height):
                raise InputError(i, f"is {f.camera.width}x{f.camera.height}, but the first image "
                                    f"{images[0]} is {inputs.camera.width}x{inputs.camera.height} (one camera)")
        inputs = dataclasses.replace(inputs, paths={**inputs.paths, "cloud": [str(c) for c in clouds],
                                                    "image": [str(i) for i in images]})
    frame = inputs.frame() if len(frames_in) == 1 else MultiFrame(tuple(f.frame() for f in frames_in))
    if len(frames_in) > 1:  # before any checkpoint is looked for
        check_several_frames(plan_stages(method, inputs.T_init is not None, True, sched), method)
    ckpt = resolve_checkpoint(method, checkpoint, inputs.T_init is not None)
    model = None if ckpt is None else load_learned_model(ckpt)
    plan = plan_stages(method, inputs.T_init is not None, model is not None, sched)
    if checkpoint is not None and not any(s.scorer in FEATURE_SCORERS for s in plan):
        print(f"calib-app calibrate: note: --checkpoint is not used by --method {method}"
              f"{' with --init' if inputs.T_init is not None else ''}", file=sys.stderr)
    if inputs.T_init is not None and any(s.scorer in FEATURE_SCORERS for s in plan):
        # measured: from the true pose itself the shipped network's fine stage ends ~0.5 m off (README model section)
        print(f"calib-app calibrate: note: --method {method} refines with the network, which places the camera only to "
              f"a few tenths of a metre, coarser than most initial guesses; --method edge (or auto, the default) "
              f"refines a guess to centimetres", file=sys.stderr)
    t0 = time.perf_counter()
    result = calibrate_moving(frame, inputs.T_init, speeds, sweep_hz, clockwise, progress=progress,
                              method=method, model=model, schedule=sched, search=search,
                              hypotheses=hypotheses, tail_restarts=tail_restarts, tail_from_level=tail_from_level,
                              tail_views=tail_views)
    apply_restarts(result, repeat_cfg)
    paths: dict[str, Any] = {"out": str(out), "trace": None, "trace_json": None, **inputs.paths,
                             "checkpoint": None if ckpt is None else str(ckpt)}
    if trace_path is not None:
        paths["trace_json"] = str(_save_trace(result, trace_path))
        paths["trace"] = str(trace_path)
    provenance = make_provenance(
        {k: v for k, v in {**inputs.paths, "checkpoint": paths["checkpoint"]}.items() if v is not None},
        command="calibrate", method_requested=method, stages=result.stage_summary(), reverted=result.reverted,
        start_score=result.start_score, T_start=result.T_start.tolist(), refine=result.refine,
        ego_speed_mps=result.ego_speed_mps, ego_speed_scores=result.ego_speed_scores, wide=result.wide,
        start_choice=result.start_choice, heading_choice=result.heading_choice, repeatability=result.repeatability,
        T_guard=None if result.T_guard is None else result.T_guard.tolist(), guard_note=result.guard_note,
        seconds=time.perf_counter() - t0,
        trace=paths["trace"])
    write_calibration(out, Calibration(result.T_cam_lidar, inputs.camera, method=result.method, score=result.score,
                                       provenance=provenance))
    return result, paths
