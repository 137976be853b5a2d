"""Active pose retrieval (MaFreeI2P's inference iteration): sample around the centre, score, move to the best, shrink.

Guarantees: the zero offset (the centre) is a candidate of every iteration and ties go to it, so each iteration's
choice scores at least as well as its centre; at the end, T_final is scored against T_init at the last level and
T_init is kept if it scores better (scale-aware scorers rate differently per level), so a run never ends worse, in
the scorer's own terms, than it started.
"""

from __future__ import annotations

import time
from typing import Any, Callable

import numpy as np

from calib_app.geometry.se3 import is_rigid
from calib_app.retrieval.sampling import sample_candidates
from calib_app.retrieval.schedule import Schedule, load_schedule
from calib_app.retrieval.scorers import Frame, Scorer, SearchLevel
from calib_app.retrieval.trace import IterationRecord, Trace

Progress = Callable[[int, int], None]


def _search_level(schedule: Schedule, k: int, T_center: np.ndarray) -> SearchLevel:
    lv = schedule.levels[k]
    return SearchLevel(iteration=k, n_iterations=schedule.n_iterations, rot_range_deg=lv.rot_range_deg,
                       rot_step_deg=lv.rot_step_deg, trans_range_m=lv.trans_range_m, trans_step_m=lv.trans_step_m,
                       T_center=np.array(T_center, dtype=np.float64, copy=True))


def _checked_scores(scores: Any, m: int, scorer: Scorer) -> np.ndarray:
    s = np.asarray(scores, dtype=np.float64).reshape(-1)
    if s.shape != (m,):
        raise ValueError(f"{type(scorer).__name__}.score returned shape {np.shape(scores)} for {m} candidates")
    return np.where(np.isnan(s), -np.inf, s)  # a NaN never wins


def retrieve(scorer: Scorer, frame: Frame | None, T_init: np.ndarray, schedule: Schedule | str, *,
             prepared: Any = None, n_iterations: int | None = None, progress: Progress | None = None,
             T_gt: np.ndarray | None = None, method: str | None = None) -> Trace:
    """Run the schedule from ``T_init`` (4, 4) T_cam_lidar and return the Trace (T_final = trace.T_final).

    scorer: any ``Scorer``; frame: passed to ``scorer.prepare`` unless ``prepared`` is given (then frame may be None);
    schedule: a Schedule or a name/path for ``load_schedule``; n_iterations: run only the first levels;
    progress(done, total) is called after each iteration; T_gt (optional) is stored for errors_vs.
    """
    T_init = np.asarray(T_init, dtype=np.float64)
    if T_init.shape != (4, 4) or not is_rigid(T_init, 1e-6):
        raise ValueError(f"T_init must be a rigid (4, 4) transform, got shape {T_init.shape}")
    schedule = load_schedule(schedule)
    if n_iterations is not None:
        if not 1 <= n_iterations <= schedule.n_iterations:
            raise ValueError(f"n_iterations must be 1..{schedule.n_iterations}, got {n_iterations}")
        schedule = schedule.replace(levels=schedule.levels[:n_iterations])
    t0 = time.perf_counter()
    if prepared is None:
        if frame is None:
            raise ValueError("retrieve needs a frame or a prepared state")
        prepared = scorer.prepare(frame)
    t_prepare = time.perf_counter() - t0
    trace = Trace(method=method or getattr(scorer, "name", type(scorer).__name__), schedule=schedule,
                  T_init=T_init.copy(), T_final=T_init.copy(),
                  T_gt=None if T_gt is None else np.asarray(T_gt, dtype=np.float64), t_prepare_s=t_prepare)
    T_center = T_init
    n = schedule.n_iterations
    for k, level in enumerate(schedule.levels):
        grid = sample_candidates(T_center, level)
        t0 = time.perf_counter()
        level_k = _search_level(schedule, k, grid.T_center)
        scores = _checked_scores(scorer.score(prepared, grid.T, level=level_k), grid.n, scorer)
        t_total = time.perf_counter() - t0
        best = int(np.argmax(scores))
        if scores[best] <= scores[grid.center_index]:
            best = grid.center_index  # ties keep the centre: no drift on flat scores
        tim = dict(getattr(scorer, "last_timings", None) or {})
        trace.iterations.append(IterationRecord(
            index=k, T_center=grid.T_center, level=level, T_cand=grid.T, params=grid.params, shape=grid.shape,
            scores=scores, chosen=best, center_index=grid.center_index,
            t_project_scatter_s=float(tim.get("project_s", 0.0) + tim.get("scatter_s", 0.0)),
            t_score_s=float(tim.get("score_s", t_total)), t_total_s=t_total,
            hits=int(tim.get("hits", 0)), points_considered=int(tim.get("points_considered", 0))))
        T_center = grid.T[best]
        if progress is not None:
            progress(k + 1, n)
    T_final = T_center
    if not np.array_equal(T_final, T_init):
        final_s, init_s = _checked_scores(
            scorer.score(prepared, np.stack([T_final, T_init]), level=_search_level(schedule, n - 1, T_init)), 2, scorer)
        reverted = bool(init_s > final_s)
        trace.guard = {"init_score": float(init_s), "final_score": float(final_s), "reverted": reverted}
        if reverted:
            T_final = T_init
    else:
        s = trace.iterations[-1].center_score
        trace.guard = {"init_score": s, "final_score": s, "reverted": False}
    trace.T_final = np.array(T_final, copy=True)
    return trace
