"""The pose retrieval engine: candidate grids, the pose-based cost volume, scorers, the iterative solver, traces.

It takes arrays and returns a Trace; it never reads files. Convention: candidates are T_cam_lidar's,
``T_cand = T_delta @ T_center`` with the offset applied in the camera frame (see ``sampling``).

    from calib_app.retrieval import Frame, build_scorer, load_schedule, retrieve
    trace = retrieve(build_scorer("distance", backbone=features), frame, T_init, "fine")
    T_cam_lidar = trace.T_final
"""

from calib_app.retrieval.cost_volume import CostVolumeConfig, PoseCostVolume, reference_cost_volume
from calib_app.retrieval.sampling import CandidateGrid, apply_offsets, offsets_to_T, sample_candidates
from calib_app.retrieval.schedule import AXES, Level, Schedule, fine_schedule, load_schedule, paper_schedule
from calib_app.retrieval.scorers import (CostVolumeScorer, DistanceScorer, FixedFeatures, Frame, Scorer, SearchLevel,
                                         available_scorers, build_scorer, register_scorer)
from calib_app.retrieval.solver import retrieve
from calib_app.retrieval.trace import Heatmap, IterationRecord, Trace

__all__ = [
    "AXES", "CandidateGrid", "CostVolumeConfig", "CostVolumeScorer", "DistanceScorer", "FixedFeatures", "Frame",
    "Heatmap", "IterationRecord", "Level", "PoseCostVolume", "Schedule", "Scorer", "SearchLevel", "Trace",
    "apply_offsets", "available_scorers", "build_scorer", "fine_schedule", "load_schedule", "offsets_to_T",
    "paper_schedule", "reference_cost_volume", "register_scorer", "retrieve", "sample_candidates",
]
