"""``calibrate_frame``: one frame (or several of one rig) to a CalibrationResult, through auto's strategies when they
apply; ``calibrate_moving``: the same on the cloud de-skewed for a moving rig, the best-rated speed kept."""

from __future__ import annotations

import numpy as np

from calib_app.calibrate.config import CalibrateConfig, Progress
from calib_app.calibrate.inputs import LearnedModel
from calib_app.calibrate.result import CalibrationResult
from calib_app.calibrate.strategies import found_path, start_hypothesis_applies, with_start_hypothesis
from calib_app.edges.multi_frame import edge_scorer_for
from calib_app.edges.pick import pick_by_edge_score
from calib_app.retrieval.frames import deskewed_frames


def calibrate_frame(frame, T_init: np.ndarray | None = None, config: CalibrateConfig = CalibrateConfig(),
                    model: LearnedModel | None = None, *, T_gt: np.ndarray | None = None, net_frame=None,
                    features: dict | None = None, progress: Progress | None = None) -> CalibrationResult:
    """Calibrate one Frame (LiDAR-frame points, full image) or a MultiFrame (several frames of the rig, one
    extrinsic; the edge scorer only) from T_init (4, 4) or without a guess (None). ``calibrate_once``'s arguments;
    auto's strategies (``strategies``) run when they apply. Raises CalibrationFailed when the scores were flat."""
    kwargs = dict(T_gt=T_gt, net_frame=net_frame, features=features, progress=progress)
    if start_hypothesis_applies(frame, T_init, config):
        return with_start_hypothesis(frame, config, model, **kwargs)
    return found_path(frame, T_init, config, model, **kwargs)


def calibrate_moving(frame, T_init: np.ndarray | None = None, speeds: tuple[float, ...] = (0.0,),
                     sweep_hz: float = 10.0, clockwise: bool = True, progress: Progress | None = None,
                     config: CalibrateConfig = CalibrateConfig(),
                     model: LearnedModel | None = None) -> CalibrationResult:
    """``calibrate_frame`` on the cloud de-skewed for a rig moving forward (calib_app.io.deskew).

    speeds: the settings to try, each a forward speed in m/s for every frame or a tuple with one per frame
    (``deskew.parse_frame_speeds``); one setting runs once, several run once each and the result whose outlines the
    edge scorer rates best (``edges.pick.pick_by_edge_score``) is kept."""
    speeds = tuple(tuple(float(x) for x in v) if isinstance(v, tuple) else float(v) for v in speeds) or (0.0,)
    views = [deskewed_frames(frame, v, sweep_hz, clockwise) for v in speeds]
    results = []
    for k, view in enumerate(views):
        step = None if progress is None else (lambda d, n, k=k: progress(k * n + d, len(views) * n))
        results.append(calibrate_frame(view, T_init, config, model, progress=step))
    best, scores = 0, None
    if len(results) > 1:
        scorer = edge_scorer_for(frame)
        states = [r.edge_state[1] if r.edge_state is not None else scorer.prepare(v) for v, r in zip(views, results)]
        best, s = pick_by_edge_score(scorer, [(p, r.T_cam_lidar) for p, r in zip(states, results)])
        scores = {str(v): sc for v, sc in zip(speeds, s)}
    result = results[best]
    chosen = speeds[best]
    result.ego_speed_mps, result.ego_speed_scores = list(chosen) if isinstance(chosen, tuple) else chosen, scores
    result.timings["total_s"] = float(sum(r.timings.get("total_s", 0.0) for r in results))
    return result
