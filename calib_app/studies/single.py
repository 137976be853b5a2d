"""Single-frame faithfulness of each candidate objective (docs/objective-study.md#single-frames).

Per frame and objective: the compass search started at the reference ends at the objective's local optimum
("optimum from the reference"); searches from seeded starts around the reference end somewhere ("ends"), and an end
the objective, anchored at the reference, scores above the reference is "rated above the reference".
The default selection (``SINGLE_SELECTIONS``) gives the docs' table.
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
from calib_app.io.rig import Rig
from calib_app.studies.frames import StudyView, check_positions, load_views, matches_rig, open_rig
from calib_app.studies.objectives import Objective
from calib_app.studies.search import LEVELS, compass, pose_error, seeded_starts


@dataclass(frozen=True)
class RigSelection:
    """Frames of one rig: label (the rig's name in the tables and for --rigs), folder (under --data), cameras
    (folder names), positions (of the camera's frames in time order)."""

    label: str
    folder: str
    cameras: tuple[str, ...]
    positions: tuple[int, ...]


SINGLE_SELECTIONS = (
    RigSelection("kitti", "kitti_raw_2011_09_26", ("image_02",), (0, 10, 20)),
    RigSelection("nuscenes", "nuscenes_scene-0523", ("CAM_FRONT", "CAM_BACK_LEFT"), (0, 20)),
    # three calibrations: auto_ours_3, auto_ours_1, manual_0
    RigSelection("opencalib", "opencalib_64beam", ("center_camera",), (0, 1, 3)),
    RigSelection("tri", "tri_dgp_scene_01", ("CAMERA_01", "CAMERA_05"), (0,)),
)


@dataclass(frozen=True)
class SingleStudyConfig:
    """selections: the frames; levels: the compass search's (deg, m) steps; starts: seeded starts per frame,
    uniform in +-start_rot_deg / +-start_trans_m per axis, generator seed ``seed`` (the same starts every frame)."""

    selections: tuple[RigSelection, ...] = SINGLE_SELECTIONS
    levels: tuple[tuple[float, float], ...] = LEVELS
    starts: int = 2
    start_rot_deg: float = 2.0
    start_trans_m: float = 0.10
    seed: int = 7


def select_single(config: SingleStudyConfig, rigs: tuple[str, ...] | None,
                  cameras: tuple[str, ...] | None) -> SingleStudyConfig:
    """The config with only the selections of ``rigs`` (labels or rig-folder prefixes; None: all) and only
    ``cameras`` (None: all); InputError when nothing is left."""
    kept = []
    for sel in config.selections:
        if rigs is not None and not any(matches_rig(r, sel.label, sel.folder) for r in rigs):
            continue
        if cameras is not None:
            if not set(cameras) & set(sel.cameras):
                continue
            sel = dataclasses.replace(sel, cameras=tuple(c for c in sel.cameras if c in cameras))
        kept.append(sel)
    if not kept:
        offered = ", ".join(f"{s.label} ({' '.join(s.cameras)})" for s in config.selections)
        raise InputError(None, f"--rigs / --cameras select none of the single-frame study's rigs: {offered}")
    return dataclasses.replace(config, selections=tuple(kept))


def measure_single(objective: Objective, view: StudyView, config: SingleStudyConfig) -> dict:
    """One objective on one frame: the record (optimum from the reference in deg / cm and per camera axis, its
    score gain over the reference, the seeded searches' starts and ends and whether each end is rated above)."""
    t0 = time.time()
    T_ref = view.T_cam_lidar
    prepared = objective.prepare(view.frame)
    T_opt, evaluations = compass(objective, prepared, T_ref, config.levels)
    at_ref = objective.anchor(prepared, T_ref)
    s_ref, s_opt = objective.score(at_ref, np.stack([T_ref, T_opt]))
    ends = []
    for D in seeded_starts(config.starts, config.start_rot_deg, config.start_trans_m, config.seed):
        T_start = D @ T_ref
        T_end, _ = compass(objective, prepared, T_start, config.levels)
        s_end = objective.score(at_ref, T_end[None])[0]
        ends.append({"start": pose_error(T_start, T_ref), "end": pose_error(T_end, T_ref),
                     "above_ref": bool(s_end > s_ref)})
    return {"opt_from_ref": pose_error(T_opt, T_ref),
            "axes": [round(float(v), 4) for v in camera_axis_offsets(T_opt, T_ref)],
            "gain": float(s_opt - s_ref), "s_ref": float(s_ref), "ends": ends, "seconds": time.time() - t0,
            "evals": evaluations}


def run_single(data: Path, config: SingleStudyConfig, objectives: dict[str, Objective], done: set[tuple[str, str]],
               on_record: Callable[[dict], None]) -> int:
    """Measure every objective ({name: objective}) on every selected frame of the rigs in ``data``, skipping the
    (item, name) pairs in ``done``; each record goes to ``on_record`` as it is made. Returns how many were made.
    Every rig, camera and position is checked before the first measurement; a frame whose measurements are all
    done is not read."""
    rigs = {sel.folder: open_rig(data, sel.folder) for sel in config.selections}
    for sel in config.selections:
        for camera in sel.cameras:
            check_positions(rigs[sel.folder], camera, sel.positions)
    made = 0
    for sel in config.selections:
        rig = rigs[sel.folder]
        for camera in sel.cameras:
            for position in sel.positions:
                view = None
                for name, objective in objectives.items():
                    item = _item(rig, camera, position)
                    if (item, name) in done:
                        continue
                    if view is None:
                        view = load_views(rig, camera, (position,))[0]
                    record = {"mode": "single", "rig": sel.label, "item": view.name, "obj": name}
                    on_record(record | measure_single(objective, view, config))
                    made += 1
    return made


def _item(rig: Rig, camera: str, position: int) -> str:
    """The record's item name of a frame, without reading the frame: "RIG/FRAME/CAMERA"."""
    return f"{rig.name}/{rig.views(camera)[position][0].name}/{camera}"
