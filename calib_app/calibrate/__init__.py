"""Calibration: files -> Frame -> scorer(s) -> pose retrieval -> guard -> calibration YAML, trace and a JSON result.

Modules: ``config`` (CalibrateConfig, checks), ``inputs`` (files, checkpoint, the network's view), ``plan`` (stages),
``stage`` (one stage and its scorer), ``guard``, ``once`` (``calibrate_once``: one plan), ``strategies`` (auto's
start hypothesis and turned heading around it), ``pipeline`` (``calibrate_frame``, ``calibrate_moving``),
``restarts``, ``evidence`` (the held-out guard), ``result``, ``job`` (``run_calibrate``: the command).

Stages (``plan.plan_stages``), each one ``calib_app.retrieval.retrieve`` run with one scorer and one schedule:

    method     no initial guess (--init absent)             with an initial guess
    learned    learned, paper schedule (global)             learned, fine schedule (6-DoF)
    edge       edge, paper schedule                         edge, fine schedule (+ refine)
    distance   distance, paper schedule                     distance, fine schedule
    auto       learned paper (edge paper when no            edge fine (+ refine)
               checkpoint is found), then edge fine (+ refine)

Without an initial guess the search starts from ``T_CAM_LIDAR_AXES``: the camera looking along the LiDAR's +x axis
with LiDAR z up (camera y down) and both at the same place; the paper schedule then searches the full circle of yaw
and +-10 m on the ground plane, as MaFreeI2P does. "+ refine": when ``calib_app.edges.refine`` exists (its
``refine_point_to_line``: robust point-to-line LM on LiDAR outlines vs image edges), it follows an edge fine stage
(the training-free method is grid + LM: the edge scorer's own schedule leaves translation to it). The edge stage's
default schedule is ``calib_app.edges.scorer.fine_schedule()`` when that module
offers one (the scorer's own coarse-to-fine plan), else the engine's ``fine``.

Inputs per scorer (one Frame each, all in the LiDAR frame so that every stage searches T_cam_lidar directly):
    edge       the whole scan and the full image with the camera as read; a distorted camera is passed as is (the
               edge scorer projects with the distortion model).
    learned,   the checkpoint's protocol view: the image undistorted with cv2 (same K), resized and centre-cropped
    distance   as the network was trained (train_config.data: e.g. x0.25 and 80x256), the scan voxelised and sampled
               to ``num_points``. The network sees the points in the stage's start camera frame (``p = T_start @
               p_lidar``, as in the ``paper``/``calib`` protocols; a fine stage also levels them on their fitted
               ground), the engine projects the LiDAR-frame points.
The guard: after the last stage the result is scored against its reference pose with the last stage's scorer at its
last level; the reference is kept (and ``reverted`` set) if it scores better, so a run never ends worse, in the
scorer's terms, than it started. The reference is the starting pose, except after a global stage: there it is the
global stage's result (the fine stages' start; the global stage's own guard already compared it with the start in
its scorer's terms). The edge scorer rates poses on the outline points visible from the reference pose, so a
start 90 deg away would be judged on points the result does not even see. After a global stage the fine stages
must also stay within ``GLOBAL_TRUST_ROT_DEG`` of its rotation, else its result is kept (``guard_note`` says why).
"""


from calib_app.calibrate.config import (
                                        FEATURE_SCORERS,
                                        GLOBAL_HYPOTHESES,
                                        GLOBAL_TAIL_RESTARTS,
                                        GLOBAL_TAIL_VIEWS,
                                        GLOBAL_TRUST_ROT_DEG,
                                        METHODS,
                                        SEARCHES,
                                        SHIPPED_CHECKPOINT,
                                        T_CAM_LIDAR_AXES,
                                        CalibrateConfig,
                                        CalibrationFailed,
                                        TailSettings,
                                        check_hypotheses,
                                        check_search,
                                        check_tail_restarts,
                                        default_search,
)
from calib_app.calibrate.evidence import apply_evidence
from calib_app.calibrate.guard import start_guard
from calib_app.calibrate.inputs import (
                                        CalibrationInputs,
                                        LearnedModel,
                                        default_checkpoint,
                                        learned_frame,
                                        load_inputs,
                                        load_learned_model,
                                        resolve_checkpoint,
                                        undistorted_image,
)
from calib_app.calibrate.job import CalibrateJob, check_job, check_output, run_calibrate
from calib_app.calibrate.once import calibrate_once
from calib_app.calibrate.pipeline import calibrate_frame, calibrate_moving
from calib_app.calibrate.plan import Stage, default_fine_schedule, plan_stages, search_level
from calib_app.calibrate.restarts import apply_restarts, keep_best_restart
from calib_app.calibrate.result import CalibrationResult, StageRun
from calib_app.calibrate.stage import PointsInStartFrame, make_scorer
from calib_app.calibrate.strategies import keep_better_heading, keep_better_start, turned_round

__all__ = [
    "FEATURE_SCORERS", "GLOBAL_HYPOTHESES", "GLOBAL_TAIL_RESTARTS", "GLOBAL_TAIL_VIEWS", "GLOBAL_TRUST_ROT_DEG",
    "METHODS", "SEARCHES", "SHIPPED_CHECKPOINT", "T_CAM_LIDAR_AXES", "CalibrateConfig", "CalibrateJob",
    "CalibrationFailed", "CalibrationInputs", "CalibrationResult", "LearnedModel", "PointsInStartFrame", "Stage",
    "StageRun", "TailSettings", "apply_evidence", "apply_restarts", "calibrate_frame", "calibrate_moving",
    "calibrate_once",
    "check_hypotheses", "check_job", "check_output", "check_search", "check_tail_restarts", "default_checkpoint",
    "default_fine_schedule", "default_search",
    "keep_best_restart", "keep_better_heading", "keep_better_start", "learned_frame", "load_inputs",
    "load_learned_model", "make_scorer", "plan_stages", "resolve_checkpoint", "run_calibrate", "search_level",
    "start_guard", "turned_round", "undistorted_image",
]
