"""Active pose retrieval (MaFreeI2P's inference iteration): sample around the centre, score, move to the best, shrink.

Guarantees: the zero offset (the centre) is a candidate of every iteration and ties go to it, so each iteration's
choice scores at least as well as its centre; at the end, T_final is scored against T_init at the last level and
T_init is kept if it scores better (scale-aware scorers rate differently per level), so a run never ends worse, in
the scorer's own terms, than it started.

Several hypotheses (``hypotheses=K``, our addition to the seed's single path): the first iteration sees the whole
search space at its coarsest, where a street looks much the same ahead and behind, so one argmax may pick the wrong
basin for good. K > 1 keeps the K best first-iteration candidates that lie outside each other's next search range,
runs the remaining iterations from each, and keeps the path whose last iteration scores best (all paths end on the
same last level, so their scores compare). The trace holds the winning path; ``trace.hypotheses`` lists them all.
"""

from __future__ import annotations

import time
from contextlib import nullcontext
from typing import Any, Callable

import numpy as np

from calib_app.geometry.se3 import is_rigid
from calib_app.retrieval.frames import Frame
from calib_app.retrieval.sampling import sample_candidates
from calib_app.retrieval.schedule import Level, Schedule, load_schedule
from calib_app.retrieval.scorers import Scorer, SearchLevel
from calib_app.retrieval.tail_consensus import TailConfig, mean_pose, tail_iterations, tail_starts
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


def path_count(schedule: Schedule, hypotheses: int) -> int:
    """Paths ``retrieve`` follows: ``hypotheses``, at most the first level's candidates, 1 for a one-level schedule."""
    return max(1, min(int(hypotheses), schedule.levels[0].n_candidates)) if schedule.n_iterations > 1 else 1


def iterations_run(schedule: Schedule, hypotheses: int = 1, tail: TailConfig | None = None) -> int:
    """Iterations ``retrieve`` scores: the shared first one, then the remaining levels once per path, then the tail
    consensus's reruns."""
    n = schedule.n_iterations
    return n + (path_count(schedule, hypotheses) - 1) * (n - 1) + tail_iterations(schedule, tail)


def _iterate(scorer: Scorer, prepared: Any, schedule: Schedule, k: int, T_center: np.ndarray) -> IterationRecord:
    """One iteration: sample level k around T_center, score, choose (ties keep the centre)."""
    level = schedule.levels[k]
    grid = sample_candidates(T_center, level)
    t0 = time.perf_counter()
    level_k = _search_level(schedule, k, grid.T_center)
    scores = _checked_scores(scorer.score(prepared, grid.T, level=level_k), grid.n, scorer)
    t_total = time.perf_counter() - t0
    best = int(np.argmax(scores))
    if scores[best] <= scores[grid.center_index]:
        best = grid.center_index  # ties keep the centre: no drift on flat scores
    tim = dict(getattr(scorer, "last_timings", None) or {})
    return IterationRecord(
        index=k, T_center=grid.T_center, level=level, T_cand=grid.T, params=grid.params, shape=grid.shape,
        scores=scores, chosen=best, center_index=grid.center_index,
        t_project_scatter_s=float(tim.get("project_s", 0.0) + tim.get("scatter_s", 0.0)),
        t_score_s=float(tim.get("score_s", t_total)), t_total_s=t_total,
        hits=int(tim.get("hits", 0)), points_considered=int(tim.get("points_considered", 0)))


def distinct_seeds(record: IterationRecord, next_level: Level, k: int) -> list[int]:
    """Up to k candidate indices of ``record``, best score first (its chosen one first), by greedy non-maximum
    suppression against the next level's search range: first candidates whose rotation lies outside the next level's
    largest rotation range of every kept one (the coarse level's typical mistake is the heading: ahead vs behind),
    then, to fill up, candidates outside the next level's rotation OR translation range of every kept one."""
    r_lim = np.radians(max(next_level.rot_range_deg)) + 1e-9
    t_lim = max(next_level.trans_range_m) + 1e-9
    finite = np.isfinite(record.scores)
    order = [record.chosen] + [int(i) for i in np.argsort(-record.scores, kind="stable")
                               if i != record.chosen and finite[i]]
    R, t = record.T_cand[:, :3, :3], record.T_cand[:, :3, 3]
    kept: list[int] = []
    for rotation_only in (True, False):
        for i in order:
            if len(kept) == k:
                return kept
            if i in kept:
                continue
            if kept:
                cos = (np.einsum("kab,ab->k", R[kept], R[i]) - 1.0) / 2.0  # trace(R_k^T R_i) = 1 + 2 cos(angle)
                near = np.arccos(np.clip(cos, -1.0, 1.0)) <= r_lim
                if not rotation_only:
                    near &= np.linalg.norm(t[kept] - t[i], axis=1) <= t_lim
                if near.any():
                    continue
            kept.append(i)
    return kept


