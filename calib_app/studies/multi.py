"""Multi-frame faithfulness (docs/objective-study.md#several-frames): the mean of an objective over N frames of one
camera (``objectives.FrameMean``), one static extrinsic, frame i scored at D @ static_T_cam_lidar @ motion_T_lidar_i;
the compass search started at static_T_cam_lidar ends at the objective's local optimum.

The default sets (``MULTI_SETS``) with ``frames=10`` give the docs' table; ``motion=False`` scores every frame at
the static extrinsic (the "no-motion" rows).
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from calib_app.edges.repeatability import camera_axis_offsets
from calib_app.errors import InputError
from calib_app.studies.frames import StudyView, camera_frames, check_positions, load_views, matches_rig, open_rig
from calib_app.studies.objectives import FrameMean, Objective
from calib_app.studies.search import LEVELS, compass, pose_error


@dataclass(frozen=True)
class FrameSet:
    """Frames of one camera: label (the rig's name in the tables and for --rigs), folder (under --data), camera,
    positions (of the camera's frames in time order; None: ``frames`` spread evenly over all of them)."""

    label: str
    folder: str
    camera: str
    positions: tuple[int, ...] | None = None


MULTI_SETS = (
    FrameSet("kitti", "kitti_raw_2011_09_26", "image_02"),
    FrameSet("nusc", "nuscenes_scene-0523", "CAM_FRONT"),
    FrameSet("nusc", "nuscenes_scene-0523", "CAM_BACK_LEFT"),
    FrameSet("tri", "tri_dgp_scene_01", "CAMERA_01"),
    FrameSet("ocalib", "opencalib_64beam", "center_camera", (1, 2)),  # auto_ours_1 and _2 share one calibration
)
MULTI_OBJECTIVES = ("edge4px", "grad", "nid", "edge_rel2")  # the objectives of the docs' table
MULTI_LEVELS: tuple[tuple[float, float], ...] = ((1.0, 0.05),) + LEVELS


@dataclass(frozen=True)
class MultiStudyConfig:
    """sets: the frame sets; frames: frames per set (spread evenly, at most the camera's count); levels: the
    compass search's (deg, m) steps; motion: score frame i at static @ motion_T_lidar_i (False: at static)."""

    sets: tuple[FrameSet, ...] = MULTI_SETS
    frames: int = 10
    levels: tuple[tuple[float, float], ...] = MULTI_LEVELS
    motion: bool = True


def select_multi(config: MultiStudyConfig, rigs: tuple[str, ...] | None,
                 cameras: tuple[str, ...] | None) -> MultiStudyConfig:
    """The config with only the sets of ``rigs`` (labels or rig-folder prefixes; None: all) and ``cameras``
    (None: all); InputError when nothing is left."""
    kept = tuple(s for s in config.sets
                 if (rigs is None or any(matches_rig(r, s.label, s.folder) for r in rigs))
                 and (cameras is None or s.camera in cameras))
    if not kept:
        offered = ", ".join(f"{s.label} ({s.camera})" for s in config.sets)
        raise InputError(None, f"--rigs / --cameras select none of the multi-frame study's sets: {offered}")
    return dataclasses.replace(config, sets=kept)


def set_positions(frame_set: FrameSet, available: int, frames: int) -> tuple[int, ...]:
    """The set's fixed positions, or ``frames`` positions spread evenly over 0 .. available - 1 (at most all)."""
    if frame_set.positions is not None:
        return frame_set.positions
    n = min(frames, available)
    return tuple(int(i) for i in np.linspace(0, available - 1, n).round().astype(int))


def measure_multi(objective: Objective, views: list[StudyView], config: MultiStudyConfig) -> dict:
    """The mean of ``objective`` over ``views``: the record (optimum from the first view's static extrinsic in
    deg / cm and per camera axis, its score gain)."""
    t0 = time.time()
    static = views[0].static_T_cam_lidar
    frames = [(v.frame, v.motion_T_lidar if config.motion else np.eye(4)) for v in views]
    mean = FrameMean(objective)
    prepared = mean.prepare(frames)
    T_opt, evaluations = compass(mean, prepared, static, config.levels)
    s_ref, s_opt = mean.score(mean.anchor(prepared, static), np.stack([static, T_opt]))
    return {"opt_from_ref": pose_error(T_opt, static),
            "axes": [round(float(v), 4) for v in camera_axis_offsets(T_opt, static)],
            "gain": float(s_opt - s_ref), "seconds": time.time() - t0, "evals": evaluations}


def run_multi(data: Path, config: MultiStudyConfig, objectives: dict[str, Objective], done: set[tuple[str, str]],
              on_record: Callable[[dict], None]) -> int:
    """Measure every objective ({name: objective}) on every set of the rigs in ``data``, skipping the (item, name)
    pairs in ``done``; each record goes to ``on_record`` as it is made. Returns how many were made. A set whose
    measurements are all done is not read. Every rig, camera and position is checked before the first measurement."""
    rigs = {s.folder: open_rig(data, s.folder) for s in config.sets}
    chosen = [set_positions(s, camera_frames(rigs[s.folder], s.camera), config.frames) for s in config.sets]
    for frame_set, positions in zip(config.sets, chosen):
        check_positions(rigs[frame_set.folder], frame_set.camera, positions)
    made = 0
    for frame_set, positions in zip(config.sets, chosen):
        rig = rigs[frame_set.folder]
        item = f"{frame_set.label}/{frame_set.camera}/N{len(positions)}{'' if config.motion else '/no-motion'}"
        todo = {name: obj for name, obj in objectives.items() if (item, name) not in done}
        if not todo:
            continue
        views = load_views(rig, frame_set.camera, positions)
        for name, objective in todo.items():
            record = {"mode": "multi", "rig": frame_set.label, "item": item, "obj": name}
            on_record(record | measure_multi(objective, views, config))
            made += 1
    return made
