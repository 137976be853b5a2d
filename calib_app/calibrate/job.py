"""The whole ``calib-app calibrate`` job: files -> checked inputs -> ``calibrate_moving`` -> restarts -> the
calibration YAML (and the trace). Every input is read and checked, and every output path checked, before any work."""

from __future__ import annotations

import dataclasses
import json
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from calib_app.calibrate.config import (
    FEATURE_SCORERS,
    METHODS,
    CalibrateConfig,
    Progress,
    check_hypotheses,
    check_search,
    check_several_frames,
    check_tail_restarts,
    half_bar,
)
from calib_app.calibrate.evidence import apply_evidence, frames_of
from calib_app.calibrate.inputs import CalibrationInputs, load_inputs, load_learned_model, resolve_checkpoint
from calib_app.calibrate.pipeline import calibrate_moving, found_start
from calib_app.calibrate.plan import plan_stages
from calib_app.calibrate.restarts import apply_restarts
from calib_app.calibrate.result import CalibrationResult
from calib_app.edges.evidence import EvidenceConfig
from calib_app.edges.repeatability import RepeatabilityConfig
from calib_app.errors import InputError
from calib_app.io.atomic import atomic_write_text
from calib_app.io.calibration import Calibration, make_provenance, write_calibration
from calib_app.io.deskew import check_sweep_hz, parse_frame_speeds
from calib_app.io.extrinsics import read_extrinsic
from calib_app.io.paths import check_output
from calib_app.retrieval.frames import MultiFrame
from calib_app.retrieval.schedule import load_schedule


@dataclass(frozen=True)
class CalibrateJob:
    """The job's options besides its files. init: initial T_cam_lidar file (None: global search); checkpoint: the
    network (None: the shipped one when the plan wants it); trace: also write the trace (.npz + .json); ego_speed:
    None / 0 (a static rig), a forward speed in m/s, one per frame comma-separated ('9,7.5'), or 'auto' (try
    io.deskew.AUTO_SPEEDS_MPS, keep the best-scoring result); sweep_hz / clockwise: the spinning LiDAR (KITTI's
    Velodyne: 10 Hz, clockwise); restarts: after an edge stage, the edge plan restarted this many times near the
    result, the best-rated end kept and the spread reported (0 = off); config: the calibration's settings;
    evidence: the held-out guard and per-axis uncertainty (``calibrate.evidence.apply_evidence``; None = off)."""

    init: str | Path | None = None
    checkpoint: str | Path | None = None
    trace: str | Path | None = None
    ego_speed: str | float | None = None
    sweep_hz: float = 10.0
    clockwise: bool = True
    restarts: int = 8
    config: CalibrateConfig = field(default_factory=CalibrateConfig)
    evidence: EvidenceConfig | None = field(default_factory=EvidenceConfig)


def _save_trace(result: CalibrationResult, path: Path) -> Path:
    """The merged trace (.npz + .json); the JSON summary also gets the stage list (which iterations each ran)."""
    result.merged_trace().save(path)
    summary_path = path.with_suffix(".json")
    summary = json.loads(summary_path.read_text())
    summary["stages"] = result.stage_summary()
    summary["reverted"] = result.reverted
    atomic_write_text(summary_path, json.dumps(summary, indent=1, allow_nan=True) + "\n")
    return summary_path


