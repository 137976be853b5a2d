"""Continuous refinement after the grid: robust point-to-line Levenberg–Marquardt on LiDAR outlines vs image edges.

The grid search ends within a step or so of the edge scorer's optimum, but in a flat, coupled valley (a yaw turn and
a sideways shift look alike when the outlines sit at similar depths) a shrinking 3-value grid stalls before it walks
along the valley. Here every anchor point is matched to its nearest image edge pixel of the same orientation (within
a gate that shrinks from round to round), and the 6 offsets minimise the robust sum of squared point-to-line
distances n_e . (pi(T p) - e) (e: the edge pixel, sub-pixel along its gradient; n_e: its unit gradient), each
divided by the point's own position noise (the near-far beam gap: a horizontal outline between two rings is only
known to a few pixels). Matches are re-picked after every step.

Offsets are applied like the engine's candidates: T = T_delta @ T with T_delta = [R(rx, ry, rz) | (tx, ty, tz)] in
the camera frame (calib_app.retrieval.sampling). The result is kept only if the edge scorer, anchored at the start,
rates it at least as well as the start (``RefineResult.guard``), so refinement never ends worse in the scorer's own
terms.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import cv2
import numpy as np

from calib_app.config import Config
from calib_app.edges.multi_frame import frame_parts
from calib_app.edges.scorer import EdgePrepared, EdgeScorer, edge_alignment, fine_schedule
from calib_app.geometry.se3 import apply, euler_to_matrix, make_T
from calib_app.retrieval.schedule import Schedule
from calib_app.retrieval.solver import retrieve
from calib_app.retrieval.trace import Trace


@dataclass(frozen=True)
class RefineConfig(Config):
    """gates_px: correspondence gate of each round (pixels); iterations: LM steps per round; robust_px: Cauchy scale
    of the normalised residual; min_noise_px: floor of a point's position noise; min_matches: fewer matches stop the
    round; max_rot_deg / max_trans_m: the whole refinement stays within this box around its start (a trust region);
    guard_sigma_px: potential width of the final score check (4 px: at 2 px image clutter decides and good LM
    results get rejected, measured on KITTI); prior_rot_deg / prior_trans_m: standard deviation of
    a Gaussian prior on the offsets from the start (the initial guess's uncertainty), 0 = none."""

    gates_px: tuple[float, ...] = (8.0, 5.0, 3.0)
    iterations: int = 8
    robust_px: float = 1.0
    min_noise_px: float = 0.5
    min_matches: int = 12
    max_rot_deg: float = 1.0
    max_trans_m: float = 0.10
    guard_sigma_px: float = 4.0
    prior_rot_deg: float = 0.0
    prior_trans_m: float = 0.0


@dataclass
class TargetlessResult:
    """What ``retrieve_and_refine`` returns: T_cam_lidar (4, 4) the final extrinsic; trace: the grid stage's Trace
    (its T_final is the refinement's start); refine: the RefineResult (None when refinement was off)."""

    T_cam_lidar: np.ndarray
    trace: Trace
    refine: "RefineResult | None"


def retrieve_and_refine(scorer: EdgeScorer, frame, T_init: np.ndarray, schedule: Schedule | str | None = None, *,
                        prepared: EdgePrepared | None = None, refine: "RefineConfig | None" = None,
                        T_gt: np.ndarray | None = None) -> TargetlessResult:
    """The edge method from an initial extrinsic: the engine's ``retrieve`` with ``schedule`` (default
    ``edge_scorer.fine_schedule()``), then point-to-line LM (``refine``, default RefineConfig(); pass
    ``RefineConfig(gates_px=())`` to skip it). Both stages keep their start when the scorer rates it higher."""
    if prepared is None:
        prepared = scorer.prepare(frame)
    trace = retrieve(scorer, None, T_init, fine_schedule() if schedule is None else schedule,
                     prepared=prepared, T_gt=T_gt, method=getattr(scorer, "name", "edge"))
    cfg = RefineConfig() if refine is None else refine
    if not cfg.gates_px:
        return TargetlessResult(trace.T_final.copy(), trace, None)
    res = refine_point_to_line(scorer, prepared, trace.T_final, cfg)
    return TargetlessResult(res.T_cam_lidar.copy(), trace, res)


@dataclass
class RefineResult:
    """T_cam_lidar (4, 4) after refinement (or the start, when the guard rejected it); T_refined: the LM result
    before the guard; rounds: per step (gate, matches, rms of normalised residuals); guard: the scorer's scores."""

    T_cam_lidar: np.ndarray
    T_refined: np.ndarray
    rounds: list[dict] = field(default_factory=list)
    guard: dict = field(default_factory=dict)


@dataclass(frozen=True, eq=False)
class EdgeMatchMaps:
    """Per orientation c: nearest[c] (H, W, 2) float32 sub-pixel position (u, v) of the nearest edge pixel of that
    orientation, normal[c] (H, W, 2) float32 its unit gradient direction, dist[c] (H, W) float32 the distance."""

    nearest: np.ndarray
    normal: np.ndarray
    dist: np.ndarray


def edge_match_maps(prepared: EdgePrepared) -> EdgeMatchMaps:
    """Nearest-edge lookups for both orientation maps of ``prepared`` (cached on it)."""
    cached = prepared.cache.get("match_maps")
    if cached is not None:
        return cached
    gx, gy = prepared.gradients
    mag = np.hypot(gx, gy)
    H, W = mag.shape
    nearest, normal, dist = [], [], []
    for c in range(prepared.distance.shape[0]):
        edges = prepared.distance[c] == 0
        d, lab = cv2.distanceTransformWithLabels((~edges).astype(np.uint8), cv2.DIST_L2, 5,
                                                 labelType=cv2.DIST_LABEL_PIXEL)
        ys, xs = np.nonzero(edges)  # label k (1-based) is the k-th edge pixel in row-major order
        if ys.size == 0:
            nearest.append(np.full((H, W, 2), 1e6, np.float32))
            normal.append(np.zeros((H, W, 2), np.float32))
            dist.append(np.full((H, W), 1e6, np.float32))
            continue
        nx, ny = gx[ys, xs], gy[ys, xs]
        norm = np.maximum(np.hypot(nx, ny), 1e-6)
        nx, ny = nx / norm, ny / norm
        # sub-pixel: parabola through the gradient magnitude at -1, 0, +1 px along the normal
        m0, mm, mp = mag[ys, xs], sample_bilinear(mag, xs - nx, ys - ny), sample_bilinear(mag, xs + nx, ys + ny)
        den = mm - 2 * m0 + mp
        off = np.where(den < -1e-6, np.clip(0.5 * (mm - mp) / np.where(den < -1e-6, den, -1.0), -0.5, 0.5), 0.0)
        pos = np.stack([xs + off * nx, ys + off * ny], axis=1).astype(np.float32)  # (K, 2)
        nrm = np.stack([nx, ny], axis=1).astype(np.float32)  # (K, 2)
        nearest.append(pos[lab - 1])  # (H, W, 2) gather by label
        normal.append(nrm[lab - 1])  # (H, W, 2)
        dist.append(d.astype(np.float32))
    maps = EdgeMatchMaps(np.stack(nearest), np.stack(normal), np.stack(dist))
    prepared.cache["match_maps"] = maps
    return maps


def refine_point_to_line(scorer: EdgeScorer, prepared: EdgePrepared, T_start: np.ndarray,
                         config: RefineConfig = RefineConfig()) -> RefineResult:
    """Refine T_start (4, 4) with robust point-to-line LM (see module docstring).

    ``prepared`` may also be a multi_frame.MultiFramePrepared (with its MultiFrameEdgeScorer): the residuals of all
    frames are stacked, each frame's weights scaled so that every frame has the same total weight, and the guard
    compares the mean of the per-frame scores."""
    T_start = np.asarray(T_start, dtype=np.float64)
    if T_start.shape != (4, 4):
        raise ValueError(f"T_start must be (4, 4), got {T_start.shape}")
    base, parts = frame_parts(scorer, prepared)
    sets = []  # per frame: (camera, match maps, anchored state, points, weights, maps, noise)
    for part in parts:
        state = base.anchored(part, T_start)
        pts, w, chan, slack = base.anchor_arrays(state)
        noise = np.maximum(slack / np.sqrt(3.0), config.min_noise_px)  # uniform over +-slack -> std slack / sqrt(3)
        sets.append([part.camera, edge_match_maps(part), state, pts, w, chan, noise])
    if len(sets) > 1:  # every frame the same total weight (one frame: weights unchanged)
        totals = np.array([max(float(s[4].sum()), 1e-12) for s in sets])
        for s, tot in zip(sets, totals):
            s[4] = s[4] * (totals.mean() / tot)
    x = np.zeros(6)  # offsets (rx, ry, rz, tx, ty, tz) of T = T_delta(x) @ T_start
    lam = 1e-3
    rounds: list[dict] = []
    box = np.array([np.radians(config.max_rot_deg)] * 3 + [config.max_trans_m] * 3)
    prior = None
    if config.prior_rot_deg > 0 or config.prior_trans_m > 0:
        sd = np.array([np.radians(config.prior_rot_deg)] * 3 + [config.prior_trans_m] * 3)
        prior = np.where(sd > 0, 1.0 / np.where(sd > 0, sd, 1.0) ** 2, 0.0)  # (6,) information of the prior
    for gate in config.gates_px:
        for _ in range(config.iterations):
            T = _delta(x) @ T_start
            lins = [_linearise(cam, maps, T, pts, chan, gate) for cam, maps, _, pts, _, chan, _ in sets]
            if any(lin is None for lin in lins) or sum(lin[0].size for lin in lins) < config.min_matches:
                break
            H, g = np.zeros((6, 6)), np.zeros(6)
            cost0 = _prior_cost(x, prior)
            rms = []
            for (_, _, _, _, w, _, noise), (r, J, sel, _, _) in zip(sets, lins):
                wn = w[sel] / noise[sel] ** 2
                rn = r / noise[sel]
                cost0 += _cauchy_cost(rn, w[sel], config.robust_px)
                rw = wn / (1.0 + (rn / config.robust_px) ** 2)  # IRLS weights of the Cauchy kernel
                H += J.T @ (J * rw[:, None])
                g += J.T @ (rw * r)
                rms.append(rn)
            if prior is not None:
                H = H + np.diag(prior)
                g = g + prior * x
            accepted = False
            for _try in range(6):
                step = -np.linalg.solve(H + lam * np.diag(np.diag(H) + 1e-9), g)
                x_new = np.clip(x + step, -box, box)
                # the same matches at the new pose: did the robust cost drop?
                T_new = _delta(x_new) @ T_start
                cost = _prior_cost(x_new, prior)
                for (cam, _, _, pts, w, _, noise), lin in zip(sets, lins):
                    sel = lin[2]
                    cost += _cauchy_cost(_residuals_fixed(cam, T_new, pts[sel], lin) / noise[sel], w[sel],
                                         config.robust_px)
                if cost < cost0:
                    x, lam, accepted = x_new, max(lam / 3.0, 1e-6), True
                    break
                lam *= 4.0
            rn_all = np.concatenate(rms)
            rounds.append({"gate_px": gate, "matches": int(rn_all.size),
                           "rms": float(np.sqrt(np.mean(rn_all ** 2))), "accepted": accepted})
            if not accepted or np.all(np.abs(step) < np.array([1e-5] * 3 + [1e-4] * 3)):
                break
    T_refined = _delta(x) @ T_start
    # the guard: the scorer's own objective, anchored at the start, at a sharp potential (mean over frames)
    s_ref, s_start = np.mean([edge_alignment(cam, state.distance, *base.anchor_arrays(state),
                                             np.stack([T_refined, T_start]), config.guard_sigma_px)
                              for cam, _, state, *_ in sets], axis=0)
    keep = bool(s_ref >= s_start)
    return RefineResult(T_cam_lidar=T_refined if keep else T_start.copy(), T_refined=T_refined, rounds=rounds,
                        guard={"start_score": float(s_start), "refined_score": float(s_ref), "kept": keep})


# ----------------------------------------------------------------------------------------------------- internals
_REMAP_WIDTH = 4096  # cv2.remap takes maps under 32767 wide: the K sample positions go in rows of this width


def sample_bilinear(image: np.ndarray, x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Bilinear samples of a float32 image (H, W) at K positions x, y (K,) (pixels, edges replicated) -> (K,).

    The positions are laid out as a (ceil(K / 4096), 4096) map for cv2.remap, whose maps must stay under 32767
    pixels in each direction (a 1.4 MP camera has more edge pixels than that)."""
    k = int(np.size(x))
    if k == 0:
        return np.zeros(0, np.float32)
    rows = -(-k // _REMAP_WIDTH)
    width = min(k, _REMAP_WIDTH)
    mx = np.zeros(rows * width, np.float32)
    my = np.zeros(rows * width, np.float32)
    mx[:k], my[:k] = x, y
    out = cv2.remap(np.asarray(image, np.float32), mx.reshape(rows, width), my.reshape(rows, width),
                    cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
    return out.reshape(-1)[:k]


def _delta(x: np.ndarray) -> np.ndarray:
    return make_T(euler_to_matrix(x[:3]), x[3:])


def _prior_cost(x: np.ndarray, prior: np.ndarray | None) -> float:
    return 0.0 if prior is None else float(np.sum(prior * x * x))


def _cauchy_cost(rn: np.ndarray, w: np.ndarray, c: float) -> float:
    return float(np.sum(w * np.log1p((rn / c) ** 2)))


def _linearise(cam, maps: EdgeMatchMaps, T: np.ndarray, pts: np.ndarray, chan: np.ndarray, gate: float):
    """Matches within the gate at pose T: residuals r (K,), Jacobian J (K, 6), indices sel (K,) into the anchor set,
    plus the matched edge positions and normals (kept in the returned tuple for _residuals_fixed)."""
    pc = apply(T, pts)  # (A, 3)
    uv, z = cam.project(pc)
    ok = (z > 0.5) & cam.in_image(uv, margin=1.0)
    idx = np.flatnonzero(ok)
    ui = np.rint(uv[idx, 0]).astype(np.int64)
    vi = np.rint(uv[idx, 1]).astype(np.int64)
    c = chan[idx]
    e = maps.nearest[c, vi, ui]  # (K, 2)
    n = maps.normal[c, vi, ui]  # (K, 2)
    d = np.hypot(*(uv[idx] - e).T)
    good = d < gate
    idx, e, n = idx[good], e[good], n[good]
    if idx.size == 0:
        return None
    r = np.sum(n * (uv[idx] - e), axis=1)  # (K,) signed point-to-line distance, px
    X, Y, Z = pc[idx, 0], pc[idx, 1], pc[idx, 2]
    fx, fy = cam.fx, cam.fy
    # d(u, v)/d(p_cam), then d(p_cam)/d(offsets): rotation about the camera centre (dp = theta x p), translation
    du_dp = np.stack([fx / Z, np.zeros_like(Z), -fx * X / Z ** 2], axis=1)  # (K, 3)
    dv_dp = np.stack([np.zeros_like(Z), fy / Z, -fy * Y / Z ** 2], axis=1)  # (K, 3)
    dr_dp = n[:, :1] * du_dp + n[:, 1:] * dv_dp  # (K, 3)
    p = pc[idx]
    dr_dtheta = np.cross(p, dr_dp)  # d/dtheta of g . (theta x p) = (p x g)
    J = np.concatenate([dr_dtheta, dr_dp], axis=1)  # (K, 6)
    return r, J, idx, e, n


def _residuals_fixed(cam, T: np.ndarray, pts_sel: np.ndarray, lin) -> np.ndarray:
    _, _, _, e, n = lin
    uv, z = cam.project(apply(T, pts_sel))
    r = np.sum(n * (uv - e), axis=1)
    return np.where(np.isfinite(r), r, 1e3)