def retrieve(scorer: Scorer, frame: Frame | None, T_init: np.ndarray, schedule: Schedule | str, *,
             prepared: Any = None, n_iterations: int | None = None, progress: Progress | None = None,
             T_gt: np.ndarray | None = None, method: str | None = None, hypotheses: int = 1,
             tail: TailConfig | None = None) -> Trace:
    """Run the schedule from ``T_init`` (4, 4) T_cam_lidar and return the Trace (T_final = trace.T_final).

    scorer: any ``Scorer``; frame: passed to ``scorer.prepare`` unless ``prepared`` is given (then frame may be None);
    schedule: a Schedule or a name/path for ``load_schedule``; n_iterations: run only the first levels;
    progress(done, total) is called after each iteration; T_gt (optional) is stored for errors_vs;
    hypotheses: paths followed from the first iteration (see the module docstring; 1 = the seed's search);
    tail: a tail_consensus.TailConfig: T_final becomes the mean of the winner's end and reruns of the last levels
    (recorded in ``trace.consensus``; the iterations stay the winner's path), before the guard. None = off.
    """
    if int(hypotheses) < 1:
        raise ValueError(f"hypotheses must be >= 1, got {hypotheses}")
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
    n = schedule.n_iterations
    k_paths = path_count(schedule, hypotheses)
    total = iterations_run(schedule, hypotheses, tail)
    done = [0]

    def step(k: int, T_center: np.ndarray) -> IterationRecord:
        rec = _iterate(scorer, prepared, schedule, k, T_center)
        done[0] += 1
        if progress is not None:
            progress(done[0], total)
        return rec

    first = step(0, T_init)
    seeds = distinct_seeds(first, schedule.levels[1], k_paths) if k_paths > 1 else [first.chosen]
    paths = []
    for seed in seeds:
        records, T_center = [], first.T_cand[seed]
        for k in range(1, n):
            records.append(step(k, T_center))
            T_center = records[-1].T_chosen
        paths.append((records, T_center))
    finals = [recs[-1].chosen_score if recs else first.scores[seed] for (recs, _), seed in zip(paths, seeds)]
    win = int(np.argmax(finals))  # ties: the earlier seed, i.e. the better first-iteration score
    first.chosen = int(seeds[win])
    trace.iterations = [first] + paths[win][0]
    T_center = paths[win][1]
    if k_paths > 1:
        trace.hypotheses = [{"seed": int(sd), "final_score": float(sc), "T_final": np.array(T, copy=True),
                             "chosen": i == win} for i, (sd, sc, (_, T)) in enumerate(zip(seeds, finals, paths))]
    T_final = T_center
    if tail is not None and tail.restarts:
        def tick() -> None:
            done[0] += 1
            if progress is not None:
                progress(done[0], total)

        T_final, trace.consensus = tail_consensus(scorer, prepared, schedule, T_final, tail, progress=tick)
        if trace.consensus:  # which iteration's choice the reruns started around (a merged trace has more)
            trace.consensus["after_iteration"] = trace.n_iterations
    if not np.array_equal(T_final, T_init):
        level = _search_level(schedule, n - 1, T_init)
        final_s, init_s = _checked_scores(scorer.score(prepared, np.stack([T_final, T_init]), level=level), 2, scorer)
        reverted = bool(init_s > final_s)
        trace.guard = {"init_score": float(init_s), "final_score": float(final_s), "reverted": reverted}
        if reverted:
            T_final = T_init
    else:
        s = trace.iterations[-1].center_score
        trace.guard = {"init_score": s, "final_score": s, "reverted": False}
    trace.T_final = np.array(T_final, copy=True)
    return trace


def tail_consensus(scorer, prepared, schedule: Schedule, T: np.ndarray, config: TailConfig = TailConfig(),
                   progress=None) -> tuple[np.ndarray, dict]:
    """Rerun ``schedule``'s levels from ``from_level`` on from each start of ``tail_starts`` and return the mean
    pose (4, 4) of T and the ends, with a record {"restarts", "from_level", "ends" (R + 1 nested 4x4 lists, T
    first), "scores" (each end's last-level score; T's is None)}. A schedule too short to rerun returns T and {}.
    With a ``phase_views.PhaseViews`` prepared state, rerun r reads view (r + 1) % n_views (the record gains
    "views"); the caller's view stays active otherwise. progress() is called after every rerun iteration."""
    T = np.asarray(T, dtype=np.float64)
    if tail_iterations(schedule, config) == 0:
        return T.copy(), {}
    tail = schedule.replace(name=f"{schedule.name}-tail", levels=schedule.levels[config.from_level:])
    ends, scores = [T], [None]
    n_views = int(getattr(prepared, "n_views", 1))  # phase_views.PhaseViews: rerun r reads view (r + 1) % n_views
    for r, S in enumerate(tail_starts(T, schedule, config)):
        with prepared.select((r + 1) % n_views) if n_views > 1 else nullcontext():
            tr = retrieve(scorer, None, S, tail, prepared=prepared,
                          progress=None if progress is None else (lambda d, n: progress()))
        ends.append(tr.T_final)  # after the rerun's own guard, as measured
        scores.append(float(tr.iterations[-1].chosen_score))
    T_mean = mean_pose(np.stack(ends))
    record = {"restarts": int(config.restarts), "from_level": int(config.from_level),
              "ends": [np.asarray(E).tolist() for E in ends], "scores": scores}
    if n_views > 1:
        record["views"] = n_views
    return T_mean, record
