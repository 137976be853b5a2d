"""The app's one door to the retrieval engine: scorers, runs, traces, heatmap pictures and the live score.

Everything the app knows about ``calib_app.retrieval`` goes through here, so the rest of ``calib_app/app`` works
with plain arrays. Iteration numbering follows the app's ``Iteration`` slider: k = 0 is the start (the run's
T_init), k = 1..n is the pose chosen by trace iteration k - 1.
"""

from __future__ import annotations

import threading
from pathlib import Path
from typing import Any, Callable

import numpy as np

from calib_app.app import render
from calib_app.calibrate import (
    METHODS,
    T_CAM_LIDAR_AXES,
    CalibrateConfig,
    apply_evidence,
    apply_restarts,
    calibrate_frame,
    default_checkpoint,
    default_fine_schedule,
    learned_frame,
    load_learned_model,
    make_scorer,
    search_level,
)
from calib_app.calibrate.evidence import frames_of
from calib_app.edges.evidence import EvidenceConfig
from calib_app.edges.image_edges import detect_image_edges
from calib_app.edges.lidar_edges import detect_depth_edges
from calib_app.edges.repeatability import repeatability
from calib_app.edges.scorer import EdgeScorer
from calib_app.retrieval.frames import Frame, MultiFrame
from calib_app.retrieval.scorers import build_scorer
from calib_app.retrieval.solver import retrieve
from calib_app.retrieval.tail_consensus import end_spread, mean_pose
from calib_app.retrieval.trace import Trace

AXIS_NAMES = {"rx": "rx pitch (deg)", "ry": "ry yaw (deg)", "rz": "rz roll (deg)",
              "tx": "tx (m)", "ty": "ty (m)", "tz": "tz (m)"}
AXIS_PAIRS = ("tx-tz", "ry-tx", "ry-tz", "rx-ry", "rx-rz", "ry-rz", "tx-ty", "ty-tz",
              "rx-tx", "rx-ty", "rx-tz", "ry-ty", "rz-tx", "rz-ty", "rz-tz")
# wide: the edge scorer's wide-basin search for a rough guess first; coupled: the coupled search (several frames, a
# guess degrees off) first
SCHEDULES = ("fine", "wide", "coupled", "paper")


# ---------------------------------------------------------------------------------------------------- scorers
# Runs go through the calibrate job (calib_app.calibrate.calibrate_frame), so the app and `calib-app calibrate`
# give the same result for the same method and schedule (network views, the auto plan, the final guard).
FEATURE_METHODS = ("learned", "distance")
_model_cache: dict[tuple[str, float], Any] = {}
_model_lock = threading.Lock()


def checkpoint_path() -> Path | None:
    """The shipped checkpoint, when present."""
    return default_checkpoint()


def available_methods() -> list[str]:
    """Methods the app can run here: ``edge`` (training-free), ``auto`` and, with the shipped checkpoint,
    ``learned`` and ``distance``."""
    out = []
    try:
        build_scorer("edge")
        out.append("edge")
    except (ValueError, ImportError):
        pass
    if checkpoint_path() is not None:
        out = ["learned", *out, "distance"]
    return [*out, "auto"] if "edge" in out else out


def default_method(has_init: bool) -> str:
    """The method a new session starts with: ``edge`` with an initial guess (its own rotation-first fine schedule
    and point-to-line refinement refine a guess best), and without one ``learned`` (global search) when the shipped
    checkpoint is there, else ``edge``."""
    return "learned" if not has_init and checkpoint_path() is not None else "edge"


def default_method_reason(method: str, has_init: bool) -> str:
    """Why ``default_method(has_init)`` picks ``method`` (one clause, for the CLI's message)."""
    ckpt = checkpoint_path()
    if method != default_method(has_init):
        return (f"saved in session.json when the calibration was set up; the default for it is "
                f"{default_method(has_init)}")
    if has_init:
        return ("training-free; refines the initial guess with the edge scorer's own rotation-first schedule and "
                "point-to-line refinement" + ("" if ckpt is None else
                                              f"; learned ({ckpt.name}) and auto stay in the Method menu"))
    if method == "learned":
        return f"global search with the shipped checkpoint {ckpt}"
    return "training-free; the shipped checkpoint static/checkpoints/mafree_small_real.pt is missing"


def available_schedules() -> list[str]:
    return list(SCHEDULES)


