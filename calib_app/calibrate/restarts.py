"""Restarts after an edge stage: the edge plan restarted near the result (``edges.repeatability``), their spread
reported per camera axis, and the best-rated end kept when it passes the run's own guard."""

from __future__ import annotations

import time

import numpy as np

from calib_app.calibrate.guard import start_guard
from calib_app.calibrate.plan import search_level
from calib_app.calibrate.result import CalibrationResult
from calib_app.edges.repeatability import RepeatabilityConfig, best_of_restarts, repeatability


def keep_best_restart(result: CalibrationResult, rep) -> None:
    """After ``repeatability.repeatability`` on result (its ``edge_state``): keep the best-rated of the result and
    the restarts' ends (``best_of_restarts``) that passes the run's own guard (``start_guard``); records ``kept``
    and ``self_scores`` in ``result.repeatability``. A run that kept its start (reverted) stays as it is."""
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
