"""The guard: a run never ends worse, in its last scorer's terms, than its reference pose (the start; after a
global stage that stage's result), and after a global stage the fine stages may not turn the camera more than
``GLOBAL_TRUST_ROT_DEG`` away from it. ``start_guard`` is the same test as a predicate, for restarts."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np

from calib_app.calibrate.config import GLOBAL_TRUST_ROT_DEG
from calib_app.calibrate.plan import search_level
from calib_app.calibrate.result import StageRun
from calib_app.geometry.metrics import rre_geodesic_deg


@dataclass(frozen=True)
class GuardOutcome:
    """T_cam_lidar (4, 4) kept; score / start_score: the last scorer's scores of it and of the reference; found_score:
    the score of what the search had found; reverted: the reference was kept; note: why, when not the scores."""

    T_cam_lidar: np.ndarray
    score: float
    start_score: float
    found_score: float
    reverted: bool
    note: str = ""


def flat(trace) -> bool:
    """True when every iteration scored all its candidates the same (no information in the scores)."""
    for it in trace.iterations:
        s = np.asarray(it.scores)
        s = s[np.isfinite(s)]
        if s.size and s.max() > s.min():
            return False
    return True


def _finite(x: float) -> float:
    return -np.inf if np.isnan(x) else float(x)


def final_guard(T: np.ndarray, T_ref: np.ndarray, after_global: bool, runs: list[StageRun],
                last: tuple) -> GuardOutcome:
    """Compare the result T with the reference T_ref by the last stage's (scorer, prepared, schedule) ``last``."""
    scorer, prepared, sched = last
    final_s, start_s = np.asarray(scorer.score(prepared, np.stack([T, T_ref]),
                                               level=search_level(sched, sched.n_iterations - 1, T_ref)),
                                  dtype=np.float64)
    final_s, start_s = _finite(final_s), _finite(start_s)
    found_s = final_s
    reverted = bool(start_s > final_s) and not np.array_equal(T, T_ref)
    note = ""
    if not reverted and after_global:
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
    return GuardOutcome(np.array(T, dtype=np.float64, copy=True), start_s if reverted else final_s, start_s,
                        found_s, reverted, note)


def start_guard(scorer, prepared, schedule, T_ref: np.ndarray,
                T_guard: np.ndarray | None = None) -> Callable[[np.ndarray], bool]:
    """``calibrate_frame``'s final check as a test of another pose T (4, 4): it must score at least T_ref (the start,
    or the global stage's result T_guard) by the last stage's scorer at the schedule's last level, anchored at
    T_ref, and, after a global stage, turn at most GLOBAL_TRUST_ROT_DEG from T_guard."""
    level = search_level(schedule, schedule.n_iterations - 1, T_ref)

    def accept(T: np.ndarray) -> bool:
        s = np.asarray(scorer.score(prepared, np.stack([T, T_ref]), level=level), dtype=np.float64)
        if not (np.isfinite(s[0]) and (s[0] >= s[1] or not np.isfinite(s[1]))):
            return False
        return T_guard is None or float(rre_geodesic_deg(T, T_guard)) <= GLOBAL_TRUST_ROT_DEG

    return accept
