"""One stage of a run: the scorer it searches with (``make_scorer``; the network reads the points in the stage's
start frame, ``PointsInStartFrame``), and the stage itself (``run_stage``: the wide search first when planned, then
the engine's ``retrieve``)."""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Any, Callable

import numpy as np
import torch

from calib_app.calibrate.config import FEATURE_SCORERS, Progress
from calib_app.calibrate.inputs import LearnedModel, learned_frame
from calib_app.calibrate.plan import Stage
from calib_app.calibrate.result import StageRun
from calib_app.edges.coupled import CoupledConfig, coupled_search
from calib_app.edges.multi_frame import edge_scorer_for
from calib_app.edges.wide import WideConfig, wide_search
from calib_app.errors import InputError
from calib_app.geometry.ground import level_rotation
from calib_app.mafree.cost_volume import CostVolumeConfig
from calib_app.mafree.phase_views import PhaseViewScorer, phase_offsets
from calib_app.mafree.scorers import FixedFeatures
from calib_app.retrieval.frames import MultiFrame
from calib_app.retrieval.scorers import build_scorer
from calib_app.retrieval.solver import iterations_run, retrieve
from calib_app.retrieval.tail_consensus import TailConfig


class PointsInStartFrame:
    """Backbone adapter: the engine passes LiDAR-frame points, the network gets ``T_start @ p`` (the camera frame of
    the stage's start pose, the frame it was trained in). F3d keeps the point order, so nothing else changes.

    ``level``: also turn the points so that their fitted ground is level (``geometry.ground.level_rotation``). The
    network saw only clouds turned about camera y; a start guess tilted by a few degrees (a calibration ``--init``)
    moves heights by metres at range and its features with them (docs/benchmarks.md, learned refinement). The
    rotation changes what the network reads, not where the engine projects the points."""

    def __init__(self, features: Callable, T_start_lidar: np.ndarray, level: bool = False):
        self.features = features
        self.T = np.asarray(T_start_lidar, dtype=np.float64)
        self.level = bool(level)

    def __call__(self, image, points):
        T = torch.as_tensor(self.T)
        p = points.to(torch.float64) @ T[:3, :3].T + T[:3, 3]  # (N, 3) in the start camera frame
        if self.level:
            R = level_rotation(p.detach().cpu().numpy())  # (3, 3)
            p = p @ torch.as_tensor(R, dtype=p.dtype, device=p.device).T
        return self.features(image, p.to(torch.float32))


def make_scorer(name: str, model: LearnedModel | None, T_start: np.ndarray, cost_volume: Any = None,
                features: dict | None = None, level: bool = False):
    """A scorer for one stage. ``features`` (precomputed F2d/F3d/y2d/y3d) skips the network (used by ablations);
    ``level``: the network reads the start-frame points levelled (``PointsInStartFrame``; fine stages)."""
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


@dataclass
class StageContext:
    """What every stage of one run shares: the frame, the network (model, its view ``net_frame``, precomputed
    ``features``), T_gt, the progress callback with the run's total, and the run's running state (iterations done,
    timings, the wide search's summary, the edge scorer state the wide search prepared, the coupled search's
    summary)."""

    frame: Any
    model: LearnedModel | None
    net_frame: Any
    features: dict | None
    cost_volume: Any
    T_gt: np.ndarray | None
    progress: Progress | None
    total: int
    seed: int = 0
    done: int = 0
    timings: dict = None
    wide: dict | None = None
    edge_state: tuple | None = None
    coupled: dict | None = None

    def tick(self, base: int) -> Callable[[int, int], None]:
        """progress(k, n) of a part that starts at ``base`` iterations, on the run's bar."""
        return lambda k, n: None if self.progress is None else self.progress(base + k, self.total)


def run_wide(ctx: StageContext, T: np.ndarray, config: WideConfig) -> np.ndarray:
    """The edge scorer's wide-basin search from T (4, 4); keeps its prepared frame for the edge stage that follows."""
    t0 = time.perf_counter()
    edge = edge_scorer_for(ctx.frame)
    ctx.edge_state = (edge, edge.prepare(ctx.frame))
    res = wide_search(edge, ctx.edge_state[1], T, config, progress=None if ctx.progress is None else
                      ctx.tick(ctx.done))
    ctx.wide = res.summary()
    ctx.timings["wide_s"] = time.perf_counter() - t0
    ctx.done += config.trans_counts ** 3 + config.top_k
    return res.T_cam_lidar


def run_coupled(ctx: StageContext, T: np.ndarray, config: CoupledConfig) -> np.ndarray:
    """The coupled search (``edges.coupled``) from T (4, 4); keeps its prepared frame for the edge stage that
    follows."""
    t0 = time.perf_counter()
    if ctx.edge_state is None:
        edge = edge_scorer_for(ctx.frame)
        ctx.edge_state = (edge, edge.prepare(ctx.frame))
    res = coupled_search(*ctx.edge_state, T, config, progress=None if ctx.progress is None else ctx.tick(ctx.done))
    ctx.coupled = {**res.summary(), "config": config.to_dict()}  # the guard refits with the same config
    ctx.timings["coupled_s"] = time.perf_counter() - t0
    ctx.done += config.n_grids
    return res.T_cam_lidar


def stage_scorer(ctx: StageContext, stage: Stage, T: np.ndarray, tail: TailConfig | None):
    """(scorer, prepared) for ``stage`` starting at T: the wide search's edge state when it ran, else a new scorer
    (phase views for a feature scorer's tail) prepared on the stage's view of the frame."""
    if stage.scorer == "edge" and ctx.edge_state is not None:
        return ctx.edge_state  # the same scorer and frame: edge detection already done
    t0 = time.perf_counter()
    view = ctx.frame
    if stage.scorer in FEATURE_SCORERS:
        if ctx.net_frame is None:
            ctx.net_frame = learned_frame(ctx.frame, ctx.model.data, ctx.seed)
        view = ctx.net_frame
    ctx.timings["views_s"] += time.perf_counter() - t0
    scorer = (edge_scorer_for(ctx.frame) if isinstance(ctx.frame, MultiFrame)
              else make_scorer(stage.scorer, ctx.model, T, ctx.cost_volume, ctx.features, level=stage.role == "fine"))
    if tail is not None and tail.views > 1 and stage.scorer in FEATURE_SCORERS and ctx.features is None:
        scorer = PhaseViewScorer(scorer, phase_offsets(tail.views, ctx.model.model.cfg.feature_stride))
    return scorer, scorer.prepare(view)


def run_stage(ctx: StageContext, stage: Stage, T: np.ndarray, paths: int, tail: TailConfig | None):
    """One retrieval stage from T: (StageRun, scorer, prepared)."""
    t0 = time.perf_counter()
    scorer, prepared = stage_scorer(ctx, stage, T, tail)
    t_prepare = time.perf_counter() - t0
    ctx.timings["prepare_s"] += t_prepare
    t0 = time.perf_counter()
    trace = retrieve(scorer, None, T, stage.schedule, prepared=prepared, T_gt=ctx.T_gt, method=stage.scorer,
                     progress=ctx.tick(ctx.done), hypotheses=paths, tail=tail)
    ctx.timings["retrieve_s"] += time.perf_counter() - t0
    ctx.done += iterations_run(stage.schedule, paths, tail)
    trace.t_prepare_s = t_prepare
    return StageRun(stage, trace, time.perf_counter() - t0 + t_prepare), scorer, prepared
