"""Wide-basin training-free search from a rough initial extrinsic (e.g. +-10 deg / +-0.5 m: a tape-measure guess).

The edge plan (``edge_scorer.fine_schedule`` + ``refine.py``) converges from a few degrees and ~10 cm. Beyond that a
single coarse-to-fine descent fails, and not for want of signal: anchored at the start, the truth still outscores
what the descent finds. Rotation and translation trade off (a sideways shift looks like a yaw turn) and a coarse
grid in all six offsets, or a wide potential, cannot tell the basins apart. Two facts make a wide search work:

- with translation within ~15 cm, the rotation-only grid recovers rotations of more than 10 deg (the outlines of the
  whole scene move together under a rotation; the 1/z parallax of a translation error is what misleads it);
- the edge score of a pose anchored at itself, with a sharp potential, ranks the hypotheses
  (``EdgeScorer.self_scores``).

So: a grid of translation offsets around T_init (5^3 over +-0.55 m: every start lies within half a step, 14 cm,
of some grid point per axis; 5^3 over +-0.825 m after a global stage, ``after_global_config``), a rotation-only
retrieval from each (9^3 over +-rot_range_deg, then 7^3, then 5^3), the top_k results by self-score, each refined
by ``rounds`` of wide point-to-line LM (+-lm_max_rot_deg, +-lm_max_trans_m) followed by the edge plan and its LM,
and the best of those by self-score; where several score within ``tie_rel`` of the best (the self-score cannot tell
them apart), the one nearest T_init (``nearest_of_the_best``). Measured on
synthetic frames (docs/benchmarks.md): from U(+-10 deg, +-0.5 m) per axis to a median 0.05 deg / 1.0 cm;
about 125 times the candidates of the edge plan (15-50 s a run, by CPU).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from calib_app.config import Config
from calib_app.edges.refine import RefineConfig, refine_point_to_line, retrieve_and_refine
from calib_app.edges.scorer import EdgePrepared, EdgeScorer
from calib_app.retrieval.sampling import grid_params, offsets_to_T
from calib_app.retrieval.schedule import Level, Schedule
from calib_app.retrieval.solver import retrieve


@dataclass(frozen=True)
class WideConfig(Config):
    """trans_range_m / trans_counts: the translation grid of starts (half-range, odd count per camera axis);
    rot_range_deg: half-range of each start's rotation-only retrieval; top_k: hypotheses refined; rounds: wide LM +
    edge plan rounds per hypothesis; lm_gates_px / lm_max_rot_deg / lm_max_trans_m: the wide LM's gates and box;
    tie_rel: refined hypotheses whose self-score is within this fraction of the best count as tied, and the one
    nearest T_init among them is chosen (0: the best score alone)."""

    trans_range_m: float = 0.55
    trans_counts: int = 5
    rot_range_deg: float = 11.0
    top_k: int = 5
    rounds: int = 2
    lm_gates_px: tuple[float, ...] = (12.0, 8.0, 5.0, 3.0)
    lm_max_rot_deg: float = 3.0
    lm_max_trans_m: float = 0.3
    tie_rel: float = 0.0025

    def __post_init__(self) -> None:
        if self.trans_counts < 1 or self.trans_counts % 2 == 0:
            raise ValueError(f"trans_counts must be odd and >= 1, got {self.trans_counts}")
        if not (self.trans_range_m >= 0 and self.rot_range_deg > 0 and self.top_k >= 1 and self.rounds >= 0
                and 0 <= self.tie_rel < 1):
            raise ValueError("trans_range_m >= 0, rot_range_deg > 0, top_k >= 1, rounds >= 0 and 0 <= tie_rel < 1 "
                             "are required")


@dataclass
class WideResult:
    """T_cam_lidar (4, 4): the chosen extrinsic; starts (S, 4, 4): the translation grid around T_init;
    rotated (S, 4, 4): each start after its rotation-only retrieval, with self_scores (S,); refined (K, 4, 4) the
    top_k after refinement with refined_scores (K,); chosen: index into refined; tied: how many refined hypotheses
    scored within tie_rel of the best (1: a clear best); seconds."""

    T_cam_lidar: np.ndarray
    starts: np.ndarray
    rotated: np.ndarray
    self_scores: np.ndarray
    refined: np.ndarray
    refined_scores: np.ndarray
    chosen: int
    seconds: float = 0.0
    top: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))  # (K,) indices into rotated
    tied: int = 1

    def summary(self) -> dict:
        return {"starts": int(len(self.starts)), "top_k": int(len(self.refined)), "chosen_score":
                float(self.refined_scores[self.chosen]), "tied": int(self.tied), "seconds": self.seconds}


def after_global_config() -> WideConfig:
    """The wide search's grid after a global stage (``auto`` without an initial guess): 5^3 starts over +-0.825 m
    (0.41 m steps). The learned global stage's translation error reaches 0.8-1.6 m on the pairs whose result flips
    between checkpoints, beyond the default's +-0.55 m; 7^3 starts at the default's 0.275 m step took about 1.5-1.7
    times as long without a guess and ended about as near on the measured real and synthetic frames (docs/history.md,
    Speed)."""
    return WideConfig(trans_range_m=0.825, trans_counts=5)


def nearest_of_the_best(scores: np.ndarray, T: np.ndarray, T_init: np.ndarray, tie_rel: float) -> tuple[int, int]:
    """(index, ties): of the poses T (K, 4, 4) whose scores (K,) lie within tie_rel * |best| of the best, the one
    nearest T_init (4, 4): smallest |translation| + rotation angle (rad, i.e. 1 rad counts as 1 m) of
    T @ inv(T_init). Why: on single real frames hypotheses 0.2-0.6 m apart can score within 0.1% of each other
    (KITTI 000000: 0.33526, 0.33494, 0.33494); the guess then is the only information left that tells them apart.
    """
    scores = np.asarray(scores, dtype=np.float64)
    best = float(np.max(scores))
    tied = np.flatnonzero(scores >= best - tie_rel * abs(best))  # (k,)
    D = np.asarray(T, dtype=np.float64)[tied] @ np.linalg.inv(np.asarray(T_init, dtype=np.float64))  # (k, 4, 4)
    angle = np.arccos(np.clip((np.trace(D[:, :3, :3], axis1=1, axis2=2) - 1.0) / 2.0, -1.0, 1.0))  # (k,)
    return int(tied[np.argmin(np.linalg.norm(D[:, :3, 3], axis=1) + angle)]), int(tied.size)


def rotation_schedule(rot_range_deg: float) -> Schedule:
    """Rotation only about the camera axes: 9^3 over +-r, 7^3 over +-r/3.2, 5^3 over +-r/9.6."""
    r = float(rot_range_deg)
    levels = ((r, 9), (r / 3.2, 7), (r / 9.6, 5))
    return Schedule(name="edge-wide-rotation", levels=tuple(Level(rot_range_deg=(a, a, a), rot_counts=(n, n, n))
                                                            for a, n in levels))


def wide_search(scorer: EdgeScorer, prepared: EdgePrepared, T_init: np.ndarray, config: WideConfig = WideConfig(),
                progress: Callable[[int, int], None] | None = None) -> WideResult:
    """Search around T_init (4, 4) as the module docstring says; progress(done, total) per start and hypothesis."""
    t0 = time.perf_counter()
    T_init = np.asarray(T_init, dtype=np.float64)
    c = config
    tv = np.linspace(-c.trans_range_m, c.trans_range_m, c.trans_counts)
    params = grid_params([np.zeros(1)] * 3 + [tv] * 3)  # (S, 6): translation offsets only
    starts = offsets_to_T(params) @ T_init  # (S, 4, 4)
    sched = rotation_schedule(c.rot_range_deg)
    top_k = min(c.top_k, len(starts))
    total = len(starts) + top_k
    rotated = []
    for i, S in enumerate(starts):
        rotated.append(retrieve(scorer, None, S, sched, prepared=prepared).T_final)
        if progress is not None:
            progress(i + 1, total)
    rotated = np.stack(rotated)  # (S, 4, 4)
    s = scorer.self_scores(prepared, rotated)
    top = np.argsort(-s, kind="stable")[:top_k]
    lm = RefineConfig(gates_px=tuple(c.lm_gates_px), iterations=10, max_rot_deg=c.lm_max_rot_deg,
                      max_trans_m=c.lm_max_trans_m)
    refined = []
    for j, i in enumerate(top):
        T = rotated[i]
        for _ in range(c.rounds):
            T = refine_point_to_line(scorer, prepared, T, lm).T_cam_lidar
            T = retrieve_and_refine(scorer, None, T, None, prepared=prepared).T_cam_lidar
        refined.append(T)
        if progress is not None:
            progress(len(starts) + j + 1, total)
    refined = np.stack(refined)  # (K, 4, 4)
    rs = scorer.self_scores(prepared, refined)
    chosen, tied = nearest_of_the_best(rs, refined, T_init, c.tie_rel)
    return WideResult(T_cam_lidar=refined[chosen].copy(), starts=starts, rotated=rotated, self_scores=s,
                      refined=refined, refined_scores=rs, chosen=chosen, seconds=time.perf_counter() - t0, top=top,
                      tied=tied)
