"""Coupled search: an initial extrinsic off by several degrees and tens of centimetres (e.g. +-5 deg / +-25 cm per
axis), brought into the edge objective's basin by dense grids that respect how rotation and translation trade off.

On real frames the edge objective's basin is narrow and outside it the landscape is flat and noisy: from 5 deg the
edge plan's 9^3 grid over +-2.8 deg (steps of 0.7 deg) and its LM stop short of it, and a compass search or a wider
potential end further off (docs/history.md).
And rotation and translation trade off: a turn about the camera's y axis moves outlines sideways as a shift along x
does (by f * dtheta against f * t / z), a turn about x as a shift along y; with the rotation a degree off, the best
translation lies tens of centimetres from the truth, so one searched after the other drifts.

So, every grid anchored at the current pose (``EdgeScorer.anchored``) with a fixed potential of ``sigma_px``:

1. rotation: a dense 3-D grid over +-``rot_range_deg`` (step ``rot_step_deg``; the potential widened to half a
   step's pixel motion where that is wider), scored at the current translation and at ``shift_m`` either way along
   the camera's x and y (five translations: a guess 25 cm off moves near outlines by degrees, so the rotation that
   fits best at the guess's own translation is often one that makes up for it); at most ``grid_points`` outline
   points (an even stride over each frame's), as its cost is points times candidates;
2. ``levels`` of coupled pairs: a 2-D grid over (rotation about y, translation along x), then (about x, along y),
   then (about z, along z), each over +-range at its step with the other four offsets fixed; each level narrower.

``calibrate --search coupled`` runs it before the edge plan, and the held-out guard refits it on each fold. Measured
on real rigs (docs/benchmarks-real.md, "10 frames ... with the coupled search"): over ten consecutive KITTI frames
from +-5 deg / +-25 cm it takes the plan's median from 1.27 deg / 18.4 cm to about 0.5 deg / 7 cm; on nuScenes'
32-beam cameras it is as often worse as better. The shifted translations of step 1 ("ten frames spread over the
drive"): nuScenes' twelve runs without the guard 1.45 -> 0.80 deg median (5 -> 7 within 1 deg), with it 4.18 ->
2.19 deg (6 moved, all nearer, against 4); KITTI about the same (0.19 deg / 2.2 cm -> 0.23 deg / 2.1 cm).
"""

from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass
from typing import Callable

import numpy as np

from calib_app.config import Config
from calib_app.retrieval.sampling import grid_params, offsets_to_T

PAIRS = ((1, 0), (0, 1), (2, 2))  # (rotation axis, translation axis) in camera axes: yaw/x, pitch/y, roll/z


@dataclass(frozen=True)
class CoupledConfig(Config):
    """rot_range_deg / rot_step_deg: the first, rotation grid (half-range and step per camera axis); shift_m: that
    grid is also scored with the translation moved by +-shift_m along camera x and along y (0: at the current
    translation only); grid_points: the most outline points it scores (a stride over each frame's);
    levels: (rotation half-range deg, rotation step deg, translation half-range m, translation step m) of each
    level of coupled pairs, coarse to fine; sigma_px: the potential width of the pair grids (and the least of the
    rotation grid's); chunk: candidates scored at once."""

    rot_range_deg: float = 6.0
    rot_step_deg: float = 0.75
    shift_m: float = 0.2
    grid_points: int = 6000
    levels: tuple[tuple[float, float, float, float], ...] = ((1.5, 0.125, 0.4, 0.025), (0.5, 0.05, 0.12, 0.01),
                                                            (0.2, 0.02, 0.04, 0.004))
    sigma_px: float = 4.0
    chunk: int = 2048

    @property
    def n_grids(self) -> int:
        """Grids one search scores (its progress steps): the rotation grid and three pairs per level."""
        return 1 + len(PAIRS) * len(self.levels)

    def __post_init__(self) -> None:
        if not (self.rot_range_deg > 0 and self.rot_step_deg > 0 and self.sigma_px > 0 and self.chunk >= 1
                and self.grid_points >= 1):
            raise ValueError("rot_range_deg, rot_step_deg, sigma_px, chunk and grid_points must be > 0")
        if not (np.isfinite(self.shift_m) and self.shift_m >= 0):
            raise ValueError(f"shift_m must be >= 0, got {self.shift_m!r}")
        for lv in self.levels:
            if len(lv) != 4 or not all(np.isfinite(x) and x > 0 for x in lv):
                raise ValueError(f"each level is 4 positive numbers (rot range, rot step, trans range, trans step), "
                                 f"got {lv!r}")


@dataclass
class CoupledResult:
    """T_cam_lidar (4, 4): the search's end; path (L, 4, 4): the pose after each grid (the rotation grid, then every
    pair of every level); scores (L,): each grid's best score (each at its own anchor set and width); candidates:
    how many poses were scored; seconds."""

    T_cam_lidar: np.ndarray
    path: np.ndarray
    scores: np.ndarray
    candidates: int
    seconds: float = 0.0

    def summary(self) -> dict:
        return {"grids": int(len(self.path)), "candidates": int(self.candidates), "final_score":
                float(self.scores[-1]), "seconds": self.seconds}