def learned_model() -> Any:
    """The shipped checkpoint's LearnedModel (loaded once; reloaded when the file changes)."""
    path = checkpoint_path()
    if path is None:
        raise ValueError("the learned and distance methods need static/checkpoints/mafree_small_real.pt, "
                         "which is missing")
    key = (str(path), path.stat().st_mtime)
    with _model_lock:
        if key not in _model_cache:
            _model_cache.clear()
            _model_cache[key] = load_learned_model(path)
        return _model_cache[key]


def make_frame(scene: Any) -> Any:
    return Frame(points=scene.points, image=scene.image, camera=scene.camera, intensity=scene.intensity,
                 ring=getattr(scene, "ring", None))


def start_pose(scene: Any) -> np.ndarray:
    """Where a run starts without an initial guess: the camera looking along the LiDAR's +x axis (as calibrate)."""
    return np.array(scene.T_init if scene.T_init is not None else T_CAM_LIDAR_AXES, dtype=np.float64)


def run(method: str, schedule: str, scene: Any, T_init: np.ndarray,
        progress: Callable[[int, int], None] | None = None, frames: list | None = None) -> Any:
    """One retrieval run on a SceneData from T_init (4, 4), as ``calib-app calibrate`` does it; returns the Trace.

    schedule ``fine`` refines around T_init with the method's own fine plan (``calibrate.default_fine_schedule``:
    for ``edge`` the rotation-first ``edge_scorer.fine_schedule()`` then point-to-line refinement; else the engine's
    6-DoF ``fine``), exactly as ``calib-app calibrate --init`` without --schedule; ``wide`` does the same after the
    edge scorer's wide-basin search (``calibrate --search wide``: for a guess up to ~10 deg / 0.5 m off; edge and
    auto only); ``paper`` is the global search (yaw
    circle, +-10 m), started at T_init; a schedule file replaces the (fine) stage's schedule. ``auto`` plans its
    own stages (learned/edge global then edge fine for ``paper``; edge fine for ``fine``).
    A method that calibrate does not plan (any scorer registered with ``register_scorer``) runs one stage. After an
    edge stage the edge plan is restarted 8 times near the result and the best-rated end kept, and a run from a
    guess ends with calibrate's held-out guard (``calibrate.evidence.apply_evidence``): the trace's ``guard`` then
    holds its ``verdict`` when it kept the start or the rotation alone.
    ``frames``: several SceneData of one camera (a rig session's frames, ``scene`` among them): the run scores them
    all with one extrinsic (calibrate's multi-frame path, a MultiFrame; the edge scorer only).
    """
    if method not in METHODS:  # any other registered scorer: one retrieval stage with it
        return retrieve(build_scorer(method), make_frame(scene), T_init, schedule, progress=progress,
                        T_gt=scene.T_gt, method=method)
    if schedule in ("wide", "coupled") and method not in ("edge", "auto"):
        raise ValueError(f"the {schedule} search runs the edge scorer: pick Method edge or auto (not {method})")
    model = learned_model() if method in FEATURE_METHODS or (method == "auto" and schedule == "paper"
                                                             and checkpoint_path() is not None) else None
    # "fine" and "paper" are calibrate's own plans (as `calib-app calibrate` without --schedule): edge's fine stage
    # is edge_scorer.fine_schedule() + refinement, not the engine's 6-DoF "fine" grid; a schedule file replaces it.
    custom = None if method == "auto" or schedule in SCHEDULES else schedule
    config = CalibrateConfig(method=method, schedule=custom, global_search=schedule == "paper",
                             # paper: calibrate's default (the wide search after auto's global stage)
                             search=None if schedule == "paper" else schedule if schedule in ("wide", "coupled")
                             else "fine")
    frame = make_frame(scene)
    if frames is not None and len(frames) > 1:
        frame = MultiFrame(tuple(make_frame(s) for s in frames))
    result = calibrate_frame(frame, np.asarray(T_init, dtype=np.float64), config, model,
                             T_gt=scene.T_gt, progress=progress)
    apply_restarts(result)  # as calibrate --restarts 8: the best-rated of the result and 8 edge-plan restarts
    apply_evidence(result, EvidenceConfig(), frames_of(frame))  # and its held-out guard, from a guess
    trace = result.merged_trace()
    if result.evidence and result.evidence.get("reason") and result.evidence.get("kept") != "result":
        trace.guard["verdict"] = str(result.evidence["reason"])  # why the start, or the rotation alone, was kept
    return trace


def check_repeatability(scene: Any, T_cam_lidar: np.ndarray) -> Any:
    """The edge plan restarted near T_cam_lidar (4, 4) on a SceneData, as ``calib-app calibrate`` does after its
    edge stage (``--restarts 8``): a ``repeatability.Repeatability``. Blocking (a worker thread)."""
    scorer = EdgeScorer()
    return repeatability(scorer, scorer.prepare(make_frame(scene)), np.asarray(T_cam_lidar, dtype=np.float64))


