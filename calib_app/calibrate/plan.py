"""The stages of a run: which scorer searches with which schedule in which role (global, fine)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from calib_app.calibrate.config import FEATURE_SCORERS, METHODS
from calib_app.edges.scorer import fine_schedule as edge_fine_schedule
from calib_app.errors import InputError
from calib_app.retrieval.schedule import load_schedule
from calib_app.retrieval.scorers import SearchLevel


@dataclass(frozen=True)
class Stage:
    """One retrieval run: the scorer's name (learned, edge, distance), its schedule and its role (global, fine)."""

    scorer: str
    schedule: Any  # calib_app.retrieval.Schedule
    role: str


def plan_stages(method: str, has_init: bool, has_model: bool, schedule: Any = None) -> list[Stage]:
    """The stages of a run (see the module docstring). ``schedule`` (a Schedule, name or path) replaces the
    schedule of a single-stage method, and of the fine stage of ``auto``."""
    if method not in METHODS:
        raise InputError(None, f"unknown --method {method!r}; expected one of {', '.join(METHODS)}")
    if method in FEATURE_SCORERS and not has_model:
        raise InputError(None, f"--method {method} needs a model checkpoint (--checkpoint FILE)")
    custom = None if schedule is None else load_schedule(schedule)
    if method != "auto":
        role = "fine" if has_init else "global"
        return [Stage(method, custom or (default_fine_schedule(method) if has_init else load_schedule("paper")), role)]
    fine = Stage("edge", custom or default_fine_schedule("edge"), "fine")
    if has_init:
        return [fine]
    return [Stage("learned" if has_model else "edge", load_schedule("paper"), "global"), fine]


def default_fine_schedule(scorer: str):
    """The fine stage's schedule for ``scorer``: the edge method's own plan (``edges.scorer.fine_schedule()``) for
    ``edge``, else the engine's ``fine``."""
    return load_schedule(edge_fine_schedule() if scorer == "edge" else "fine")


def search_level(schedule: Any, k: int, T_center: np.ndarray | None = None):
    """The engine's SearchLevel of level k of ``schedule`` around T_center (what scale-aware scorers are told)."""

    lv = schedule.levels[k]
    return SearchLevel(iteration=k, n_iterations=schedule.n_iterations, rot_range_deg=lv.rot_range_deg,
                       rot_step_deg=lv.rot_step_deg, trans_range_m=lv.trans_range_m, trans_step_m=lv.trans_step_m,
                       T_center=None if T_center is None else np.asarray(T_center, dtype=np.float64))
