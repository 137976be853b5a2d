"""``calibrate_frame``: one frame (or several of one rig) to a CalibrationResult, through auto's strategies when they
apply; ``calibrate_moving``: the same on the cloud de-skewed for a moving rig, the best-rated speed kept;
``found_start``: without a guess over several frames, the start that the no-guess path finds on the first one."""

from __future__ import annotations

import dataclasses

import numpy as np

from calib_app.calibrate.config import T_CAM_LIDAR_AXES, CalibrateConfig, Progress, default_search
from calib_app.calibrate.inputs import LearnedModel
from calib_app.calibrate.result import CalibrationResult
from calib_app.calibrate.strategies import found_path, start_hypothesis_applies, with_start_hypothesis
from calib_app.edges.multi_frame import edge_scorer_for
from calib_app.edges.pick import pick_by_edge_score
from calib_app.retrieval.frames import MultiFrame, deskewed_frames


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


def found_start(frame: MultiFrame, speeds: tuple = (0.0,), sweep_hz: float = 10.0, clockwise: bool = True,
                progress: Progress | None = None, config: CalibrateConfig = CalibrateConfig(),
                model: LearnedModel | None = None, search: str | None = None,
                ) -> tuple[np.ndarray, CalibrateConfig, CalibrationResult, dict]:
    """``auto`` without a guess over several frames of one rig: (the start of the several-frame edge path, that
    path's config (``search``, the user's, else ``default_search`` with a guess), the no-guess run on the first
    frame, the choice record).

    The no-guess path (the learned global stage, the wide edge search and auto's strategies; ``config``) runs on the
    first frame alone, de-skewed at each setting's first speed. Its candidates (``start_candidates``) are then rated
    by the edge self-score over every frame, which picks far better than one frame's: on real rigs one frame's
    rating put a camera turned round first (the self-score of few outline points reaches 1.0), the ten frames' the
    right heading (docs/benchmarks-real.md, "No guess over several frames")."""
    first_speeds = tuple(v[0] if isinstance(v, tuple) else v for v in speeds) or (0.0,)
    first = calibrate_moving(frame.frames[0], None, first_speeds, sweep_hz, clockwise, progress, config, model)
    names, cands = start_candidates(first)
    scorer = edge_scorer_for(frame)
    prepared = scorer.prepare(frame)
    best, scores = pick_by_edge_score(scorer, [(prepared, T) for T in cands])
    several = dataclasses.replace(config, search=search or default_search(config.method, True, len(frame.frames)))
    return cands[best], several, first, {"kept": names[best], "self_scores": dict(zip(names, scores))}


def start_candidates(first: CalibrationResult) -> tuple[list[str], list[np.ndarray]]:
    """(names, T_cam_lidar (4, 4) each): a no-guess run's result, the paths it did not keep (the default start's,
    the camera turned round), the default start itself (camera along LiDAR +x), and the first three with the camera
    centre at the LiDAR origin (a camera within a few tens of centimetres of the LiDAR, where the global stage's
    translation is metres off)."""
    names, cands = ["result"], [first.T_cam_lidar]
    for key in ("start_choice", "heading_choice"):
        other = (getattr(first, key) or {}).get("other_T_cam_lidar")
        if other is not None:
            names.append(key.split("_")[0] + "_path")
            cands.append(np.asarray(other, dtype=np.float64))
    for n, T in list(zip(names, cands)):
        C = T.copy()
        C[:3, 3] = 0.0
        names.append(n + "_at_origin")
        cands.append(C)
    names.append("default_start")
    cands.append(T_CAM_LIDAR_AXES.copy())
    return names, cands
