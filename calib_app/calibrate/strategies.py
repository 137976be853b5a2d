"""auto's strategies, each a named wrapper around ``calibrate_once`` that runs a second path and keeps the better
(``pick_path``: the edge scorer's rating, the fraction of each pose's own outline weight on image edges; between the
two headings, the LiDAR intensity's where the cloud has one):

- ``with_start_hypothesis``: without a guess, also the wide edge search from the default start (camera along
  LiDAR +x), as if it were a rough guess (``keep_better_start``);
- ``with_turned_heading``: after a global stage, also the wide edge search from its result turned 180 deg about the
  camera's y axis (``keep_better_heading``): ahead and behind look alike to the network's coarse maps.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from calib_app.calibrate.config import T_CAM_LIDAR_AXES, CalibrateConfig, CalibrationFailed, Progress, half_bar
from calib_app.calibrate.evidence import frames_of, intensity_self_scores
from calib_app.calibrate.inputs import LearnedModel
from calib_app.calibrate.once import calibrate_once
from calib_app.calibrate.result import CalibrationResult
from calib_app.edges.multi_frame import edge_scorer_for
from calib_app.edges.pick import pick_by_edge_score
from calib_app.retrieval.frames import MultiFrame


def _edge_path(config: CalibrateConfig) -> CalibrateConfig:
    """The second path's settings: the edge method with the wide search, no strategies of its own."""
    return dataclasses.replace(config, method="edge", search="wide", global_search=None, start_hypothesis=False,
                               heading_flip=False, wide=None, cost_volume=None)


def start_hypothesis_applies(frame, T_init, config: CalibrateConfig) -> bool:
    return (T_init is None and config.start_hypothesis and config.method == "auto"
            and not isinstance(frame, MultiFrame) and config.global_search in (None, True)
            and config.search in (None, "wide"))


def turned_heading_applies(frame, T_init, config: CalibrateConfig) -> bool:
    return (config.heading_flip and config.method == "auto" and not isinstance(frame, MultiFrame)
            and config.is_global(T_init) and config.search in (None, "wide"))


def with_start_hypothesis(frame, config: CalibrateConfig, model: LearnedModel | None = None, *, T_gt=None,
                          net_frame=None, features=None, progress: Progress | None = None) -> CalibrationResult:
    """auto without a guess: the global path (with its turned heading) and the edge path from the default start."""
    found_cfg = dataclasses.replace(config, start_hypothesis=False)
    via_global = found_path(frame, None, found_cfg, model, T_gt=T_gt, net_frame=net_frame, features=features,
                            progress=half_bar(progress, 0))
    via_start = calibrate_once(frame, T_CAM_LIDAR_AXES, _edge_path(config), None, T_gt=T_gt,
                               progress=half_bar(progress, 1))
    return keep_better_start(frame, via_global, via_start)


def with_turned_heading(frame, T_init, config: CalibrateConfig, model: LearnedModel | None = None, *, T_gt=None,
                        net_frame=None, features=None, progress: Progress | None = None) -> CalibrationResult:
    """auto with a global stage: that path, and the edge path from its result turned round."""
    plain = dataclasses.replace(config, start_hypothesis=False, heading_flip=False)
    found = calibrate_once(frame, T_init, plain, model, T_gt=T_gt, net_frame=net_frame, features=features,
                           progress=half_bar(progress, 0))
    try:
        turned = calibrate_once(frame, turned_round(found.T_cam_lidar), _edge_path(plain), None, T_gt=T_gt,
                                progress=half_bar(progress, 1))
    except CalibrationFailed:  # nothing of the scan in view behind (a forward-looking LiDAR): keep the found one
        found.heading_choice = {"kept": "found", "edge_self_scores": None, "other_T_cam_lidar": None}
        if progress is not None:
            progress(2000, 2000)
        return found
    return keep_better_heading(frame, found, turned)


def found_path(frame, T_init, config: CalibrateConfig, model: LearnedModel | None = None, **kwargs):
    """The run's own path: with the turned heading when it applies, else the plan alone."""
    if turned_heading_applies(frame, T_init, config):
        return with_turned_heading(frame, T_init, config, model, **kwargs)
    return calibrate_once(frame, T_init, config, model, **kwargs)


