"""The calibrate job's settings: one frozen ``CalibrateConfig`` (with the global stage's tail settings nested) and
the checks that turn user values into InputErrors."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

import numpy as np

from calib_app.edges.coupled import CoupledConfig
from calib_app.edges.wide import WideConfig
from calib_app.errors import InputError
from calib_app.retrieval.tail_consensus import TailConfig

METHODS = ("learned", "edge", "distance", "auto")
SEARCHES = ("fine", "wide", "coupled")  # the stages alone, or the wide-basin or coupled edge search before the edge
# fine stage
GLOBAL_HYPOTHESES = 3  # paths a global (paper-schedule) stage follows from its first iteration (solver.retrieve)
GLOBAL_TAIL_RESTARTS = 6  # reruns of a global stage's last levels averaged into its result (tail_consensus)
GLOBAL_TAIL_VIEWS = 2  # image phase views those reruns spread over (mafree/phase_views.py; docs/benchmarks.md)
# After a global stage the fine stages may turn the camera at most this far from its result: the global rotation
# error is within 4 deg on 98% of the successful selection-set pairs (3 hypotheses; docs/history.md, "The edge
# path"); an edge result further away has locked onto other outlines.
GLOBAL_TRUST_ROT_DEG = 4.0
FEATURE_SCORERS = ("learned", "distance")  # scorers that need the network's features (a checkpoint)
SHIPPED_CHECKPOINT = Path(__file__).resolve().parents[2] / "static" / "checkpoints" / "mafree_small_real.pt"

# LiDAR (x forward, y left, z up) -> camera (x right, y down, z forward) at the same origin: the global search's start.
T_CAM_LIDAR_AXES = np.array([[0.0, -1.0, 0.0, 0.0],
                             [0.0, 0.0, -1.0, 0.0],
                             [1.0, 0.0, 0.0, 0.0],
                             [0.0, 0.0, 0.0, 1.0]])

Progress = Callable[[int, int], None]


def half_bar(progress: Progress | None, k: int) -> Progress | None:
    """For part k (0, 1) of a run made of two parts run one after the other: its half of one progress bar (their
    totals differ)."""
    return None if progress is None else (lambda d, n: progress(k * 1000 + (1000 * d) // max(n, 1), 2000))


class CalibrationFailed(Exception):
    """The task itself failed (exit code 1): e.g. every candidate of every iteration scored the same (no signal)."""


@dataclass(frozen=True)
class TailSettings:
    """A global stage's tail consensus: ``restarts`` reruns of its levels from index ``from_level`` on (None:
    TailConfig's default) averaged into its result, spread over ``views`` image phase views (1, 2 or 4)."""

    restarts: int = GLOBAL_TAIL_RESTARTS
    from_level: int | None = None
    views: int = GLOBAL_TAIL_VIEWS


@dataclass(frozen=True)
class CalibrateConfig:
    """How ``calibrate_frame`` runs (see ``calib_app.calibrate``'s module docstring for the plans).

    method: learned, edge, distance or auto; schedule: a Schedule, name or path replacing a single-stage method's
    schedule (and auto's fine stage's); n_iterations: run only the first levels of every stage; seed: the network
    view's point sampling; refine: point-to-line refinement after an edge fine stage; global_search: plan as
    without an initial guess but start at T_init (eval's ``paper`` protocol; None: when T_init is None);
    search: fine, wide, coupled or None (``default_search``); hypotheses: paths a global stage follows from its first
    iteration; wide: the wide search's WideConfig (None: ``wide.after_global_config()`` after a global stage, else
    WideConfig()); coupled: the coupled search's CoupledConfig (None: the default); start_hypothesis /
    heading_flip: auto's two strategies (``strategies``); tail: the global
    stage's tail consensus; cost_volume: the feature scorers' CostVolumeConfig (None: the default)."""

    method: str = "auto"
    schedule: Any = None
    n_iterations: int | None = None
    seed: int = 0
    refine: bool = True
    global_search: bool | None = None
    search: str | None = None
    hypotheses: int = GLOBAL_HYPOTHESES
    wide: WideConfig | None = None
    coupled: CoupledConfig | None = None
    start_hypothesis: bool = True
    heading_flip: bool = True
    tail: TailSettings = field(default_factory=TailSettings)
    cost_volume: Any = None

    def is_global(self, T_init: np.ndarray | None) -> bool:
        """Whether the plan starts with a global stage."""
        return T_init is None if self.global_search is None else bool(self.global_search)