def _check_job(out: str | Path, n_frames: int, job: CalibrateJob, has_init: bool | None = None):
    """(out, trace path, speeds, RepeatabilityConfig, config with its schedule loaded): every option checked
    (``has_init``: a start will be given; default: ``job.init`` is set)."""
    cfg = job.config
    out = check_output(out, (".yaml", ".yml"), "--out")
    trace_path = None if job.trace is None else check_output(job.trace, (".npz",), "--trace")
    if trace_path is not None and (trace_path.resolve() == out.resolve()
                                   or trace_path.with_suffix(".json").resolve() == out.resolve()):
        raise InputError(trace_path, "--trace and its .json summary must differ from --out")
    if cfg.method not in METHODS:
        raise InputError(None, f"unknown --method {cfg.method!r}; expected one of {', '.join(METHODS)}")
    try:
        speeds = parse_frame_speeds(job.ego_speed, n_frames)
    except ValueError as e:
        raise InputError(None, f"--ego-speed: {e}") from None
    check_sweep_hz(job.sweep_hz)
    search = check_search(cfg.search, job.init is not None if has_init is None else has_init, cfg.method, n_frames)
    check_hypotheses(cfg.hypotheses)
    check_tail_restarts(cfg.tail.restarts, cfg.tail.from_level, cfg.tail.views)
    try:
        repeat_cfg = RepeatabilityConfig(restarts=job.restarts)
    except ValueError as e:
        raise InputError(None, f"--restarts: {e}") from None
    sched = None if cfg.schedule is None else load_schedule(cfg.schedule)
    return out, trace_path, speeds, repeat_cfg, dataclasses.replace(cfg, schedule=sched, search=search)


def check_job(out: str | Path, n_frames: int, job: CalibrateJob, has_init: bool) -> None:
    """The checks ``run_calibrate`` makes of its options, without reading any frame: InputError for a bad option, an
    unreadable ``job.init`` or a method that cannot score ``n_frames`` frames (``has_init``: a start will be given),
    so that a caller with several jobs (``calibrate --rig``) refuses them all before any work."""
    cfg = _check_job(out, n_frames, job, has_init)[-1]
    if job.init is not None:
        read_extrinsic(job.init)
    if n_frames > 1:
        check_several_frames(plan_stages(cfg.method, has_init or cfg.method == "auto", True, cfg.schedule), cfg.method)
    resolve_checkpoint(cfg.method, job.checkpoint, has_init)


def _start_summary(first: CalibrationResult, T_start, choice: dict) -> dict:
    """The provenance of a start found without a guess (``pipeline.found_start``): the first frame's run, the
    candidate kept by the self-score over all frames, and every candidate's score."""
    return {"frame": 0, "method": first.method, "T_cam_lidar": first.T_cam_lidar.tolist(),
            "start_choice": first.start_choice, "heading_choice": first.heading_choice, "kept": choice["kept"],
            "T_start": np.asarray(T_start).tolist(), "self_scores": choice["self_scores"],
            "seconds": float(first.timings.get("total_s", float("nan")))}


def load_frames(clouds: list, images: list, intrinsics: str | Path, init: str | Path | None):
    """(inputs of the first frame with every frame's paths, the Frame or MultiFrame): one camera, several scans."""
    if len(clouds) != len(images) or not clouds:
        raise InputError(None, f"give one --image per --cloud (got {len(clouds)} clouds and {len(images)} images)")
    frames_in = [load_inputs(c, i, intrinsics, init) for c, i in zip(clouds, images)]
    inputs = frames_in[0]
    if len(frames_in) == 1:
        return inputs, inputs.frame()
    for i, f in zip(images, frames_in):
        if (f.camera.width, f.camera.height) != (inputs.camera.width, inputs.camera.height):
            raise InputError(i, f"is {f.camera.width}x{f.camera.height}, but the first image "
                                f"{images[0]} is {inputs.camera.width}x{inputs.camera.height} (one camera)")
    inputs = dataclasses.replace(inputs, paths={**inputs.paths, "cloud": [str(c) for c in clouds],
                                                "image": [str(i) for i in images]})
    return inputs, MultiFrame(tuple(f.frame() for f in frames_in))


def _network_notes(method: str, plan: list, has_init: bool, checkpoint_given: bool) -> None:
    """Notes on stderr when the checkpoint goes unused, or when the network would refine a guess."""
    if checkpoint_given and not any(s.scorer in FEATURE_SCORERS for s in plan):
        print(f"calib-app calibrate: note: --checkpoint is not used by --method {method}"
              f"{' with --init' if has_init else ''}", file=sys.stderr)
    if has_init and any(s.scorer in FEATURE_SCORERS for s in plan):
        # measured: from the true pose itself the shipped network's fine stage ends ~0.5 m off (docs/benchmarks.md)
        print(f"calib-app calibrate: note: --method {method} refines with the network, which places the camera only to "
              f"a few tenths of a metre, coarser than most initial guesses; --method edge (or auto, the default) "
              f"refines a guess to centimetres", file=sys.stderr)


