"""The seed's pose-based cost volume (MaFreeI2P Eq. 3-4 and 6), vectorised over candidates, chunked under a memory cap.

For candidate i (a T_cam_lidar), every LiDAR point p_j is projected with the feature-resolution camera, its pixel
rounded (u~ = floor(u + 0.5): pixel (0, 0) is centred at (0, 0), as in PinholeCamera), and
    F~3d_i[u~] = mean of F3d_j over the points landing on u~          (zero where none; Eq. 3)
    W~3d_i[u~] = sum of y3d_j over the points landing on u~           (Eq. 6)
A point "lands" when its depth z > min_depth and its rounded pixel lies inside the W x H feature grid.
ZOIF (zero out inferior features): F3d_j is replaced by 0 when y3d_j < 0.5; the point still counts in the mean's
denominator |G| (the paper zeroes the feature, it does not drop the point). The unit fed to the similarity net is
    unit_i = [F2d (f), F~3d_i (f), W2d = y2d (1), W~3d_i (1)]        -> (2f + 2, H, W)
A disabled weight (use_w2d / use_w3d False) is a zero channel, so the channel count never changes (a network seeing
a constant zero channel is the network without it).
Optionally (``correlation=True``, our addition to the seed's unit) a last channel C_i[u~] = F2d[u~] . F~3d_i[u~], the
dot product of the two halves: F_s's first layer is linear and cannot form this product itself, yet it is the
matching evidence (the seed's "distance" score is built from it). By linearity C_i[u~] = mean_j F2d[u~] . F3d_j, so
it is a per-hit scalar that rides along in the same scatter-mean.

Structure that is exploited (all exact, tested against ``reference_cost_volume``):
  * Candidates sharing a rotation (a grid's rotation x translation product) share q = R p: it is computed once per
    rotation group and each candidate only adds its translation.
  * Culling: for a rotation group, a point that cannot land in the image for ANY translation in the group's
    bounding box is dropped before the per-candidate work (conservative interval test, undistorted cameras only).
  * The 2D half of a unit is the same for every candidate; the factored path never materialises it M times.
  * A linear first layer commutes with the scatter-mean. If the similarity net starts with a 1x1 conv
    z = A [F2d; F~3d; w2; w3] + b, with A = [A2 | A3 | a_w2 | a_w3], then per pixel
        z = (A2 F2d + a_w2 y2d + b)  +  mean_{j in G}(A3 F3d_j)  +  a_w3 * sum_{j in G} y3d_j
    (mean(A3 F) = A3 mean(F), and A3 0 = 0 where a pixel is empty). The first bracket is computed once per frame,
    A3 F3d_j once per point (c channels instead of f), and only c + 2 channels are scattered per candidate.
    The correlation channel adds a_c * mean_{j in G}(F2d[u~] . F3d_j): each hit's row gets a_c times its dot product
    (looked up in a (N, HW) table of all point-pixel dot products when it fits the memory cap) before the scatter.
  * The fused kernel (``native.py``): where its float32 arithmetic is this path's (undistorted, unskewed camera, no
    autograd graph), one C loop per chunk does the projection, the scatter and the mean, and the cull is C too.
"""

from __future__ import annotations

import contextlib
import dataclasses
import math
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from typing import Callable, Iterator

import numpy as np
import torch

from calib_app.config import Config
from calib_app.geometry.camera import PinholeCamera
from calib_app.mafree import native

_BYTES_PER_PROJECTED = 48  # temporaries per (candidate, point) pair in the projection: ~10 float32/bool arrays


@dataclasses.dataclass(frozen=True)
class CostVolumeConfig(Config):
    """Switches of the seed's similarity input (ZOIF, W2d, W~3d) and the engine's resource limits."""

    zoif: bool = True
    zoif_threshold: float = 0.5
    use_w2d: bool = True
    use_w3d: bool = True
    min_depth: float = 0.1
    memory_cap_bytes: int = 256 * 2**20  # per chunk of candidates (projection temporaries + scatter buffers + output)
    chunk_elements: int = 2**19  # (candidates x points) per projection chunk: keeps temporaries in cache
    cull: bool = True
    dtype: str = "float32"  # "float64" for exact comparisons in tests

    def __post_init__(self) -> None:
        if self.dtype not in ("float32", "float64"):
            raise ValueError(f"dtype must be float32 or float64, got {self.dtype!r}")
        if self.memory_cap_bytes < 2**16:
            raise ValueError(f"memory_cap_bytes must be >= 65536, got {self.memory_cap_bytes}")
        if self.chunk_elements < 1:
            raise ValueError(f"chunk_elements must be >= 1, got {self.chunk_elements}")

    @property
    def torch_dtype(self) -> torch.dtype:
        return torch.float64 if self.dtype == "float64" else torch.float32


@dataclass
class HitChunk:
    """The (candidate, point) pairs of one chunk of candidates that land in the feature grid.

    candidates: (Mc,) int64 indices into the full candidate set; local: (P,) index into ``candidates``;
    point: (P,) index into the cloud; pixel: (P,) flat pixel v * W + u.
    """

    candidates: torch.Tensor
    local: torch.Tensor
    point: torch.Tensor
    pixel: torch.Tensor


