"""The last word on an edge run from a guess: the held-out guard (``edges.evidence``) with the run's own edge plan as
the fit, and the per-axis uncertainty of the result."""

from __future__ import annotations

import time

import numpy as np

from calib_app.calibrate.result import CalibrationResult
from calib_app.edges.evidence import EvidenceConfig, axis_uncertainty, guarded_walk
from calib_app.edges.refine import retrieve_and_refine


def apply_evidence(result: CalibrationResult, config: EvidenceConfig | None = None) -> dict | None:
    """Keep the result, its rotation alone or the start of an edge run started from a guess (``--init``, fine
    search), as held-out data support (``edges.evidence.guarded_walk``, the fit: ``retrieve_and_refine`` with the
    last stage's schedule); record the decision, the test and the uncertainty in ``result.evidence``; on "start" set
    ``reverted``, ``score`` and ``guard_note``, on "rotation" add the reason to ``note``. Runs without an initial
    guess, after a global stage or with the wide search get the uncertainty only. Returns result.evidence (None
    without an edge stage)."""
    config = EvidenceConfig() if config is None else config
    if result.edge_state is None or not result.stages:
        return None
    t0 = time.perf_counter()
    scorer, prepared = result.edge_state
    sched = result.stages[-1].stage.schedule
    if np.array_equal(result.T_cam_lidar, result.T_start):
        result.evidence = {"kept": "start", "reason": "the search ended at its start",
                           "uncertainty": axis_uncertainty(scorer, prepared, result.T_cam_lidar, config)}
    elif result.T_init is None or result.T_guard is not None or result.wide is not None:
        result.evidence = {"kept": "result", "reason": "no held-out check (no initial guess, or a wide or global "
                                                       "search)",
                           "uncertainty": axis_uncertainty(scorer, prepared, result.T_cam_lidar, config)}
    else:
        def fit(sc, pp, T0):
            return retrieve_and_refine(sc, None, T0, sched, prepared=pp).T_cam_lidar

        T, record = guarded_walk(scorer, prepared, result.T_start, result.T_cam_lidar, fit, config)
        result.evidence = record
        result.T_cam_lidar = T
        if record["kept"] == "start":
            result.reverted = True
            result.guard_note = record["reason"]
            result.score = result.start_score
        elif record["kept"] == "rotation":
            result.note = (result.note + "; " if result.note else "") + record["reason"]
    result.timings["evidence_s"] = time.perf_counter() - t0
    return result.evidence