class _LiveScorer:
    """Scores single poses for the live score, at the last level of the method's fine schedule (the scale of the
    run's final guard).

    One prepared frame per (scene, method, reference pose). Scorers with a per-pose reference set (``edge``:
    anchored edge points, ``at_scale``) are anchored once at ``T_ref`` (the estimate), so every nudge is rated
    against the same points and the numbers are comparable; the network scorers see the points in T_ref's camera
    frame (as during a run) and get the level. ``auto`` is scored with ``edge`` (its fine stage).
    """

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._key: tuple[int, str, bytes] | None = None
        self._scorer: Any = None
        self._prepared: Any = None
        self._level: Any = None

    def __call__(self, method: str, scene: Any, T_cam_lidar: np.ndarray, T_ref: np.ndarray | None = None) -> float:
        method = "edge" if method == "auto" else method
        T = np.asarray(T_cam_lidar, dtype=np.float64)
        T_ref = T if T_ref is None else np.asarray(T_ref, dtype=np.float64)
        with self._lock:
            key = (id(scene), method, T_ref.tobytes())
            if key != self._key:
                fine = default_fine_schedule(method)
                level = search_level(fine, fine.n_iterations - 1)
                if method in FEATURE_METHODS:
                    model = learned_model()
                    self._scorer = make_scorer(method, model, T_ref, level=True)  # a fine-stage view
                    view = learned_frame(make_frame(scene), model.data)
                    self._prepared, self._level = self._scorer.prepare(view), level
                else:
                    if self._key is None or self._key[:2] != key[:2]:
                        self._scorer = make_scorer(method, None, T_ref)
                        self._base = self._scorer.prepare(make_frame(scene))
                    if hasattr(self._scorer, "at_scale"):
                        self._prepared = self._scorer.at_scale(self._base, T_ref,
                                                               np.radians(max(level.rot_step_deg)),
                                                               max(level.trans_step_m))
                        self._level = None
                    else:
                        self._prepared, self._level = self._base, level
                self._key = key
            kwargs = {} if self._level is None else {"level": self._level}
            return float(np.asarray(self._scorer.score(self._prepared, T[None], **kwargs)).reshape(-1)[0])


score_pose = _LiveScorer()


# ----------------------------------------------------------------------------------------------------- traces
def load_trace(path: str | Path) -> Any:
    return Trace.load(path)


def save_trace(trace: Any, path: str | Path) -> Path:
    """Write the trace .npz and its .json summary (both atomic)."""
    return trace.save(path)


def n_iterations(trace: Any) -> int:
    return int(trace.n_iterations)


def pose_after(trace: Any, k: int) -> np.ndarray:
    """T_cam_lidar after k iterations: k = 0 the run's start, k >= 1 the candidate iteration k - 1 chose."""
    k = int(k)
    if not 0 <= k <= trace.n_iterations:
        raise ValueError(f"k must be 0..{trace.n_iterations}, got {k}")
    return np.array(trace.T_init if k == 0 else trace.iterations[k - 1].T_chosen, dtype=np.float64)


def final_pose(trace: Any) -> np.ndarray:
    """The run's result (the last choice, or T_init when the solver's final guard kept it)."""
    return np.array(trace.T_final, dtype=np.float64)


def refined_result(trace: Any) -> np.ndarray | None:
    """The run's result when it differs from the last iteration's choice (a continuous refinement after the grid,
    as the edge method's point-to-line stage, or a global stage's tail consensus, retrieval.tail_consensus), else
    None (also when the final guard went back to the start)."""
    if trace.n_iterations == 0 or (trace.guard or {}).get("reverted"):
        return None
    T = final_pose(trace)
    return None if np.array_equal(T, trace.iterations[-1].T_chosen) else T


def consensus_at(trace: Any, k: int) -> dict[str, Any] | None:
    """The tail consensus that followed iteration k (slider numbering), else None: ``ends`` (K, 4, 4) T_cam_lidar
    (the winning path's end first, then the reruns'), ``mean`` (4, 4) their mean (the stage's result before the
    final guard), ``spread_m`` the RMS distance of the ends' camera centres from the mean's, ``restarts`` and
    ``from_level`` (retrieval.tail_consensus)."""
    c = getattr(trace, "consensus", None) or {}
    if not c or int(c.get("after_iteration", trace.n_iterations)) != int(k):
        return None
    ends = np.asarray(c["ends"], dtype=np.float64).reshape(-1, 4, 4)
    return {"ends": ends, "mean": mean_pose(ends), "spread_m": end_spread(ends), "restarts": int(c["restarts"]),
            "from_level": int(c["from_level"])}