@dataclass
class Timings:
    """Seconds spent in the last call, accumulated over its chunks."""

    project_s: float = 0.0
    scatter_s: float = 0.0
    score_s: float = 0.0
    points_considered: int = 0  # sum over candidates of the points left after culling
    hits: int = 0  # (candidate, point) pairs that landed

    def as_dict(self) -> dict[str, float]:
        return dataclasses.asdict(self)

    def wall_split(self, wall_s: float, workers: int) -> dict[str, float]:
        """The stage times rescaled so they add up to ``wall_s`` (with several workers they are thread-seconds), plus
        the raw thread-seconds and counters."""
        stages = self.project_s + self.scatter_s + self.score_s
        k = wall_s / stages if stages > 0 else 0.0
        return {"project_s": self.project_s * k, "scatter_s": self.scatter_s * k, "score_s": self.score_s * k,
                "wall_s": wall_s, "workers": workers, "thread_project_s": self.project_s,
                "thread_scatter_s": self.scatter_s, "thread_score_s": self.score_s,
                "points_considered": self.points_considered, "hits": self.hits}


def _as_tensor(x, dtype: torch.dtype, keep_graph: bool = False) -> torch.Tensor:
    if isinstance(x, torch.Tensor):
        return x.to(dtype) if keep_graph else x.detach().to(dtype)
    return torch.as_tensor(np.asarray(x), dtype=dtype)


def _rotation_groups(T_cand: np.ndarray) -> list[np.ndarray]:
    """Indices of the candidates grouped by identical rotation block, each group in candidate order."""
    keys = np.round(T_cand[:, :3, :3].reshape(len(T_cand), 9), 12)
    _, inverse = np.unique(keys, axis=0, return_inverse=True)
    inverse = inverse.reshape(-1)
    order = np.argsort(inverse, kind="stable")
    splits = np.flatnonzero(np.diff(inverse[order])) + 1
    groups = np.split(order, splits)
    return sorted(groups, key=lambda g: int(g[0]))


def _normalised_bounds(camera: PinholeCamera) -> tuple[float, float, float, float]:
    """Normalised-coordinate box of pixels that round into the image (undistorted, no skew)."""
    xa = (-0.5 - camera.cx) / camera.fx
    xb = (camera.width - 0.5 - camera.cx) / camera.fx
    ya = (-0.5 - camera.cy) / camera.fy
    yb = (camera.height - 0.5 - camera.cy) / camera.fy
    return xa, xb, ya, yb


def cull_points(q: torch.Tensor, t_lo: np.ndarray, t_hi: np.ndarray, camera: PinholeCamera,
                min_depth: float) -> torch.Tensor:
    """Indices (K,) of points q (N, 3) (rotated, camera axes) that may land in the image for SOME translation in the
    box [t_lo, t_hi] (3,). Conservative: never drops a point that lands for a translation in the box.

    For (x + tx) / (z + tz) to fall in [xa, xb] at some z in [z0, z1] it is necessary that xb z >= x_lo at an end
    of the z interval and x_hi - xa z >= 0 at an end (a linear function peaks at an end); the same for y. A slack
    far above the rounding error of q's dtype keeps the test conservative in float32 too.
    """
    exact_box = not camera.is_distorted and camera.K[0, 1] == 0.0
    if exact_box and q.dtype == torch.float32 and not q.requires_grad and native.library() is not None:
        return native.cull_box(q, t_lo, t_hi, min_depth, _normalised_bounds(camera))  # the same test, in C
    z_lo = q[:, 2] + float(t_lo[2])
    z_hi = q[:, 2] + float(t_hi[2])
    keep = z_hi > min_depth
    if exact_box:
        z0 = torch.clamp(z_lo, min=min_depth)
        z1 = torch.clamp(z_hi, min=min_depth)
        xa, xb, ya, yb = _normalised_bounds(camera)
        rel = 1e-4 if q.dtype == torch.float32 else 1e-10
        scale = rel * (1.0 + max(abs(xa), abs(xb), abs(ya), abs(yb)))
        slack = scale * (1.0 + q.abs().amax(dim=1) + float(np.abs(t_lo).max() + np.abs(t_hi).max()))  # (N,)
        for axis, a, b in ((0, xa, xb), (1, ya, yb)):
            lo = q[:, axis] + float(t_lo[axis]) - slack
            hi = q[:, axis] + float(t_hi[axis]) + slack
            keep &= torch.maximum(b * z0, b * z1) >= lo
            keep &= torch.maximum(hi - a * z0, hi - a * z1) >= 0
    return keep.nonzero().squeeze(1)