def rotation_grid(range_deg: float, step_deg: float, shift_m: float = 0.0) -> np.ndarray:
    """(M, 6) offsets: every rotation about the three camera axes on the grid -range..range by step, with no
    translation and, for shift_m > 0, with each of (+-shift_m, 0, 0) and (0, +-shift_m, 0) (M = 5 x the rotations);
    the zero offset is among them once."""
    a = np.radians(_axis(range_deg, step_deg))
    rot = grid_params([a, a, a] + [np.zeros(1)] * 3)  # (R, 6)
    if shift_m <= 0:
        return rot
    shifts = np.array([[0, 0], [shift_m, 0], [-shift_m, 0], [0, shift_m], [0, -shift_m]], dtype=np.float64)
    out = np.repeat(rot[None], len(shifts), axis=0)  # (5, R, 6)
    out[:, :, 3:5] = shifts[:, None, :]
    return out.reshape(-1, 6)


def pair_grid(rot_axis: int, trans_axis: int, level: tuple[float, float, float, float]) -> np.ndarray:
    """(M, 6) offsets: the 2-D grid of one rotation axis against one translation axis (``level``: rotation range
    and step in deg, translation range and step in m), the other offsets zero."""
    r_range, r_step, t_range, t_step = level
    axes = [np.zeros(1)] * 6
    axes[rot_axis], axes[3 + trans_axis] = np.radians(_axis(r_range, r_step)), _axis(t_range, t_step)
    return grid_params(axes)


def _axis(half_range: float, step: float) -> np.ndarray:
    n = int(np.floor(half_range / step + 1e-9))
    return step * np.arange(-n, n + 1, dtype=np.float64)  # (2n + 1,), 0 in the middle


def thinned(state, max_points: int):
    """An anchored edge state (one frame's EdgePrepared or a MultiFramePrepared) with every k-th outline point of
    each frame kept, k the least that leaves at most max_points in all; the state itself when it has no more."""
    k = -(-state.n_anchor // max(int(max_points), 1))
    if k <= 1:
        return state
    parts = getattr(state, "parts", None)
    if parts is None:
        return dataclasses.replace(state, anchor=state.anchor[::k])
    return dataclasses.replace(state, parts=tuple(dataclasses.replace(p, anchor=p.anchor[::k]) for p in parts))


def best_on_grid(scorer, prepared, T: np.ndarray, offsets: np.ndarray, sigma_px: float,
                 chunk: int, max_points: int | None = None) -> tuple[np.ndarray, float]:
    """The best-scoring pose of ``offsets`` (M, 6) applied on the left of T (4, 4), anchored at T with the potential
    sigma_px (over at most max_points outline points, ``thinned``; None: all), and its score; T itself (the zero
    offset) wins ties."""
    state = scorer.with_sigma(scorer.anchored(prepared, T), sigma_px)
    if max_points is not None:
        state = thinned(state, max_points)
    cand = offsets_to_T(offsets) @ T  # (M, 4, 4)
    s = np.concatenate([scorer.score(state, cand[i:i + chunk]) for i in range(0, len(cand), chunk)])
    zero = int(np.flatnonzero(~offsets.any(axis=1))[0])
    best = int(np.argmax(s))
    if s[best] <= s[zero]:
        best = zero
    return cand[best], float(s[best])


def rotation_sigma(prepared, sigma_px: float, step_deg: float) -> float:
    """The rotation grid's potential: sigma_px, or half the pixel motion of one step (f * step / 2) when wider, so
    that the nearest candidate to any pose still lies within one width of it on cameras of any focal length."""
    cam = prepared.camera
    f = 0.5 * (cam.fx + cam.fy)
    return max(float(sigma_px), 0.5 * f * np.radians(step_deg))


def coupled_search(scorer, prepared, T_init: np.ndarray, config: CoupledConfig = CoupledConfig(),
                   progress: Callable[[int, int], None] | None = None) -> CoupledResult:
    """The module docstring's search from T_init (4, 4) with an edge scorer (one frame or several) and its prepared
    frame; progress(done, total) after each grid."""
    t0 = time.perf_counter()
    c = config
    T = np.asarray(T_init, dtype=np.float64)
    total = c.n_grids
    grids = [(rotation_grid(c.rot_range_deg, c.rot_step_deg, c.shift_m),
              rotation_sigma(prepared, c.sigma_px, c.rot_step_deg), c.grid_points)]
    grids += [(pair_grid(ra, ta, lv), c.sigma_px, None) for lv in c.levels for ra, ta in PAIRS]
    path, scores, n = [], [], 0
    for k, (offsets, sigma, max_points) in enumerate(grids):
        T, s = best_on_grid(scorer, prepared, T, offsets, sigma, c.chunk, max_points)
        path.append(T)
        scores.append(s)
        n += len(offsets)
        if progress is not None:
            progress(k + 1, total)
    return CoupledResult(T_cam_lidar=T, path=np.stack(path), scores=np.asarray(scores), candidates=n,
                         seconds=time.perf_counter() - t0)