def pick_path(frame, results: tuple[CalibrationResult, CalibrationResult], intensity: bool) -> tuple[int, dict]:
    """Which of two results of one frame to keep, and the record of why: {"edge_self_scores": [a, b],
    "intensity_scores": [a, b] or None, "decided_by": "edge" | "intensity"}.

    The edge rating (``_pick_by_edge``) decides, unless ``intensity`` and the cloud has a usable one: then 1 - NID of
    LiDAR intensity against the image, each pose over the points it sees (``calibrate.evidence.
    intensity_self_scores``), an objective that shares nothing with the edges. ``keep_better_heading`` asks for it:
    between a camera and the same camera turned round, the edge rating on real frames rates outlines that land on
    clutter about as high as the right ones (KITTI raw frame 20: the turned camera, 174 deg off, 0.378 against 0.236;
    docs/training.md, "How long a calibration without a guess takes"). Between the global path and the default start
    the intensity was also tried and not kept: on KITTI object frame 000002 it rated a pose 92 deg off 3.7 times
    as high as the right one (docs/history.md)."""
    best, edge = _pick_by_edge(frame, results)
    record = {"edge_self_scores": edge, "intensity_scores": None, "decided_by": "edge"}
    nid = intensity_self_scores(frames_of(frame), [r.T_cam_lidar for r in results]) if intensity else None
    if nid is not None:
        best = int(np.argmax(nid))
        record.update(intensity_scores=nid, decided_by="intensity")
    return best, record


def _pick_by_edge(frame, results: tuple[CalibrationResult, CalibrationResult]) -> tuple[int, list[float]]:
    """Which of two results of one frame the edge scorer rates best (``edges.pick.pick_by_edge_score``: the fraction of
    each pose's outline weight on image edges, each anchored at itself), and both scores; reuses an edge stage's
    prepared frame when one ran."""
    state = results[1].edge_state or results[0].edge_state
    scorer, prepared = state if state is not None else (edge_scorer_for(frame), None)
    prepared = scorer.prepare(frame) if prepared is None else prepared
    return pick_by_edge_score(scorer, [(prepared, r.T_cam_lidar) for r in results])


def keep_better_start(frame, via_global: CalibrationResult, via_start: CalibrationResult) -> CalibrationResult:
    """Of ``auto``'s two paths without a guess, the better by ``pick_path``.

    via_global: the learned (or edge) global stage, the wide search around its result, the edge plan; via_start:
    the wide search and the edge plan around the default start T_CAM_LIDAR_AXES (camera along LiDAR +x), as for a
    rough guess. On synthetic scenes the first finds the pose from anywhere; on real KITTI frames the synthetic-only
    network ended 12-81 deg off (the real-trained default registers about a fifth of the real test pairs) while
    their cameras do look along LiDAR +x
    (docs/method.md, "How calibrate puts them together"). The kept result says which it was in ``start_choice``."""
    best, why = pick_path(frame, (via_global, via_start), intensity=False)
    kept = (via_global, via_start)[best]
    kept.start_choice = {"kept": ("global", "start")[best], **_named(why, ("global", "start")),
                         "other_T_cam_lidar": (via_start, via_global)[best].T_cam_lidar.tolist()}
    kept.T_init = None  # the default start was not the user's guess
    kept.timings["total_s"] = float(via_global.timings.get("total_s", 0.0) + via_start.timings.get("total_s", 0.0))
    return kept


def turned_round(T_cam_lidar: np.ndarray) -> np.ndarray:
    """(4, 4) the same camera centre, the camera turned 180 deg about its own y axis (down): looking behind."""
    return np.diag([-1.0, 1.0, -1.0, 1.0]) @ np.asarray(T_cam_lidar, dtype=np.float64)


def keep_better_heading(frame, found: CalibrationResult, turned: CalibrationResult) -> CalibrationResult:
    """Of ``auto``'s global path and the edge path from its result turned round, the better by ``pick_path``: the
    intensity decides where the cloud has one, else the edge rating.

    A street or a parking lot looks alike ahead and behind at the network's 20x64 maps: on two unseen synthetic
    sets every paper-protocol failure of the learned global stage (12 of 100 each) ends 146-179 deg off
    (docs/benchmarks.md), with the camera centre near the truth. At full resolution the two headings can be told
    apart. The kept result says which it was in ``heading_choice``; T_init stays the caller's, and a kept
    turned path's stages begin with the global stage it was turned from, so its iterations are the found path's
    in number (the trace steps from the global stage's end to the turned start)."""
    best, why = pick_path(frame, (found, turned), intensity=True)
    kept = (found, turned)[best]
    if best:  # the run is the global stage, then the edge path from its result turned round (traces, eval's rows)
        kept.stages = [s for s in found.stages if s.stage.role == "global"] + kept.stages
        kept.T_guard = kept.T_start  # the turned start: what its guard compared with (it has no global stage)
        kept.T_start = found.T_start
    kept.heading_choice = {"kept": ("found", "turned")[best], **_named(why, ("found", "turned")),
                           "other_T_cam_lidar": (turned, found)[best].T_cam_lidar.tolist()}
    kept.T_init = found.T_init
    kept.timings["total_s"] = float(found.timings.get("total_s", 0.0) + turned.timings.get("total_s", 0.0))
    return kept


def _named(why: dict, names: tuple[str, str]) -> dict:
    """pick_path's record with each pair of scores keyed by the paths' names."""
    out = {"decided_by": why["decided_by"]}
    for key in ("edge_self_scores", "intensity_scores"):
        out[key] = None if why[key] is None else dict(zip(names, why[key]))
    return out
