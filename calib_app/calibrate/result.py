"""What a calibration returns: ``CalibrationResult`` (the extrinsic, its scores, the stages that ran and what each
strategy chose) and ``StageRun``."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from calib_app.calibrate.plan import Stage
from calib_app.io.calibration import path_text
from calib_app.retrieval.schedule import Schedule
from calib_app.retrieval.tail_consensus import end_spread
from calib_app.retrieval.trace import Trace


@dataclass
class StageRun:
    """One executed stage: its plan, trace and wall time (seconds, preparation included)."""

    stage: Stage
    trace: Any
    seconds: float


@dataclass
class CalibrationResult:
    """The outcome of ``calibrate_frame``.

    T_cam_lidar: (4, 4) the result; T_start: where the search started (T_init or T_CAM_LIDAR_AXES); T_init: the
    given guess or None; score / start_score: the last stage's scores of T_cam_lidar and of the guard's reference
    (T_start; after a global stage its result, T_guard) at its last level; reverted: True when the reference was
    kept because it scored better (found_score: the score of what the search had found); stages: what ran;
    timings: seconds.
    """

    T_cam_lidar: np.ndarray
    T_start: np.ndarray
    T_init: np.ndarray | None
    score: float
    start_score: float
    reverted: bool
    stages: list[StageRun]
    timings: dict[str, float] = field(default_factory=dict)
    T_gt: np.ndarray | None = None
    found_score: float = float("nan")
    refine: dict | None = None
    wide: dict | None = None  # the wide-basin search's summary (search="wide"), see calib_app.edges.wide
    T_guard: np.ndarray | None = None  # the guard's reference pose (None = T_start)
    guard_note: str = ""  # why the reference was kept, when the scores were not the reason
    ego_speed_mps: float | list = 0.0  # the forward speed the cloud was de-skewed for (retrieval.deskew); per frame
    ego_speed_scores: dict | None = None  # with several speeds tried: {speed: edge score of its result}
    start_choice: dict | None = None  # auto without a guess: which path was kept (``keep_better_start``)
    heading_choice: dict | None = None  # auto's global path or that camera turned round (``keep_better_heading``)
    repeatability: dict | None = None  # the edge plan restarted near the result: spread, kept end (apply_restarts)
    note: str = ""  # for the user, e.g. Repeatability.note()
    evidence: dict | None = None  # the held-out guard's decision and the per-axis uncertainty (apply_evidence)
    coupled: dict | None = None  # the coupled search's summary (search="coupled"), see calib_app.edges.coupled
    found_start: dict | None = None  # several frames, no guess: the start found on the first (pipeline.found_start)
    edge_state: tuple | None = field(default=None, repr=False)  # (EdgeScorer, prepared) of the last edge stage

    @property
    def method(self) -> str:
        """e.g. ``mafreei2p-edge`` or ``mafreei2p-learned+wide+edge+refine`` (the calibration YAML's method): the
        stages in run order, ``wide`` just before the edge fine stage it fed."""
        names = []
        for s in self.stages:
            if self.wide and s.stage.scorer == "edge" and s.stage.role == "fine" and "wide" not in names:
                names.append("wide")
            if self.coupled and s.stage.scorer == "edge" and s.stage.role == "fine" and "coupled" not in names:
                names.append("coupled")
            names.append(s.stage.scorer)
        return "mafreei2p-" + "+".join(names + (["refine"] if self.refine else []))

    @property
    def iterations(self) -> int:
        return int(sum(s.trace.n_iterations for s in self.stages))

    def iteration_poses(self) -> np.ndarray:
        """(K, 4, 4): the pose chosen after each retrieval iteration, stages chained (the seed's Table 3 rows)."""
        Ts = [it.T_chosen for s in self.stages for it in s.trace.iterations]
        return np.stack(Ts) if Ts else np.zeros((0, 4, 4))

    def stage_summary(self) -> list[dict]:
        out, first = [], 0
        for s in self.stages:
            n = s.trace.n_iterations
            out.append({"scorer": s.stage.scorer, "role": s.stage.role, "schedule": s.stage.schedule.name,
                        "iterations": [first, first + n], "seconds": s.seconds, "guard": dict(s.trace.guard)})
            if s.trace.hypotheses:
                out[-1]["hypotheses"] = s.trace.hypotheses_json()
            if s.trace.consensus:
                out[-1]["tail_restarts"] = s.trace.consensus["restarts"]
                out[-1]["tail_from_level"] = s.trace.consensus["from_level"]
                out[-1]["tail_views"] = int(s.trace.consensus.get("views", 1))
                out[-1]["tail_spread_m"] = end_spread(np.asarray(s.trace.consensus["ends"]))  # RMS about the mean
            first += n
        return out

    def merged_trace(self):
        """All retrieval stages as one Trace (schedule levels and iterations concatenated, e.g. ``paper+fine``);
        its guard is the whole run's (init_score = T_start's score, final_score = the result's)."""
        runs = self.stages
        if len(runs) == 1 and not self.reverted and np.array_equal(runs[0].trace.T_final, self.T_cam_lidar):
            return runs[0].trace
        levels, iterations = [], []
        for s in runs:
            levels.extend(s.trace.schedule.levels)
            iterations.extend(dataclasses.replace(it, index=len(iterations) + k)
                              for k, it in enumerate(s.trace.iterations))
        schedule = Schedule(name="+".join(s.trace.schedule.name for s in runs), levels=tuple(levels))
        return Trace(method="+".join(s.trace.method for s in runs), schedule=schedule, T_init=self.T_start.copy(),
                     T_final=self.T_cam_lidar.copy(), iterations=iterations, T_gt=self.T_gt,
                     guard={"init_score": self.start_score, "final_score": self.score, "reverted": self.reverted},
                     t_prepare_s=float(sum(s.trace.t_prepare_s for s in runs)),
                     hypotheses=list(runs[0].trace.hypotheses),  # seeds index the first stage's iteration 0
                     consensus=dict(runs[0].trace.consensus))  # only a global (first) stage has a tail

    def to_json(self, paths: dict[str, Any] | None = None) -> dict:
        return {"T_cam_lidar": self.T_cam_lidar.tolist(), "score": self.score, "method": self.method,
                "iterations": self.iterations, "reverted": self.reverted, "start_score": self.start_score,
                "found_score": self.found_score,
                "T_start": self.T_start.tolist(), "T_init": None if self.T_init is None else self.T_init.tolist(),
                "T_guard": None if self.T_guard is None else self.T_guard.tolist(), "guard_note": self.guard_note,
                "stages": self.stage_summary(), "refine": self.refine, "timings": dict(self.timings),
                "wide": self.wide, "coupled": self.coupled, "ego_speed_mps": self.ego_speed_mps,
                "ego_speed_scores": self.ego_speed_scores,
                "start_choice": self.start_choice, "heading_choice": self.heading_choice,
                "repeatability": self.repeatability, "evidence": self.evidence,
                "note": self.note,
                "paths": {k: None if v is None else path_text(v) for k, v in (paths or {}).items()}}