def _compact_parts(idx: np.ndarray, t: np.ndarray, size: int) -> list[np.ndarray]:
    """Split ``idx`` into parts of <= ``size`` whose translations t[idx] (., 3) span small boxes: recursive halving
    along the widest axis (a k-d split), so each chunk's own cull is tight. Parts keep ascending order."""
    if len(idx) <= size:
        return [idx]
    tt = t[idx]
    axis = int(np.argmax(tt.max(axis=0) - tt.min(axis=0)))
    order = np.argsort(tt[:, axis], kind="stable")
    n_left = int(np.ceil(len(idx) / size / 2)) * size  # left half: a whole number of chunks
    n_left = min(max(n_left, 1), len(idx) - 1)
    left, right = np.sort(idx[order[:n_left]]), np.sort(idx[order[n_left:]])
    return _compact_parts(left, t, size) + _compact_parts(right, t, size)


@dataclass
class ChunkTask:
    """Consecutive candidates of one rotation group: candidates (Mc,) global indices, t (Mc, 3) their translations,
    q (Ng, 3) the group's rotated points that survived the group's cull, keep (Ng,) their indices in the cloud."""

    candidates: np.ndarray
    t: np.ndarray
    q: torch.Tensor
    keep: torch.Tensor
    subcull: bool


def plan_chunks(points: torch.Tensor, camera: PinholeCamera, T_cand: np.ndarray, *, min_depth: float = 0.1,
                cull: bool = True, max_candidates: int | None = None, chunk_elements: int = 2**19,
                memory_cap_bytes: int = 256 * 2**20, dtype: torch.dtype = torch.float32) -> list[ChunkTask]:
    """Split candidates T_cam_lidar (M, 4, 4) into chunk tasks: q = R p once per rotation group, first-stage cull
    against the group's translation box, then chunks of consecutive candidates sized for the cache
    (``chunk_elements`` candidate x point pairs), the memory cap and ``max_candidates``."""
    T_cand = np.asarray(T_cand, dtype=np.float64)
    if T_cand.ndim != 3 or T_cand.shape[1:] != (4, 4):
        raise ValueError(f"candidates must be (M, 4, 4), got {T_cand.shape}")
    if points.ndim != 2 or points.shape[1] != 3:
        raise ValueError(f"points must be (N, 3), got {tuple(points.shape)}")
    pts64 = points.to(torch.float64)
    tasks = []
    for group in _rotation_groups(T_cand):
        R = torch.as_tensor(T_cand[group[0], :3, :3])
        t_all = T_cand[group, :3, 3]  # (Mg, 3)
        q = (pts64 @ R.T).to(dtype)  # (N, 3) rotated into camera axes, translation not yet added
        if cull:
            keep = cull_points(q, t_all.min(axis=0), t_all.max(axis=0), camera, min_depth)
            q = q.index_select(0, keep)  # (Ng, 3)
        else:
            keep = torch.arange(len(q))
        n_group = max(1, int(q.shape[0]))
        step = max(1, min(len(group), chunk_elements // n_group, memory_cap_bytes // (n_group * _BYTES_PER_PROJECTED)))
        if max_candidates is not None:
            step = max(1, min(step, max_candidates))
        for part in _compact_parts(np.arange(len(group)), t_all, step):
            tasks.append(ChunkTask(group[part], t_all[part], q, keep, subcull=cull and len(part) < len(group)))
    return tasks


def chunk_points(task: ChunkTask, camera: PinholeCamera, min_depth: float) -> tuple[torch.Tensor, torch.Tensor]:
    """The chunk's points after its own (second-stage) cull: q (Nv, 3) rotated, keep (Nv,) their cloud indices."""
    q, keep = task.q, task.keep
    if task.subcull and len(q):
        sub = cull_points(q, task.t.min(axis=0), task.t.max(axis=0), camera, min_depth)
        q, keep = q.index_select(0, sub), keep.index_select(0, sub)
    return q, keep


def project_chunk(task: ChunkTask, camera: PinholeCamera, min_depth: float = 0.1,
                  timings: Timings | None = None) -> HitChunk:
    """The landing (candidate, point) pairs of one chunk task. In grid order consecutive candidates share all but
    the slowest-varying offsets, so the chunk's own translation box culls far more than the group's (second stage)."""
    t0 = time.perf_counter()
    q, keep = chunk_points(task, camera, min_depth)  # (Nv, 3), (Nv,)
    n_vis, mc = int(q.shape[0]), len(task.candidates)
    cands = torch.as_tensor(task.candidates)
    if n_vis == 0:
        empty = torch.zeros(0, dtype=torch.int64)
        if timings is not None:
            timings.project_s += time.perf_counter() - t0
        return HitChunk(cands, empty, empty, empty)
    W, H = camera.width, camera.height
    t = torch.as_tensor(task.t, dtype=q.dtype)  # (Mc, 3)
    X = q[:, 0] + t[:, 0:1]  # (Mc, Nv)
    Y = q[:, 1] + t[:, 1:2]  # (Mc, Nv)
    Z = q[:, 2] + t[:, 2:3]  # (Mc, Nv)
    if not camera.is_distorted:
        valid = Z > min_depth
        inv_z = torch.reciprocal(Z)
        X.mul_(inv_z)  # normalised x
        Y.mul_(inv_z)  # normalised y
        skew = float(camera.K[0, 1])
        u = X.mul_(camera.fx).add_(camera.cx) if skew == 0.0 else X.mul(camera.fx).add_(Y, alpha=skew).add_(camera.cx)
        v = Y.mul_(camera.fy).add_(camera.cy)
    else:
        uv, z = camera.project_torch(torch.stack([X, Y, Z], dim=-1))  # (Mc, Nv, 2)
        valid = z > min_depth
        u, v = uv[..., 0], uv[..., 1]
    valid &= u >= -0.5
    valid &= u < W - 0.5
    valid &= v >= -0.5
    valid &= v < H - 0.5
    flat = valid.view(-1).nonzero().squeeze(1)  # (P,) positions in the (Mc, Nv) grid, candidate-major
    # floor(u + 0.5) is exact in float (0.5 is a multiple of u's ulp), and u in [-0.5, W - 0.5) gives 0..W-1
    pixel_f = torch.floor(v.reshape(-1).index_select(0, flat).add_(0.5)).mul_(W)  # (P,)
    pixel_f += torch.floor(u.reshape(-1).index_select(0, flat).add_(0.5))
    pixel = pixel_f.long()  # (P,) v * W + u
    local = torch.repeat_interleave(torch.arange(mc), valid.sum(dim=1))  # (P,) rows of a candidate-major nonzero
    point = keep.index_select(0, flat - local * n_vis)
    if timings is not None:
        timings.points_considered += mc * n_vis
        timings.hits += int(flat.numel())
        timings.project_s += time.perf_counter() - t0
    return HitChunk(cands, local, point, pixel)


def project_hits(points: torch.Tensor, camera: PinholeCamera, T_cand: np.ndarray, *, min_depth: float = 0.1,
                 cull: bool = True, max_candidates: int | None = None, chunk_elements: int = 2**19,
                 memory_cap_bytes: int = 256 * 2**20, dtype: torch.dtype = torch.float32,
                 timings: Timings | None = None) -> Iterator[HitChunk]:
    """Project ``points`` (N, 3) (LiDAR frame) with every candidate T_cam_lidar (M, 4, 4) through ``camera`` (feature
    resolution) and yield the landing pairs chunk by chunk (each chunk inside one rotation group)."""
    tasks = plan_chunks(points, camera, T_cand, min_depth=min_depth, cull=cull, max_candidates=max_candidates,
                        chunk_elements=chunk_elements, memory_cap_bytes=memory_cap_bytes, dtype=dtype)
    for task in tasks:
        yield project_chunk(task, camera, min_depth, timings)


def scatter_sum(hits: HitChunk, values: torch.Tensor, n_pixels: int,
                hit_values: Callable[[HitChunk, torch.Tensor], None] | None = None) -> torch.Tensor:
    """Per-candidate, per-pixel sums of point ``values`` (N, k): -> (Mc, n_pixels, k) (zero where no point lands).
    ``hit_values(hits, rows)`` may add per-hit terms in place to the gathered rows (P, k) before they are summed."""
    mc = len(hits.candidates)
    out = torch.zeros(mc * n_pixels, values.shape[1], dtype=values.dtype)
    if hits.point.numel():
        rows = values.index_select(0, hits.point)  # (P, k)
        if hit_values is not None:
            hit_values(hits, rows)
        out.index_add_(0, hits.local * n_pixels + hits.pixel, rows)  # (Mc*HW, k)
    return out.view(mc, n_pixels, values.shape[1])  # (Mc, HW, k)


@contextlib.contextmanager
def torch_threads(n: int) -> Iterator[None]:
    """Run the block with ``n`` intra-op torch threads in this thread, then restore the previous count."""
    previous = torch.get_num_threads()
    if n != previous:
        torch.set_num_threads(n)
    try:
        yield
    finally:
        if torch.get_num_threads() != previous:
            torch.set_num_threads(previous)


def run_chunks(tasks: list, fn: Callable, workers: int = 1) -> list:
    """``[fn(task) for task in tasks]``, on ``workers`` threads when > 1 (torch ops release the GIL; each thread
    then runs single-threaded torch ops, restored afterwards), so every stage of the pipeline uses all cores."""
    if workers <= 1 or len(tasks) <= 1:
        return [fn(t) for t in tasks]
    inference, grad = torch.is_inference_mode_enabled(), torch.is_grad_enabled()

    def in_mode(task):  # autograd modes are thread-local: carry the caller's into the workers
        with torch.inference_mode(inference), torch.set_grad_enabled(grad):
            return fn(task)

    # OpenMP thread counts are per thread: each worker sets its own to 1, and the caller's team stays idle (a
    # spinning OpenMP worker would steal a core from the chunk workers)
    with torch_threads(1), ThreadPoolExecutor(max_workers=workers, initializer=torch.set_num_threads,
                                              initargs=(1,)) as pool:
        return list(pool.map(in_mode, tasks))


@dataclass
class CorrelationHook:
    """``hook(hits, rows)``: adds ``direction`` (k,) x F2d[pixel] . F3d_used[point] to the first k columns of each
    hit's row (the correlation channel; the fused kernel computes the same from ``volume`` and ``direction``)."""

    volume: "PoseCostVolume"
    direction: torch.Tensor

    def __call__(self, hits: HitChunk, rows: torch.Tensor) -> None:
        d = self.direction
        rows[:, :len(d)].addcmul_(self.volume.hit_dots(hits).unsqueeze(1), d.unsqueeze(0))


class PoseCostVolume:
    """The cost volume of one frame: features and cloud fixed, candidates given per call.

    points: (N, 3) LiDAR frame; camera: the camera at the feature resolution (W x H of F2d);
    F2d: (f, H, W); F3d: (N, f); y2d: (H, W) or None (-> ones); y3d: (N,) or None (-> ones);
    correlation: append the channel F2d . F~3d (units of 2f + 3 channels; see the module docstring);
    differentiable: keep the autograd graph of F2d, F3d, y2d and y3d, so that ``volume()`` back-propagates into
    the backbone (end-to-end training; the engine's inference detaches them). Gradients follow the scatter-mean
    (each hit's share of its pixel) and flow to the features only: the pixel a point lands on is not
    differentiable.
    """

    def __init__(self, points, camera: PinholeCamera, F2d, F3d, y2d=None, y3d=None,
                 config: CostVolumeConfig = CostVolumeConfig(), correlation: bool = False,
                 differentiable: bool = False):
        dt = config.torch_dtype
        self.config = config
        self.camera = camera
        self.points = _as_tensor(points, torch.float64)
        if self.points.ndim != 2 or self.points.shape[1] != 3:
            raise ValueError(f"points must be (N, 3), got {tuple(self.points.shape)}")
        n = self.points.shape[0]
        graph = bool(differentiable)
        self.F2d = _as_tensor(F2d, dt, graph)
        if self.F2d.ndim != 3 or self.F2d.shape[1:] != (camera.height, camera.width):
            raise ValueError(f"F2d must be (f, {camera.height}, {camera.width}) to match the feature camera, "
                             f"got {tuple(self.F2d.shape)}")
        self.f = int(self.F2d.shape[0])
        self.F3d = _as_tensor(F3d, dt, graph)
        if self.F3d.shape != (n, self.f):
            raise ValueError(f"F3d must be (N={n}, f={self.f}), got {tuple(self.F3d.shape)}")
        self.y2d = torch.ones(camera.height, camera.width, dtype=dt) if y2d is None else _as_tensor(y2d, dt, graph)
        if self.y2d.shape != (camera.height, camera.width):
            raise ValueError(f"y2d must be ({camera.height}, {camera.width}), got {tuple(self.y2d.shape)}")
        self.y3d = torch.ones(n, dtype=dt) if y3d is None else _as_tensor(y3d, dt, graph).reshape(-1)
        if self.y3d.shape != (n,):
            raise ValueError(f"y3d must be (N={n},), got {tuple(self.y3d.shape)}")
        self.H, self.W = camera.height, camera.width
        self.HW = self.H * self.W
        self.correlation = bool(correlation)
        self.n_channels = 2 * self.f + 2 + int(self.correlation)
        keep = (self.y3d >= config.zoif_threshold) if config.zoif else torch.ones(n, dtype=torch.bool)
        self.F3d_used = self.F3d * keep[:, None].to(dt)  # (N, f) ZOIF applied
        self.F2d_hw = self.F2d.permute(1, 2, 0).reshape(self.HW, self.f).contiguous()  # (HW, f)
        self._dot_table = None
        if self.correlation and n * self.HW * self.F2d.element_size() <= config.memory_cap_bytes // 2:
            self._dot_table = (self.F3d_used @ self.F2d_hw.T).reshape(-1)  # (N * HW,) every point . every pixel
        # the fused C kernel (retrieval/native.py) does the torch path's float32 arithmetic for an undistorted,
        # unskewed camera; it keeps no autograd graph, so training's differentiable volume stays on torch
        self.native = (not graph and dt == torch.float32 and not camera.is_distorted and camera.K[0, 1] == 0.0
                       and self.F2d.device.type == "cpu" and self.F3d.device.type == "cpu"
                       and native.library() is not None)
        self.timings = Timings()

    def hit_dots(self, hits: HitChunk) -> torch.Tensor:
        """F2d[pixel] . F3d_used[point] for every hit: (P,)."""
        if self._dot_table is not None:
            return self._dot_table.index_select(0, hits.point * self.HW + hits.pixel)
        out = torch.empty(hits.point.numel(), dtype=self.F2d.dtype)
        block = 2**15  # bounds the (block, f) gathers when the table would not fit
        for a in range(0, len(out), block):
            p, q = hits.point[a:a + block], hits.pixel[a:a + block]
            out[a:a + block] = (self.F3d_used.index_select(0, p) * self.F2d_hw.index_select(0, q)).sum(1)
        return out

    def correlation_rows(self, direction: torch.Tensor) -> "CorrelationHook":
        """A ``scatter_sum`` hook adding ``direction`` (k,) x each hit's dot product to the first k columns of its
        row."""
        return CorrelationHook(self, direction)

    def unit_values(self) -> tuple[torch.Tensor, Callable | None]:
        """The per-point values the materialised units scatter: F3d_used (N, f), plus a zero column (N, f + 1) that
        the hook fills with each hit's dot product when the correlation channel is on."""
        if not self.correlation:
            return self.F3d_used, None
        direction = torch.zeros(self.f + 1, dtype=self.F3d_used.dtype)
        direction[self.f] = 1.0
        values = torch.cat([self.F3d_used, torch.zeros(len(self.F3d_used), 1, dtype=self.F3d_used.dtype)], 1)
        return values, self.correlation_rows(direction)

    # --------------------------------------------------------------------------------------------- primitives
    def tasks(self, T_cand: np.ndarray, max_candidates: int | None = None,
              bytes_per_candidate: int = 0) -> list[ChunkTask]:
        """Chunk tasks for ``T_cand`` (M, 4, 4); chunks also respect ``bytes_per_candidate`` of the caller's buffers."""
        cap = self.config.memory_cap_bytes
        if bytes_per_candidate:
            room = max(1, cap // (2 * bytes_per_candidate))
            max_candidates = room if max_candidates is None else min(max_candidates, room)
        return plan_chunks(self.points, self.camera, T_cand, min_depth=self.config.min_depth, cull=self.config.cull,
                           max_candidates=max_candidates, chunk_elements=self.config.chunk_elements,
                           memory_cap_bytes=cap // 2, dtype=self.config.torch_dtype)

    def hits(self, T_cand: np.ndarray, max_candidates: int | None = None) -> Iterator[HitChunk]:
        """Landing pairs chunk by chunk (sequential)."""
        for task in self.tasks(T_cand, max_candidates):
            yield project_chunk(task, self.camera, self.config.min_depth, self.timings)

    def _rows(self, values: torch.Tensor, weights: torch.Tensor | None) -> torch.Tensor:
        """(N, k + 1 [+ 1]) rows scattered per point: values, 1 (the count), weight."""
        ones = torch.ones(len(values), 1, dtype=values.dtype)
        extra = [weights.reshape(-1, 1).to(values.dtype)] if weights is not None else []
        return torch.cat([values, ones] + extra, dim=1).contiguous()

    def _mean_sum(self, task: ChunkTask, rows: torch.Tensor, k: int, has_weights: bool, base: torch.Tensor | None,
                  timings: Timings, hit_values: Callable | None = None, weight_direction: torch.Tensor | None = None
                  ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor | None]:
        if self.native and (hit_values is None or isinstance(hit_values, CorrelationHook)):
            return self._native_mean_sum(task, rows, k, has_weights, base, hit_values, weight_direction, timings)
        hits = project_chunk(task, self.camera, self.config.min_depth, timings)
        t0 = time.perf_counter()
        s = scatter_sum(hits, rows, self.HW, hit_values)  # (Mc, HW, k + extra)
        count = s[..., k]
        if base is None:
            mean = s[..., :k] / count.unsqueeze(-1).clamp(min=1)
        else:  # base + mean in one pass
            mean = torch.addcmul(base, s[..., :k], torch.reciprocal(count.clamp(min=1)).unsqueeze(-1))
        wsum = s[..., k + 1] if has_weights else None
        if weight_direction is not None:
            mean.addcmul_(wsum.unsqueeze(-1), weight_direction)
        timings.scatter_s += time.perf_counter() - t0
        return hits.candidates, mean, count, wsum

    def _native_mean_sum(self, task: ChunkTask, rows: torch.Tensor, k: int, has_weights: bool,
                         base: torch.Tensor | None, hook: "CorrelationHook | None",
                         weight_direction: torch.Tensor | None, timings: Timings
                         ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor | None]:
        """``_mean_sum`` of one chunk through the fused kernel (the same hits, sums and means)."""
        t0 = time.perf_counter()
        cam = self.camera
        q, keep = chunk_points(task, cam, self.config.min_depth)  # (Nv, 3), (Nv,)
        corr = None if hook is None else (self.F3d_used, self.F2d_hw, hook.direction)
        mean, count, wsum, n_hits = native.project_scatter_mean(
            q, keep, task.t, cam, self.config.min_depth, rows, k, has_weights, base, correlation=corr,
            weight_direction=weight_direction)
        timings.points_considered += len(task.candidates) * int(q.shape[0])
        timings.hits += n_hits
        timings.project_s += time.perf_counter() - t0  # projection, scatter and mean are one loop here
        return torch.as_tensor(task.candidates), mean, count, wsum

    def map_mean_sum(self, T_cand: np.ndarray, values: torch.Tensor, weights: torch.Tensor | None,
                     fn: Callable, max_candidates: int | None = None, base: torch.Tensor | None = None,
                     workers: int = 1, hit_values: Callable | None = None,
                     weight_direction: torch.Tensor | None = None) -> list:
        """``fn(candidates (Mc,), mean (Mc, HW, k), count (Mc, HW), wsum (Mc, HW) or None, timings)`` for every
        chunk, on ``workers`` threads; returns the results in chunk order and adds the chunks' timings to
        ``self.timings`` (thread-seconds). ``mean`` is zero where no point lands (plus ``base`` (HW, k) if given,
        plus wsum x ``weight_direction`` (k,) if given: the factored first layer's a_w3 W~3d term).
        ``hit_values``: a ``scatter_sum`` hook for per-hit terms (the correlation channel)."""
        k = values.shape[1]

        def work(task: ChunkTask):
            tim = Timings()
            out = fn(*self._mean_sum(task, rows, k, weights is not None, base, tim, hit_values, weight_direction),
                     tim)
            return out, tim

        with torch_threads(1 if workers > 1 else torch.get_num_threads()):  # planning too: no idle team spinning
            rows = self._rows(values, weights)
            bpc = self.HW * rows.shape[1] * rows.element_size() * 2
            tasks = self.tasks(T_cand, max_candidates, bpc)
            results = run_chunks(tasks, work, workers)
        for _, tim in results:
            for name, value in dataclasses.asdict(tim).items():
                setattr(self.timings, name, getattr(self.timings, name) + value)
        return [r for r, _ in results]

    def scatter_mean_sum(self, T_cand: np.ndarray, values: torch.Tensor, weights: torch.Tensor | None = None,
                         max_candidates: int | None = None, base: torch.Tensor | None = None,
                         hit_values: Callable | None = None, weight_direction: torch.Tensor | None = None
                         ) -> Iterator[tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor | None]]:
        """Sequential form of ``map_mean_sum``: yield (candidates, mean, count, wsum) chunk by chunk."""
        k = values.shape[1]
        rows = self._rows(values, weights)
        bpc = self.HW * rows.shape[1] * rows.element_size() * 2
        for task in self.tasks(T_cand, max_candidates, bpc):
            yield self._mean_sum(task, rows, k, weights is not None, base, self.timings, hit_values, weight_direction)

    # ---------------------------------------------------------------------------------------------- the volume
    def assemble_units(self, mean: torch.Tensor, wsum: torch.Tensor) -> torch.Tensor:
        """Units (Mc, C, H, W) (channels-last memory) from a chunk's mean of ``unit_values()`` (Mc, HW, f [+ 1]:
        F~3d [and the mean dot product]) and W~3d (Mc, HW)."""
        cfg = self.config
        mc = len(mean)
        f = self.f
        out = torch.empty(mc, self.HW, self.n_channels, dtype=self.F2d.dtype)  # (Mc, HW, C)
        out[..., :f] = self.F2d_hw
        out[..., f:2 * f] = mean[..., :f]
        out[..., 2 * f] = self.y2d.reshape(self.HW) if cfg.use_w2d else 0.0
        out[..., 2 * f + 1] = wsum if cfg.use_w3d else 0.0
        if self.correlation:
            out[..., 2 * f + 2] = mean[..., f]
        return out.view(mc, self.H, self.W, self.n_channels).permute(0, 3, 1, 2)  # (Mc, C, H, W)

    def map_units(self, T_cand: np.ndarray, fn: Callable, max_candidates: int | None = None,
                  workers: int = 1) -> list:
        """``fn(candidates (Mc,), units (Mc, C, H, W), timings)`` per chunk on ``workers`` threads -> results."""
        values, hook = self.unit_values()
        return self.map_mean_sum(T_cand, values, self.y3d,
                                 lambda cand, mean, _count, wsum, tim: fn(cand, self.assemble_units(mean, wsum), tim),
                                 max_candidates, workers=workers, hit_values=hook)

    def units(self, T_cand: np.ndarray, max_candidates: int | None = None
              ) -> Iterator[tuple[torch.Tensor, torch.Tensor]]:
        """Materialised units chunk by chunk: (candidates (Mc,), units (Mc, C, H, W), channels-last memory)."""
        values, hook = self.unit_values()
        for cand, mean, _, wsum in self.scatter_mean_sum(T_cand, values, self.y3d, max_candidates, hit_values=hook):
            t0 = time.perf_counter()
            units = self.assemble_units(mean, wsum)
            self.timings.scatter_s += time.perf_counter() - t0
            yield cand, units

    def volume(self, T_cand: np.ndarray, max_candidates: int | None = None) -> torch.Tensor:
        """The whole cost volume (M, C, H, W), contiguous (for tests and training)."""
        T_cand = np.asarray(T_cand, dtype=np.float64)
        out = torch.empty(len(T_cand), self.n_channels, self.H, self.W, dtype=self.F2d.dtype)
        for cand, units in self.units(T_cand, max_candidates):
            out[cand] = units
        return out

    # ------------------------------------------------------------------------------------ factored first layer
    def factored_first_layer(self, weight: torch.Tensor, bias: torch.Tensor | None) -> "FactoredFirstLayer":
        """Precompute the candidate-independent parts of a 1x1 conv ``weight`` (c, 2f+2) [or (c, 2f+2, 1, 1)]."""
        return FactoredFirstLayer(self, weight, bias)


class FactoredFirstLayer:
    """z_i = A [unit_i] + b for every candidate i without materialising the units (see the module docstring)."""

    def __init__(self, volume: PoseCostVolume, weight: torch.Tensor, bias: torch.Tensor | None):
        v, cfg = volume, volume.config
        dt = v.F2d.dtype
        weight = weight.detach().to(dt)
        if weight.ndim == 4:
            if weight.shape[2:] != (1, 1):
                raise ValueError(f"the factored first layer must be a 1x1 conv, got kernel {tuple(weight.shape[2:])}")
            weight = weight[:, :, 0, 0]
        if weight.ndim != 2 or weight.shape[1] != v.n_channels:
            raise ValueError(f"first-layer weight must be (c, {v.n_channels}) to match the cost volume's channels, "
                             f"got {tuple(weight.shape)}")
        self.volume = v
        self.c = int(weight.shape[0])
        f = v.f
        A2, A3, a_w2, a_w3 = weight[:, :f], weight[:, f:2 * f], weight[:, 2 * f], weight[:, 2 * f + 1]
        shared = v.F2d_hw @ A2.T  # (HW, c)
        if cfg.use_w2d:
            shared = shared + v.y2d.reshape(v.HW, 1) * a_w2
        if bias is not None:
            shared = shared + bias.detach().to(dt)
        self.shared = shared.contiguous()  # (HW, c): the 2D half, once per frame
        self.a_w3 = a_w3.contiguous() if cfg.use_w3d else None
        self.point_values = (v.F3d_used @ A3.T).contiguous()  # (N, c): A3 F3d_j once per point
        self.hit_values = v.correlation_rows(weight[:, 2 * f + 2].contiguous()) if v.correlation else None

    def _finish(self, cand: torch.Tensor, z: torch.Tensor) -> torch.Tensor:
        v = self.volume
        return z.view(len(cand), v.H, v.W, self.c).permute(0, 3, 1, 2)  # (Mc, c, H, W), channels-last memory

    def map(self, T_cand: np.ndarray, fn: Callable, max_candidates: int | None = None, workers: int = 1) -> list:
        """``fn(candidates (Mc,), z (Mc, c, H, W), timings)`` per chunk on ``workers`` threads -> results."""
        v = self.volume
        weights = v.y3d if self.a_w3 is not None else None

        def per_chunk(cand, z, _count, _wsum, tim: Timings):  # z already holds a_w3 W~3d (weight_direction)
            return fn(cand, self._finish(cand, z), tim)

        return v.map_mean_sum(T_cand, self.point_values, weights, per_chunk, max_candidates, self.shared, workers,
                              self.hit_values, weight_direction=self.a_w3)

    def __call__(self, T_cand: np.ndarray, max_candidates: int | None = None
                 ) -> Iterator[tuple[torch.Tensor, torch.Tensor]]:
        """Yield (candidates (Mc,), z (Mc, c, H, W) channels-last memory), the first layer's output, sequentially."""
        v = self.volume
        weights = v.y3d if self.a_w3 is not None else None
        for cand, z, _, _ in v.scatter_mean_sum(T_cand, self.point_values, weights, max_candidates, self.shared,
                                                self.hit_values, weight_direction=self.a_w3):
            yield cand, self._finish(cand, z)


def reference_cost_volume(points: np.ndarray, camera: PinholeCamera, F2d: np.ndarray, F3d: np.ndarray,
                          y2d: np.ndarray, y3d: np.ndarray, T_cand: np.ndarray,
                          config: CostVolumeConfig = CostVolumeConfig(), correlation: bool = False) -> np.ndarray:
    """Slow, obviously-correct cost volume (python loops over candidates and points), float64: (M, 2f+2, H, W),
    or (M, 2f+3, H, W) with the correlation channel F2d . F~3d last.

    Only for tests on tiny inputs.
    """
    f, H, W = F2d.shape
    M = len(T_cand)
    out = np.zeros((M, 2 * f + 2 + int(correlation), H, W))
    for i in range(M):
        sums = np.zeros((H, W, f))
        count = np.zeros((H, W))
        wsum = np.zeros((H, W))
        for j in range(len(points)):
            p = T_cand[i] @ np.append(np.asarray(points[j], dtype=np.float64), 1.0)
            if not p[2] > config.min_depth:
                continue
            uv, _ = camera.project(p[None, :3])
            u, v = uv[0]
            if not (-0.5 <= u < W - 0.5 and -0.5 <= v < H - 0.5):
                continue
            ui, vi = int(math.floor(u + 0.5)), int(math.floor(v + 0.5))
            feat = np.asarray(F3d[j], dtype=np.float64)
            if config.zoif and y3d[j] < config.zoif_threshold:
                feat = np.zeros(f)
            sums[vi, ui] += feat
            count[vi, ui] += 1
            wsum[vi, ui] += y3d[j]
        for vi in range(H):
            for ui in range(W):
                out[i, :f, vi, ui] = F2d[:, vi, ui]
                if count[vi, ui] > 0:
                    out[i, f:2 * f, vi, ui] = sums[vi, ui] / count[vi, ui]
                out[i, 2 * f, vi, ui] = y2d[vi, ui] if config.use_w2d else 0.0
                out[i, 2 * f + 1, vi, ui] = wsum[vi, ui] if config.use_w3d else 0.0
                if correlation:
                    out[i, 2 * f + 2, vi, ui] = float(np.dot(out[i, :f, vi, ui], out[i, f:2 * f, vi, ui]))
    return out