def _provenance(result: CalibrationResult, inputs: CalibrationInputs, paths: dict, method: str, seconds: float):
    return make_provenance(
        {k: v for k, v in {**inputs.paths, "checkpoint": paths["checkpoint"]}.items() if v is not None},
        command="calibrate", method_requested=method, stages=result.stage_summary(), reverted=result.reverted,
        start_score=result.start_score, T_start=result.T_start.tolist(), refine=result.refine,
        ego_speed_mps=result.ego_speed_mps, ego_speed_scores=result.ego_speed_scores, wide=result.wide,
        start_choice=result.start_choice, heading_choice=result.heading_choice, repeatability=result.repeatability,
        evidence=result.evidence, T_guard=None if result.T_guard is None else result.T_guard.tolist(),
        guard_note=result.guard_note, found_start=result.found_start,
        seconds=seconds, trace=paths["trace"])


def run_calibrate(cloud: str | Path | Sequence[str | Path], image: str | Path | Sequence[str | Path],
                  intrinsics: str | Path, out: str | Path, job: CalibrateJob = CalibrateJob(),
                  progress: Progress | None = None) -> tuple[CalibrationResult, dict[str, Any]]:
    """The whole ``calib-app calibrate`` job. cloud / image: one path each, or equally long lists: several frames
    of one rig (same camera, one extrinsic), calibrated together by the edge scorer (calib_app.edges.multi_frame).

    Returns (result, paths) where paths = {out, trace, trace_json, inputs...}. Raises InputError (bad input,
    nothing written) or CalibrationFailed (nothing written)."""
    clouds = [cloud] if isinstance(cloud, (str, Path)) else list(cloud)
    images = [image] if isinstance(image, (str, Path)) else list(image)
    out, trace_path, speeds, repeat_cfg, cfg = _check_job(out, len(clouds), job)
    inputs, frame = load_frames(clouds, images, intrinsics, job.init)
    has_init = inputs.T_init is not None
    several = isinstance(frame, MultiFrame)
    if several:  # before any checkpoint is looked for; auto finds a start on the first frame when none is given
        check_several_frames(plan_stages(cfg.method, has_init or cfg.method == "auto", True, cfg.schedule),
                             cfg.method)
    ckpt = resolve_checkpoint(cfg.method, job.checkpoint, has_init)
    model = None if ckpt is None else load_learned_model(ckpt)
    _network_notes(cfg.method, plan_stages(cfg.method, has_init, model is not None, cfg.schedule), has_init,
                   job.checkpoint is not None)
    t0 = time.perf_counter()
    T_init, first = inputs.T_init, None
    if several and T_init is None and cfg.method == "auto":
        T_init, cfg, first, choice = found_start(frame, speeds, job.sweep_hz, job.clockwise, half_bar(progress, 0),
                                                 cfg, model, search=job.config.search)
        progress = half_bar(progress, 1)
    result = calibrate_moving(frame, T_init, speeds, job.sweep_hz, job.clockwise, progress=progress,
                              config=cfg, model=model)
    if first is not None:
        result.found_start = _start_summary(first, T_init, choice)
    apply_restarts(result, repeat_cfg)
    if job.evidence is not None:
        apply_evidence(result, job.evidence, frames_of(frame))
    paths: dict[str, Any] = {"out": str(out), "trace": None, "trace_json": None, **inputs.paths,
                             "checkpoint": None if ckpt is None else str(ckpt)}
    if trace_path is not None:  # named in the YAML; written only once the YAML is on disk
        paths["trace_json"] = str(trace_path.with_suffix(".json"))
        paths["trace"] = str(trace_path)
    provenance = _provenance(result, inputs, paths, cfg.method, time.perf_counter() - t0)
    write_calibration(out, Calibration(result.T_cam_lidar, inputs.camera, method=result.method, score=result.score,
                                       provenance=provenance))
    if trace_path is not None:
        _save_trace(result, trace_path)
    return result, paths
