"""The pose retrieval engine: candidate grids, schedules, the scorer interface and registry, the iterative solver,
its tail consensus and traces. Method-agnostic: the scorers live in their methods' packages (``calib_app.mafree``,
``calib_app.edges``) and are found by name through the registry.

It takes arrays and returns a Trace; it never reads files. Convention: candidates are T_cam_lidar's,
``T_cand = T_delta @ T_center`` with the offset applied in the camera frame (see ``sampling``).

    from calib_app.retrieval import Frame, build_scorer, load_schedule, retrieve
    trace = retrieve(build_scorer("edge"), frame, T_init, "fine")
    T_cam_lidar = trace.T_final
"""

from calib_app.retrieval.frames import Frame, MultiFrame, map_frames
from calib_app.retrieval.sampling import CandidateGrid, apply_offsets, offsets_to_T, sample_candidates
from calib_app.retrieval.schedule import AXES, Level, Schedule, fine_schedule, load_schedule, paper_schedule
from calib_app.retrieval.scorers import Scorer, SearchLevel, available_scorers, build_scorer, register_scorer
from calib_app.retrieval.solver import retrieve
from calib_app.retrieval.trace import Heatmap, IterationRecord, Trace

__all__ = [
    "AXES", "CandidateGrid", "Frame", "Heatmap", "IterationRecord", "Level", "MultiFrame", "Schedule", "Scorer",
    "SearchLevel", "Trace", "apply_offsets", "available_scorers", "build_scorer", "fine_schedule", "load_schedule",
    "map_frames", "offsets_to_T", "paper_schedule", "register_scorer", "retrieve", "sample_candidates",
]