def default_search(method: str, has_init: bool, n_frames: int = 1) -> str:
    """``wide`` for ``auto`` without an initial guess, ``coupled`` for ``auto`` with a guess and several frames, else
    ``fine``.

    The learned global stage ends ~0.6 m and ~1 deg off (docs/benchmarks.md), outside the edge fine plan's
    few-cm basin but inside the wide search's grid (``wide.after_global_config``, +-0.825 m after a global stage);
    measured in docs/benchmarks.md ("No guess at all": median 3.0 cm on the synthetic test set's first 40 pairs).
    With a guess and several frames the coupled search (``edges.coupled``) reaches what the plan alone does not,
    and the held-out guard keeps the start where the frames do not support its move (docs/benchmarks-real.md: ten
    frames spread over a drive, from +-5 deg / +-25 cm, none worse); on one frame it pins the translation too
    weakly, so one frame keeps the fast plan."""
    if method != "auto":
        return "fine"
    if not has_init:
        return "wide"
    return "coupled" if n_frames > 1 else "fine"


def check_search(search: str | None, has_init: bool, method: str, n_frames: int = 1) -> str:
    """The run's search (None: ``default_search``); InputError unless it fits the run: ``wide`` runs the edge
    scorer's wide-basin search just before an edge fine stage, so it needs a plan with one: --method edge or auto
    with --init, or auto without (after its global stage); ``coupled`` (``edges.coupled``) starts from a guess:
    --method edge or auto with --init. n_frames: frames calibrated together (the default's choice)."""
    if search is None:
        return default_search(method, has_init, n_frames)
    if search not in SEARCHES:
        raise InputError(None, f"unknown --search {search!r}; expected one of {', '.join(SEARCHES)}")
    if search == "wide" and not (method == "auto" or (has_init and method == "edge")):
        raise InputError(None, "--search wide refines a rough pose with the edge scorer before its fine stage: it "
                               "needs --method auto, or --method edge with --init")
    if search == "coupled" and not (has_init and method in ("auto", "edge")):
        raise InputError(None, "--search coupled brings a guess several degrees off into the edge scorer's basin: "
                               "it needs --init and --method auto or edge")
    return search


def check_tail_restarts(restarts: int, from_level: int | None = None, views: int = GLOBAL_TAIL_VIEWS):
    """A TailConfig with ``restarts`` reruns of the levels from index ``from_level`` on (None: TailConfig's
    default), spread over ``views`` image phase views -- None for 0 restarts; InputError unless restarts >= 0,
    from_level >= 1 and views is 1, 2 or 4."""
    if int(restarts) < 0:
        raise InputError("--tail-restarts", f"must be >= 0, got {restarts}")
    if from_level is not None and int(from_level) < 1:
        raise InputError("--tail-from-level", f"must be >= 1 (level 0 is the global first look), got {from_level}")
    if int(views) not in (1, 2, 4):
        raise InputError("--tail-views", f"must be 1, 2 or 4, got {views}")
    level = TailConfig.from_level if from_level is None else int(from_level)
    return TailConfig(restarts=int(restarts), from_level=level, views=int(views)) if int(restarts) else None


def check_hypotheses(hypotheses: int) -> int:
    """``hypotheses`` as an int; InputError unless it is >= 1."""
    if int(hypotheses) < 1:
        raise InputError("--hypotheses", f"must be >= 1, got {hypotheses}")
    return int(hypotheses)


def check_several_frames(stages: list, method: str) -> None:
    """InputError unless every stage is the edge scorer: only it scores several frames (retrieval.multi_frame)."""
    if any(st.scorer != "edge" for st in stages):
        raise InputError(None, f"several frames are scored by the edge scorer only (--method edge, or auto with "
                               f"--init); --method {method} plans {', '.join(st.scorer for st in stages)}")
