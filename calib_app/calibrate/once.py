"""One calibration by one plan: ``calibrate_once`` runs the planned stages (and the wide or coupled search before an
edge fine stage), refines an edge result point-to-line, and applies the guard. The strategies (``strategies``) wrap
it."""

from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass

import numpy as np

from calib_app.calibrate.config import (
    FEATURE_SCORERS,
    T_CAM_LIDAR_AXES,
    CalibrateConfig,
    CalibrationFailed,
    Progress,
    check_hypotheses,
    check_search,
    check_several_frames,
    check_tail_restarts,
)
from calib_app.calibrate.guard import final_guard, flat
from calib_app.calibrate.inputs import LearnedModel
from calib_app.calibrate.plan import Stage, plan_stages
from calib_app.calibrate.result import CalibrationResult, StageRun
from calib_app.calibrate.stage import StageContext, run_coupled, run_stage, run_wide
from calib_app.edges.coupled import CoupledConfig
from calib_app.edges.multi_frame import MultiFrameEdgeScorer
from calib_app.edges.refine import refine_point_to_line
from calib_app.edges.scorer import EdgeScorer
from calib_app.edges.wide import WideConfig, after_global_config
from calib_app.retrieval.frames import MultiFrame
from calib_app.retrieval.solver import iterations_run
from calib_app.retrieval.tail_consensus import TailConfig


@dataclass(frozen=True)
class Plan:
    """The stages of one run with each stage's path count and tail, the wide search's config (None: no wide
    search), the run's iteration total (the progress bar's length) and the coupled search's config (None: none)."""

    stages: list[Stage]
    paths: list[int]
    tails: list[TailConfig | None]
    wide: WideConfig | None
    total: int
    coupled: CoupledConfig | None = None


def make_plan(frame, config: CalibrateConfig, is_global: bool, has_model: bool) -> Plan:
    """The checked plan of one run (InputError for settings that do not fit it)."""
    stages = plan_stages(config.method, not is_global, has_model, config.schedule)
    if config.n_iterations is not None:
        stages = [dataclasses.replace(s, schedule=s.schedule.replace(
            levels=s.schedule.levels[:max(1, min(config.n_iterations, s.schedule.n_iterations))])) for s in stages]
    search = check_search(config.search, not is_global, config.method,
                          len(frame.frames) if isinstance(frame, MultiFrame) else 1)
    if isinstance(frame, MultiFrame):
        check_several_frames(stages, config.method)
    wide = None
    if search == "wide":
        wide = config.wide or (after_global_config() if is_global else WideConfig())
    coupled = (config.coupled or CoupledConfig()) if search == "coupled" else None
    hypotheses = check_hypotheses(config.hypotheses)
    paths = [hypotheses if s.role == "global" else 1 for s in stages]  # fine stages follow one path
    tail = check_tail_restarts(config.tail.restarts, config.tail.from_level, config.tail.views)
    tails = [tail if s.role == "global" else None for s in stages]
    n_search = ((0 if wide is None else wide.trans_counts ** 3 + wide.top_k)
                + (0 if coupled is None else coupled.n_grids))  # the progress steps of the search before the fine stage
    total = sum(iterations_run(s.schedule, k, tl) for s, k, tl in zip(stages, paths, tails)) + n_search
    return Plan(stages, paths, tails, wide, total, coupled)


def is_edge_scorer(scorer) -> bool:
    return isinstance(scorer, (EdgeScorer, MultiFrameEdgeScorer))


def _refine(ctx: StageContext, config: CalibrateConfig, plan: Plan, last: tuple, T: np.ndarray):
    """Point-to-line refinement of an edge fine stage's result: (T, the refine record or None)."""
    if not (config.refine and plan.stages[-1].scorer == "edge" and plan.stages[-1].role == "fine"
            and is_edge_scorer(last[0])):
        return T, None
    t0 = time.perf_counter()
    res = refine_point_to_line(last[0], last[1], T)
    ctx.timings["refine_s"] = time.perf_counter() - t0
    T_refined = np.asarray(res.T_cam_lidar, dtype=np.float64)
    return T_refined, {"moved_from_grid": not np.array_equal(T_refined, T), "guard": dict(res.guard),
                       "rounds": len(res.rounds)}


def calibrate_once(frame, T_init: np.ndarray | None = None, config: CalibrateConfig = CalibrateConfig(),
                   model: LearnedModel | None = None, *, T_gt: np.ndarray | None = None, net_frame=None,
                   features: dict | None = None, progress: Progress | None = None) -> CalibrationResult:
    """Run the plan of ``config`` on one Frame (or a MultiFrame: the edge scorer only) from T_init (4, 4), or from
    T_CAM_LIDAR_AXES without one, and apply the guard. net_frame: the network's view (default
    ``learned_frame(frame, model.data, seed)``); features: precomputed network outputs for it (skips the network;
    a first stage only). Raises CalibrationFailed when every stage's scores were flat."""
    t_all = time.perf_counter()
    T_start = T_CAM_LIDAR_AXES.copy() if T_init is None else np.asarray(T_init, dtype=np.float64)
    is_global = config.is_global(T_init)
    plan = make_plan(frame, config, is_global, model is not None or features is not None)
    if features is not None and any(s.scorer in FEATURE_SCORERS for s in plan.stages[1:]):
        raise ValueError("precomputed features only fit a first stage (they were computed at T_init)")
    ctx = StageContext(frame, model, net_frame, features, config.cost_volume, T_gt, progress, plan.total,
                       seed=config.seed, timings={"views_s": 0.0, "prepare_s": 0.0, "retrieve_s": 0.0, "refine_s": 0.0})
    runs: list[StageRun] = []
    T, T_guard, last = T_start, None, None
    for stage, n_paths, tail in zip(plan.stages, plan.paths, plan.tails):
        if stage.role == "fine" and runs and runs[-1].stage.role == "global":
            T_guard = T  # the global stage's result: the guard's reference (module docstring)
        if plan.wide is not None and stage.scorer == "edge" and stage.role == "fine":
            T = run_wide(ctx, T, plan.wide)
        if plan.coupled is not None and stage.scorer == "edge" and stage.role == "fine":
            T = run_coupled(ctx, T, plan.coupled)
        run, scorer, prepared = run_stage(ctx, stage, T, n_paths, tail)
        runs.append(run)
        T, last = run.trace.T_final, (scorer, prepared, stage.schedule)
    if all(flat(r.trace) for r in runs):
        raise CalibrationFailed("every candidate scored the same in every iteration: no usable signal (is the scan "
                                "in view at the start pose? check --init and the intrinsics; with a network: is the "
                                "checkpoint trained?)")
    T, refined = _refine(ctx, config, plan, last, T)
    g = final_guard(T, T_start if T_guard is None else T_guard, T_guard is not None, runs, last)
    ctx.timings["total_s"] = time.perf_counter() - t_all
    scorer, prepared = last[0], last[1]
    return CalibrationResult(T_cam_lidar=g.T_cam_lidar, T_start=T_start.copy(),
                             T_init=None if T_init is None else T_start.copy(), score=g.score,
                             start_score=g.start_score, reverted=g.reverted, stages=runs, timings=ctx.timings,
                             T_gt=None if T_gt is None else np.asarray(T_gt, dtype=np.float64),
                             found_score=g.found_score, refine=refined, wide=ctx.wide, coupled=ctx.coupled,
                             T_guard=None if T_guard is None else T_guard.copy(), guard_note=g.note,
                             edge_state=(scorer, prepared) if is_edge_scorer(scorer) else None)
