"""Is a move supported by data the optimiser did not fit, and how firmly does the data pin each axis?

On real frames the edge objective's optimum is not the truth: from the reference calibration a local search moves
3-10 cm and 0.05-0.8 deg on single frames of four rigs (docs/objective-study.md). A guard that compares the
objective at the result and at the start therefore approves the optimiser's own fit. Here the evidence is held
out:

- units: tiles of each image (``tiles`` columns x rows; a LiDAR outline point belongs to the tile its projection
  falls in at the anchor pose);
- two folds: a checkerboard of the tiles (one frame) or alternate frames (several: whole frames held out). The
  same plan that produced the result (``fit``) is run from the start on each fold alone; each fold's result is
  then scored on the units of the other fold, against the start, with the start's anchor set;
- the held-out improvements d_u of all units (each unit scored by the fit that did not see it) must have a mean
  above ``t_crit`` standard errors (a one-sided t test over units), and so must what the translation adds to the
  rotation alone (the result's rotation with the start's translation): translation is what single frames
  pin least. Each fold's result must also lie near the result (``agree``): a move that half the data does not
  reproduce is not the data's.

``decide`` keeps the result when the full move passes, its rotation when only that passes, else the start; the
reason goes into the result.

Per-axis uncertainty (``axis_uncertainty``) is the sandwich (robust) covariance of the objective's maximiser over
the units: H^-1 B H^-1 with H the Hessian of the total score and B the spread of the units' score gradients, all
by finite differences at the result. It measures how much the result would move if the units were drawn anew; it
is not a bound on the bias of the objective (which the study shows can be larger).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from calib_app.config import Config
from calib_app.edges.multi_frame import MultiFramePrepared, frame_parts
from calib_app.edges.repeatability import AXES, camera_axis_offsets
from calib_app.edges.scorer import EdgePrepared, EdgeScorer, edge_alignment
from calib_app.geometry.se3 import make_T
from calib_app.retrieval.sampling import offsets_to_T

Fit = Callable[[object, object, np.ndarray], np.ndarray]  # (scorer, prepared, T_start (4, 4)) -> T (4, 4)


@dataclass(frozen=True)
class EvidenceConfig(Config):
    """tiles: (columns, rows) of image tiles that split one frame into units; sigma_rel: potential width of the test
    as a fraction of the focal length (0.0055 f: 4 px at KITTI's 721 px); t_crit: the held-out mean improvement
    must exceed this many standard errors (one-sided); min_units: fewer units with outline points give no
    evidence; min_points: a unit needs this many outline points; rotation_only: also test the result's rotation
    alone; agree: each fold's result must lie within agree times the result's own move (median pixel shift of the
    outline points) of the result, or the move is not reproducible from half the data; steps: after a supported
    move, run the plan again from the kept pose and test that move too, up to this many moves in all (a start
    beyond the plan's reach is walked in, each step checked); step_rot_deg / step_trans_m: finite-difference steps
    of ``axis_uncertainty``; intensity_check: a move the held-out test keeps must also not lower 1 - NID of LiDAR
    intensity against the image (``calib_app.edges.nid``, an objective independent of the edges), when the cloud has
    intensity (``calib_app.calibrate.evidence``)."""

    tiles: tuple[int, int] = (6, 3)
    sigma_rel: float = 0.0055
    t_crit: float = 2.0
    min_units: int = 4
    min_points: int = 8
    rotation_only: bool = True
    agree: float = 0.5
    steps: int = 1
    step_rot_deg: float = 0.1
    step_trans_m: float = 0.01
    intensity_check: bool = True

    def __post_init__(self) -> None:
        if len(self.tiles) != 2 or min(self.tiles) < 1 or self.tiles[0] * self.tiles[1] < 2:
            raise ValueError(f"tiles must be (columns, rows) with at least 2 tiles, got {self.tiles}")
        if not (self.sigma_rel > 0 and self.t_crit >= 0 and self.min_units >= 2 and self.min_points >= 1
                and self.agree > 0 and self.steps >= 1):
            raise ValueError("sigma_rel > 0, t_crit >= 0, min_units >= 2 and min_points >= 1 are required")
        if not (self.step_rot_deg > 0 and self.step_trans_m > 0):
            raise ValueError("step_rot_deg and step_trans_m must be > 0")


class TileFoldScorer(EdgeScorer):
    """An EdgeScorer whose anchor sets keep only the outline points in one checkerboard fold of image tiles."""

    def __init__(self, config, tiles: tuple[int, int], fold: int):
        super().__init__(config)
        self.tiles, self.fold = tuple(tiles), int(fold)

    def anchored(self, prepared: EdgePrepared, T_cam_lidar: np.ndarray) -> EdgePrepared:
        state = super().anchored(prepared, T_cam_lidar)
        tile = tile_ids(state, self.tiles)
        cols = self.tiles[0]
        keep = ((tile % cols) + (tile // cols)) % 2 == self.fold
        return dataclasses.replace(state, anchor=state.anchor[keep])


def tile_ids(state: EdgePrepared, tiles: tuple[int, int]) -> np.ndarray:
    """(A,) int64 tile index (row * columns + column) of each anchor point's pixel at the state's anchor pose."""
    cam = state.camera
    uv, _ = cam.project((state.T_anchor[:3, :3] @ state.edges.points[state.anchor].T).T + state.T_anchor[:3, 3])
    cols, rows = tiles
    c = np.clip((uv[:, 0] / cam.width * cols).astype(np.int64), 0, cols - 1)
    r = np.clip((uv[:, 1] / cam.height * rows).astype(np.int64), 0, rows - 1)
    return r * cols + c


def unit_scores(scorer, prepared, T_anchor: np.ndarray, T_cand: np.ndarray,
                config: EvidenceConfig = EvidenceConfig()) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per-unit edge scores of T_cand (M, 4, 4), anchored at T_anchor (4, 4), at the test's potential width.

    Returns (scores (U, M), weights (U,) outline weight of each unit, fold (U,) 0/1); units with fewer than
    min_points outline points are left out. Units are image tiles of every frame; the fold of a unit is the
    checkerboard colour of its tile (one frame) or the parity of its frame (several: whole frames held out)."""
    base, parts = frame_parts(scorer, prepared)
    T_cand = np.asarray(T_cand, dtype=np.float64).reshape(-1, 4, 4)
    scores, weights, folds = [], [], []
    for i, part in enumerate(parts):
        state = EdgeScorer.anchored(base, part, T_anchor)  # the whole anchor set, whatever scorer fits
        pts, w, chan, slack = base.anchor_arrays(state)
        sigma = config.sigma_rel * 0.5 * (state.camera.fx + state.camera.fy)
        tile = tile_ids(state, config.tiles)
        cols = config.tiles[0]
        groups = [(np.flatnonzero(tile == k), i % 2 if len(parts) > 1 else ((k % cols) + (k // cols)) % 2)
                  for k in np.unique(tile)]
        for sel, fold in groups:
            if sel.size < config.min_points:
                continue
            scores.append(edge_alignment(state.camera, state.distance, pts[sel], w[sel], chan[sel], slack[sel],
                                         T_cand, sigma))
            weights.append(float(w[sel].sum()))
            folds.append(fold)
    if not scores:
        return np.zeros((0, len(T_cand))), np.zeros(0), np.zeros(0, np.int64)
    return np.stack(scores), np.asarray(weights), np.asarray(folds, np.int64)


def fold_view(scorer, prepared, fold: int, config: EvidenceConfig = EvidenceConfig()):
    """(scorer, prepared) that see only one fold: alternate frames of a multi-frame state, or a checkerboard of
    image tiles of one frame (a TileFoldScorer on a copy of the state with its own cache)."""
    base, parts = frame_parts(scorer, prepared)
    if len(parts) > 1:
        return scorer, MultiFramePrepared(tuple(parts[fold::2]))
    part = parts[0]
    cache = {k: v for k, v in part.cache.items() if k == "match_maps"}  # anchored states differ per fold
    return TileFoldScorer(base.config, config.tiles, fold), dataclasses.replace(part, cache=cache)


def rotation_part(T: np.ndarray, T_start: np.ndarray) -> np.ndarray:
    """T's rotation with T_start's translation, [R | t_start] (4, 4): the rotation of the move alone, about the
    LiDAR origin, so the translation (and its error) stays the start's."""
    return make_T(np.asarray(T, dtype=np.float64)[:3, :3], np.asarray(T_start, dtype=np.float64)[:3, 3])


def held_out_test(scorer, prepared, T_start: np.ndarray, fit: Fit,
                  config: EvidenceConfig = EvidenceConfig()) -> dict:
    """Run ``fit`` on each fold and score its result on the other fold's units against T_start (module docstring).

    Returns {"units", "full": {"mean", "t", ...}, "rotation": {...}, "translation": {...} (full minus rotation
    alone), "fold_T": [T0, T1] as lists}; "units" < min_units
    means there was no evidence."""
    T_start = np.asarray(T_start, dtype=np.float64)
    S, _, folds = unit_scores(scorer, prepared, T_start, T_start[None], config)
    if len(folds) < config.min_units or min(np.sum(folds == 0), np.sum(folds == 1)) < 1:
        return {"units": int(len(folds)), "full": None, "rotation": None, "translation": None, "fold_T": None}
    fold_T = [np.asarray(fit(*fold_view(scorer, prepared, k, config), T_start), dtype=np.float64) for k in (0, 1)]
    d_full, d_rot, d_trans = [], [], []
    for k, Tk in enumerate(fold_T):
        cand = np.stack([T_start, Tk, rotation_part(Tk, T_start)])
        S, _, folds = unit_scores(scorer, prepared, T_start, cand, config)
        held = folds != k  # the units fold k's fit did not see
        d_full.append(S[held, 1] - S[held, 0])
        d_rot.append(S[held, 2] - S[held, 0])
        d_trans.append(S[held, 1] - S[held, 2])  # what the translation adds to the rotation
    return {"units": int(sum(len(d) for d in d_full)), "full": t_statistic(np.concatenate(d_full)),
            "translation": t_statistic(np.concatenate(d_trans)),
            "rotation": t_statistic(np.concatenate(d_rot)), "fold_T": [T.tolist() for T in fold_T]}


def pixel_shift(scorer, prepared, T_anchor: np.ndarray, T_a: np.ndarray, T_b: np.ndarray) -> float:
    """Median pixel distance (over the outline points seen at T_anchor, all frames) between their projections at
    T_a and at T_b (4, 4): one scale for how far apart two poses are, rotation and translation together."""
    base, parts = frame_parts(scorer, prepared)
    shifts = []
    for part in parts:
        state = EdgeScorer.anchored(base, part, T_anchor)
        p = state.edges.points[state.anchor].astype(np.float64)
        uv = [state.camera.project(p @ T[:3, :3].T + T[:3, 3])[0] for T in (T_a, T_b)]
        d = np.linalg.norm(uv[0] - uv[1], axis=1)
        shifts.append(d[np.isfinite(d)])
    d = np.concatenate(shifts) if shifts else np.zeros(0)
    return float(np.median(d)) if d.size else 0.0


def agreement(scorer, prepared, T_start: np.ndarray, T_result: np.ndarray, test: dict,
              config: EvidenceConfig = EvidenceConfig()) -> None:
    """Adds "agree_full" / "agree_rotation" (bool) and the pixel shifts to a ``held_out_test`` record: every fold's
    result (its rotation part for the rotation test) lies within config.agree times the result's move of the result."""
    for key, part in (("full", lambda T: T), ("rotation", lambda T: rotation_part(T, T_start))):
        R = part(T_result)
        move = pixel_shift(scorer, prepared, T_start, R, T_start)
        gaps = [pixel_shift(scorer, prepared, T_start, R, part(np.asarray(T))) for T in test["fold_T"]]
        test[f"agree_{key}"] = bool(move > 0 and max(gaps) <= config.agree * move)
        test[f"shift_{key}_px"] = {"move": move, "fold_gaps": gaps}


def t_statistic(d: np.ndarray) -> dict:
    """{"mean", "t", "positive"} of held-out improvements d (U,): t = mean / (std / sqrt(U)) (inf when all equal
    and positive, 0 when all zero)."""
    d = np.asarray(d, dtype=np.float64)
    mean = float(d.mean()) if d.size else 0.0
    sd = float(d.std(ddof=1)) if d.size > 1 else 0.0
    t = mean / (sd / np.sqrt(d.size)) if sd > 0 else (np.inf if mean > 0 else 0.0)
    return {"mean": mean, "t": float(t), "positive": int(np.sum(d > 0)), "n": int(d.size)}


def decide(T_start: np.ndarray, T_result: np.ndarray, test: dict,
           config: EvidenceConfig = EvidenceConfig()) -> tuple[np.ndarray, str, str]:
    """(T kept, which: "result" / "rotation" / "start", a one-line reason) from a ``held_out_test``."""
    T_start = np.asarray(T_start, dtype=np.float64)
    if test.get("full") is None:
        return T_start.copy(), "start", (f"kept the start: only {test.get('units', 0)} image regions/frames with "
                                         f"outlines (need {config.min_units}) to test the move on held-out data")
    full, rot = test["full"], test["rotation"]
    trans = test.get("translation") or {"t": np.inf}
    if full["t"] > config.t_crit and trans["t"] > config.t_crit and test.get("agree_full", True):
        return np.array(T_result, dtype=np.float64), "result", (
            f"held-out check passed: the plan fit on half the data improves the other half "
            f"(t = {full['t']:.1f} over {full['n']} units)")
    if config.rotation_only and rot["t"] > config.t_crit and test.get("agree_rotation", True):
        return rotation_part(T_result, T_start), "rotation", (
            f"kept the start's translation and the result's rotation: held-out data support the rotation "
            f"(t = {rot['t']:.1f}) but not the translation on top of it (t = {trans['t']:.1f}, need > "
            f"{config.t_crit:g})")
    return T_start.copy(), "start", (
        f"kept the start: held-out data do not support the move (t = {full['t']:.1f}, rotation alone "
        f"t = {rot['t']:.1f}, need > {config.t_crit:g}; halves agree: {test.get('agree_full')}, rotation "
        f"{test.get('agree_rotation')}); more frames of the rig (several --cloud/--image, or --rig with --frames N) "
        f"may support it")


def axis_uncertainty(scorer, prepared, T: np.ndarray, config: EvidenceConfig = EvidenceConfig()) -> dict:
    """Per camera axis standard deviation of the objective's maximiser over the units (sandwich covariance).

    Returns {"rot_deg": [x, y, z] or None, "trans_m": [...], "units", "method"}; an axis whose curvature is not
    negative (the score is flat or rising there) gets None: the data do not pin it."""
    T = np.asarray(T, dtype=np.float64)
    h = np.array([np.radians(config.step_rot_deg)] * 3 + [config.step_trans_m] * 3)
    E = np.eye(6) * h
    offs = [np.zeros(6)] + [s * E[i] for i in range(6) for s in (1, -1)]
    pairs = [(i, j) for i in range(6) for j in range(i + 1, 6)]
    offs += [si * E[i] + sj * E[j] for i, j in pairs for si in (1, -1) for sj in (1, -1)]
    S, w, _ = unit_scores(scorer, prepared, T, offsets_to_T(np.stack(offs)) @ T, config)  # (U, 73)
    out = {"units": int(len(w)), "method": "sandwich over units", "rot_deg": None, "trans_m": None}
    if len(w) < config.min_units:
        return out
    a = w / w.sum()
    f = a @ S  # (73,) total score
    Hm = np.zeros((6, 6))
    for i in range(6):
        Hm[i, i] = (f[1 + 2 * i] - 2 * f[0] + f[2 + 2 * i]) / h[i] ** 2
    for k, (i, j) in enumerate(pairs):
        pp, pm, mp, mm = f[13 + 4 * k: 17 + 4 * k]
        Hm[i, j] = Hm[j, i] = (pp - pm - mp + mm) / (4 * h[i] * h[j])
    G = (S[:, 1:13:2] - S[:, 2:13:2]) / (2 * h)  # (U, 6) unit gradients
    G = G - a @ G  # about the weighted mean (zero at an exact maximiser)
    n = len(w)
    B = (a[:, None] * G).T @ (a[:, None] * G) * n / (n - 1)
    ok = np.diag(Hm) < 0
    sd = np.full(6, np.nan)
    if ok.any():
        Hi = np.linalg.pinv(Hm[np.ix_(ok, ok)])
        cov = Hi @ B[np.ix_(ok, ok)] @ Hi
        sd[ok] = np.sqrt(np.maximum(np.diag(cov), 0.0))
    rot = [None if not np.isfinite(v) else float(np.degrees(v)) for v in sd[:3]]
    return {**out, "rot_deg": rot, "trans_m": [None if not np.isfinite(v) else float(v) for v in sd[3:]]}


def guarded_walk(scorer, prepared, T_start: np.ndarray, T_result: np.ndarray, fit: Fit,
                 config: EvidenceConfig = EvidenceConfig()) -> tuple[np.ndarray, dict]:
    """``check_move`` for T_start -> T_result, then, while moves are supported and fewer than config.steps were
    made, the plan (``fit`` on all the data) again from the kept pose, checked the same way. Returns (T kept, the
    last check's record with "steps": one {kept, reason} per check)."""
    T0, T_res = np.asarray(T_start, dtype=np.float64), np.asarray(T_result, dtype=np.float64)
    steps = []
    while True:
        T, record = check_move(scorer, prepared, T0, T_res, fit, config)
        steps.append({"kept": record["kept"], "reason": record["reason"]})
        if record["kept"] == "start" or len(steps) >= config.steps:
            break
        T0, T_res = T, np.asarray(fit(scorer, prepared, T), dtype=np.float64)
    if len(steps) > 1 and record["kept"] == "start":  # an earlier step moved: that move is what is kept
        record = {**record, "kept": steps[-2]["kept"], "reason": steps[-2]["reason"] + f" (then {len(steps) - 1} "
                  f"supported step(s); the last was not supported)"}
    moved = camera_axis_offsets(T, T_start)
    record["moved"] = {"rot_deg": [float(v) for v in moved[:3]], "trans_m": [float(v) for v in moved[3:]]}
    return T, {**record, "steps": steps}


def check_move(scorer, prepared, T_start: np.ndarray, T_result: np.ndarray, fit: Fit,
               config: EvidenceConfig = EvidenceConfig()) -> tuple[np.ndarray, dict]:
    """The held-out guard and the uncertainty in one call: (T kept (4, 4), a JSON-ready record)."""
    test = held_out_test(scorer, prepared, T_start, fit, config)
    if test.get("fold_T") is not None:
        agreement(scorer, prepared, T_start, T_result, test, config)
    T_kept, which, reason = decide(T_start, T_result, test, config)
    unc = {**axis_uncertainty(scorer, prepared, T_result, config), "at": "result"}  # the maximiser, kept or not
    moved = camera_axis_offsets(T_kept, T_start)
    return T_kept, {"kept": which, "reason": reason, "test": test, "uncertainty": unc,
                    "moved": {"rot_deg": [float(v) for v in moved[:3]], "trans_m": [float(v) for v in moved[3:]]},
                    "axes": list(AXES)}
