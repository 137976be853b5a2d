"""The last word on an edge run from a guess: the held-out guard (``edges.evidence``) with the run's own edge plan as
the fit, a second opinion from an objective that shares nothing with the edges (LiDAR intensity against the image,
``edges.nid``), and the per-axis uncertainty of the result.

Why the second opinion: held-out image tiles cannot see a bias that every tile shares. On a cloud without rings
(TRI DGP in the shared real data: rings from elevation bins) both halves of the image agreed on the same wrong
rotation, 6-8 deg from the truth; the intensity's NID rated both of those moves below the start, and none of the
moves that brought KITTI object or OpenCalib starts within 0.5 deg (docs/benchmarks-real.md)."""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Sequence

import numpy as np

from calib_app.calibrate.inputs import undistorted_image
from calib_app.calibrate.result import CalibrationResult
from calib_app.edges.coupled import CoupledConfig, coupled_search
from calib_app.edges.evidence import EvidenceConfig, axis_uncertainty, guarded_walk
from calib_app.edges.nid import NID
from calib_app.edges.refine import retrieve_and_refine
from calib_app.retrieval.frames import Frame, MultiFrame

# fewer points with intensity seen in a frame give that frame no say in the intensity check
MIN_INTENSITY_POINTS = 500


def intensity_check(frames: Sequence[Frame], T_start: np.ndarray, T_kept: np.ndarray) -> dict:
    """1 - NID of LiDAR intensity against the image (``edges.nid``) at T_kept and at T_start (4, 4), both over the
    points seen at T_start, averaged over the frames that have an intensity with more than one value.

    Returns {"objective", "start", "kept", "frames", "passed"}: passed is True when T_kept scores at least T_start,
    None when no frame could say (no intensity, or fewer than MIN_INTENSITY_POINTS points seen)."""
    objective, scores = NID(), []
    for prepared in _intensity_frames(objective, frames):
        state = objective.anchor(prepared, T_start)
        if len(state.anchor_points) >= MIN_INTENSITY_POINTS:
            scores.append(objective.score(state, np.stack([T_start, T_kept]).astype(np.float64)))
    out = {"objective": "1 - NID of LiDAR intensity against the image", "frames": len(scores)}
    if not scores:
        return {**out, "start": None, "kept": None, "passed": None}
    s = np.mean(scores, axis=0)
    return {**out, "start": float(s[0]), "kept": float(s[1]), "passed": bool(s[1] >= s[0])}


def intensity_self_scores(frames: Sequence[Frame], Ts: Sequence[np.ndarray]) -> list[float] | None:
    """1 - NID of LiDAR intensity against the image (``edges.nid``) of each pose T (4, 4), each over the points it
    sees itself (poses far apart see different points), averaged over the frames with a usable intensity; None when
    no frame has one, or some pose sees fewer than MIN_INTENSITY_POINTS points in every frame."""
    objective, rows = NID(), []
    for prepared in _intensity_frames(objective, frames):
        states = [objective.anchor(prepared, np.asarray(T, dtype=np.float64)) for T in Ts]
        if all(len(st.anchor_points) >= MIN_INTENSITY_POINTS for st in states):
            rows.append([float(objective.score(st, np.asarray(T, dtype=np.float64)[None])[0])
                         for st, T in zip(states, Ts)])
    return [float(v) for v in np.mean(rows, axis=0)] if rows else None


def _intensity_frames(objective: NID, frames: Sequence[Frame]):
    """The NID state of each frame whose intensity has more than one value, its image undistorted (a pinhole)."""
    for f in frames:
        if f.intensity is not None and np.ptp(np.asarray(f.intensity)) > 0:
            image, camera = undistorted_image(f.image, f.camera)
            yield objective.prepare(dataclasses.replace(f, image=image, camera=camera))


def _second_opinion(record: dict, frames: Sequence[Frame], T_start: np.ndarray, T: np.ndarray) -> np.ndarray:
    """The pose to keep after ``intensity_check`` of a move the held-out test kept: T, or T_start (and the record
    says why) when the intensity rates the move below the start."""
    check = intensity_check(frames, T_start, T)
    record["intensity"] = check
    if check["passed"] is not False:
        return T
    record["reason"] = (f"kept the start: the held-out edge check supported the move ({record['kept']}), but the "
                        f"LiDAR intensity against the image, which shares nothing with the edges, rates it below "
                        f"the start (1 - NID {check['kept']:.4f} < {check['start']:.4f})")
    record["kept"] = "start"
    return np.array(T_start, dtype=np.float64)


def frames_of(frame: Frame | MultiFrame) -> tuple[Frame, ...]:
    """The frames of a Frame (itself) or of a MultiFrame."""
    return tuple(frame.frames) if isinstance(frame, MultiFrame) else (frame,)


def apply_evidence(result: CalibrationResult, config: EvidenceConfig | None = None,
                   frames: Sequence[Frame] | None = None) -> dict | None:
    """Keep the result, its rotation alone or the start of an edge run started from a guess (``--init``, fine
    search), as held-out data support (``edges.evidence.guarded_walk``, the fit: ``retrieve_and_refine`` with the
    last stage's schedule); record the decision, the test and the uncertainty in ``result.evidence``; on "start" set
    ``reverted``, ``score`` and ``guard_note``, on "rotation" add the reason to ``note``. With ``frames`` (the
    run's frames, LiDAR frame at image time) and ``config.intensity_check``, a kept move must also pass
    ``intensity_check``, else the start is kept. With the coupled search (``edges.coupled``) the fit is that search
    and then the plan, as the run was. Runs without an initial guess, after a global stage or with the wide search
    get the uncertainty only. Returns result.evidence (None without an edge stage)."""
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
        coupled = None if result.coupled is None else CoupledConfig.from_dict(result.coupled.get("config"))

        def fit(sc, pp, T0):  # the run's own plan: the coupled search first when it ran
            T0 = T0 if coupled is None else coupled_search(sc, pp, T0, coupled).T_cam_lidar
            return retrieve_and_refine(sc, None, T0, sched, prepared=pp).T_cam_lidar

        T, record = guarded_walk(scorer, prepared, result.T_start, result.T_cam_lidar, fit, config)
        if record["kept"] != "start" and frames and config.intensity_check:
            T = _second_opinion(record, frames, result.T_start, T)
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