def final_score(trace: Any) -> float | None:
    s = trace.guard.get("final_score") if trace.guard else None
    return None if s is None or not np.isfinite(s) else float(s)


def iteration_arrays(trace: Any, i: int) -> dict[str, Any]:
    """Trace iteration i: T_center (4, 4), T_candidates (M, 4, 4), scores (M,), chosen index."""
    it = trace.iterations[i]
    scores = np.asarray(it.scores, dtype=np.float64)
    return {"T_center": it.T_center, "T_candidates": it.T_cand, "scores": np.where(np.isfinite(scores), scores, np.nan),
            "chosen": int(it.chosen)}


def iteration_summary(trace: Any, i: int) -> dict[str, Any]:
    """Ranges, candidate count, best and centre score of trace iteration i, for the Iterations panel."""
    it = trace.iterations[i]
    lv = it.level
    rot = ", ".join(f"{a} ±{r:.3g}°" for a, r, n in zip(("rx", "ry", "rz"), lv.rot_range_deg, lv.rot_counts) if n > 1)
    tr = ", ".join(f"{a} ±{r:.3g} m" for a, r, n in zip(("tx", "ty", "tz"), lv.trans_range_m, lv.trans_counts)
                   if n > 1)
    out = {"ranges_text": " · ".join(x for x in (rot, tr) if x) or "none", "n_candidates": int(len(it.scores)),
           "best_score": float(it.chosen_score), "center_score": float(it.center_score),
           "grid": tuple(int(x) for x in it.shape), "seconds": float(it.t_total_s)}
    hyps = getattr(trace, "hypotheses", None)
    if i == 0 and hyps:  # a global search followed several first-iteration candidates; the trace is the winner's
        win = next(k for k, h in enumerate(hyps) if h["chosen"])
        scores = ", ".join(f"{h['final_score']:.4g}" for h in hyps)
        out["hypotheses_text"] = (f"{len(hyps)} headings followed from here to the end; kept #{win + 1} "
                                  f"(last-iteration scores {scores})")
    return out


def _heatmap_image(hm: Any, title: str) -> np.ndarray:
    if len(hm.axes) == 1:
        return render.draw_score_curve(hm.values[0], hm.scores, hm.chosen[0], title=title,
                                       x_label=AXIS_NAMES[hm.axes[0]])
    return render.draw_heatmap(hm.scores, hm.chosen, title=title, row_label=AXIS_NAMES[hm.axes[0]],
                               col_label=AXIS_NAMES[hm.axes[1]], row_ticks=(hm.values[0][0], hm.values[0][-1]),
                               col_ticks=(hm.values[1][0], hm.values[1][-1]))


def heatmap_images(trace: Any, i: int, pair: str = AXIS_PAIRS[0]) -> dict[str, np.ndarray]:
    """The Heatmaps panel's pictures for trace iteration i: "translation" (the translation grid at the chosen
    rotation), "rotation" (score over the angles at the chosen translation) and "pair" (two axes, maximised over
    the others)."""
    a, b = pair.split("-")
    trans = trace.heatmap_translation(i)
    title = f"translation, iteration {i + 1}"
    if all(len(v) <= 1 for v in trans.values):  # a rotation-only level (edge's fine plan): show its angles instead
        shape = tuple(trace.iterations[i].shape)  # (6,) values per axis: rx, ry, rz, tx, ty, tz
        rot = sorted((a for a in (1, 0, 2) if shape[a] > 1), key=lambda a: -shape[a])
        if len(rot) >= 2:
            trans = trace.heatmap_slice(i, tuple(sorted(rot[:2])))
            title = f"no translation sampled: {' x '.join(trans.axes)}, it. {i + 1}"
    return {"translation": _heatmap_image(trans, title),
            "rotation": _heatmap_image(trace.heatmap_rotation(i), f"score over angle, iteration {i + 1}"),
            "pair": _heatmap_image(trace.heatmap_pair(i, a, b), f"{a} x {b} (max over rest), it. {i + 1}")}


# -------------------------------------------------------------------------------------------------- edge view
def edge_maps(scene: Any, display_image: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(image edges (h, w) bool of the display-size image, LiDAR depth-edge points (E, 3)) for the edge view."""
    return detect_image_edges(display_image), detect_depth_edges(scene.points).points
