"""``calib-app bench``: how fast the retrieval engine is on this machine, against a same-run GEMM bound.

Measured on a synthetic KITTI-like frame (a 64-beam 360 deg scan of a ground plane and walls, 40960 points; a
512 x 160 camera, features at 1/4: 128 x 40), random features, and a similarity net F_s of 10 conv layers with
random weights (``BenchSimilarity``, unless another F_s is plugged in): timings do not depend on the weights.
The retrieval is the full paper schedule (9 iterations x 729 candidates). Feature extraction (the backbone) runs
once per frame and is not part of the retrieval time.

Reported: per-iteration latency split into projection (+ culling), scatter (+ the factored first layer) and scoring
(F_s after its first layer); candidates/s; the process's peak RSS; scaling with the number of points and of
candidates; a float32 GEMM (the faster of torch.matmul and the same product as a 1x1 convolution, ``gemm_gflops``)
giving the FLOP/s bound, and the scoring part's FLOP/s (conv FLOPs counted analytically) as a fraction of it.
"""

from __future__ import annotations

import json
import os
import platform
import resource
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import numpy as np
import torch
from torch import nn

from calib_app.calibrate import SHIPPED_CHECKPOINT
from calib_app.errors import InputError
from calib_app.geometry.camera import PinholeCamera
from calib_app.geometry.se3 import make_T, rot_y
from calib_app.io.atomic import atomic_write_text
from calib_app.mafree import native
from calib_app.mafree.cost_volume import CostVolumeConfig
from calib_app.mafree.model import load_model
from calib_app.mafree.scorers import CostVolumeScorer, FixedFeatures
from calib_app.retrieval.frames import Frame
from calib_app.retrieval.schedule import Level, Schedule, paper_schedule
from calib_app.retrieval.solver import retrieve

# KITTI-like: LiDAR x forward, y left, z up -> camera x right, y down, z forward; camera 0.27 m behind, 0.08 m below.
R_CAM_LIDAR = np.array([[0.0, -1.0, 0.0], [0.0, 0.0, -1.0], [1.0, 0.0, 0.0]])
T_CAM_LIDAR_BENCH = make_T(R_CAM_LIDAR, [0.0, -0.08, -0.27])


def shipped_similarity(in_channels: int) -> nn.Module:
    """F_s of the shipped checkpoint, for ``calib-app bench --model calib_app.bench:shipped_similarity``."""
    if not SHIPPED_CHECKPOINT.is_file():
        raise InputError(SHIPPED_CHECKPOINT, "no shipped checkpoint")
    model = load_model(SHIPPED_CHECKPOINT)
    similarity = model.similarity
    if in_channels != similarity.in_channels:
        hint = f"--f {model.feat_dim}" + (" --correlation" if similarity.correlation else "")
        raise InputError(SHIPPED_CHECKPOINT, f"its F_s takes {similarity.in_channels} channels; run the bench with "
                         f"{hint}")
    return similarity.eval()


def bench_camera(width: int = 512, height: int = 160) -> PinholeCamera:
    """The seed's input camera: KITTI P2 x 0.5, centre-cropped to 512 x 160 (fx = fy = 359.4)."""
    fx = 718.856 / 2
    return PinholeCamera(width, height, np.array([[fx, 0.0, width / 2 - 6.4], [0.0, fx, height / 2 - 1.4],
                                                  [0.0, 0.0, 1.0]]))


def synthetic_scan(n_points: int, seed: int = 0) -> np.ndarray:
    """A KITTI-like 360 deg scan (n_points, 3) float32, LiDAR frame: 64 beams (+2 deg .. -24.8 deg) hitting a
    ground plane 1.73 m below and walls 6..40 m away (height 0..6 m above ground), max range 80 m."""
    rng = np.random.default_rng(seed)
    n_az = max(64, int(np.ceil(2.0 * n_points / 64)))
    el = np.radians(np.linspace(2.0, -24.8, 64))[:, None]  # (64, 1)
    az = np.linspace(-np.pi, np.pi, n_az, endpoint=False)[None, :]  # (1, A)
    harmonics = rng.normal(size=(6, 2)) / np.arange(1, 7)[:, None]
    k = np.arange(1, 7)[:, None]
    wall = 18.0 + 8.0 * (harmonics[:, :1] * np.cos(k * az) + harmonics[:, 1:] * np.sin(k * az)).sum(0)  # (1, A)
    wall = np.clip(wall, 6.0, 40.0)
    h = 1.73
    with np.errstate(divide="ignore"):
        r_ground = np.where(el < 0, h / np.tan(-el), np.inf) / np.cos(el)  # slant range to the ground
    r_wall = wall / np.cos(el)
    z_wall = r_wall * np.sin(el)
    r_wall = np.where((z_wall > -h) & (z_wall < 6.0 - h), r_wall, np.inf)
    r = np.minimum(np.minimum(r_ground, r_wall), 80.0)  # (64, A)
    r = r + rng.normal(scale=0.02, size=r.shape)
    pts = np.stack([r * np.cos(el) * np.cos(az), r * np.cos(el) * np.sin(az), r * np.sin(el)], -1).reshape(-1, 3)
    pts = pts[np.linalg.norm(pts, axis=1) < 79.9]
    idx = rng.choice(len(pts), n_points, replace=len(pts) < n_points)
    return pts[idx].astype(np.float32)


class BenchSimilarity(nn.Module):
    """A light F_s of 10 conv layers (random weights unless trained): 1x1 (2f+2 -> c1), then 3x3 convs with three
    stride-2 steps (c1 -> 16 -> 16 -> 32 -> 32 -> 64 -> 64 -> 64), a 1x1 64 -> 64, a 1x1 64 -> 1, mean over pixels.

    Offers the factored hooks: ``first_layer_linear()`` and ``forward_after_first(z)``.
    """

    def __init__(self, in_channels: int, c1: int = 8, seed: int | None = 0, correlation: bool = False):
        super().__init__()
        if seed is not None:
            torch.manual_seed(seed)
        self.correlation = correlation  # the units then carry F2d . F~3d as a last channel (in_channels = 2f + 3)
        self.first = nn.Conv2d(in_channels, c1, 1)
        chans = [(c1, 16, 2), (16, 16, 1), (16, 32, 2), (32, 32, 1), (32, 64, 2), (64, 64, 1), (64, 64, 1)]
        layers: list[nn.Module] = []
        for cin, cout, stride in chans:
            layers += [nn.Conv2d(cin, cout, 3, stride, 1), nn.ReLU(inplace=True)]
        layers += [nn.Conv2d(64, 64, 1), nn.ReLU(inplace=True), nn.Conv2d(64, 1, 1)]
        self.body = nn.Sequential(*layers)

    def first_layer_linear(self) -> tuple[torch.Tensor, torch.Tensor]:
        return self.first.weight[:, :, 0, 0], self.first.bias

    def forward_after_first(self, z: torch.Tensor) -> torch.Tensor:
        """z: (M, c1, H, W) first-layer output (overwritten) -> (M,) scores."""
        return self.body(torch.relu_(z)).mean(dim=(1, 2, 3))  # z is a fresh buffer: ReLU in place

    def forward(self, units: torch.Tensor) -> torch.Tensor:
        """units: (M, 2f+2, H, W) -> (M,) scores."""
        return self.forward_after_first(self.first(units))


def conv_flops(module: Callable[[torch.Tensor], torch.Tensor], example: torch.Tensor, root: nn.Module) -> int:
    """FLOPs (2 x multiply-adds) of every Conv2d in ``root`` when ``module(example)`` runs, per example row."""
    total = [0]

    def hook(m: nn.Conv2d, inp, out):
        kh, kw = m.kernel_size
        total[0] += 2 * (m.in_channels // m.groups) * m.out_channels * kh * kw * out.shape[2] * out.shape[3]

    handles = [m.register_forward_hook(hook) for m in root.modules() if isinstance(m, nn.Conv2d)]
    try:
        with torch.inference_mode():
            module(example[:1])
    finally:
        for h in handles:
            h.remove()
    return int(total[0])


def gemm_gflops(n: int = 2048, repeats: int = 5) -> dict:
    """The float32 matrix-product bound: best-of-``repeats`` torch.matmul of two (n, n) matrices, and the same kind
    of product run as a 1x1 convolution (n/4 channels in and out over (n/32)^2 pixels). The two go through
    different libraries (MKL's sgemm, oneDNN's convolution), and on some CPUs one is far slower than the machine
    allows (measured: MKL's sgemm on an AMD Zen 5 at half oneDNN's rate), so the bound is the faster of the two."""
    a, b = torch.randn(n, n), torch.randn(n, n)
    c, hw = max(1, n // 4), max(1, n // 32)
    x, conv = torch.randn(1, c, hw, hw), nn.Conv2d(c, c, 1, bias=False)

    def best_of(fn) -> float:
        fn()
        best = float("inf")
        for _ in range(repeats):
            t0 = time.perf_counter()
            fn()
            best = min(best, time.perf_counter() - t0)
        return best

    matmul_s = best_of(lambda: a @ b)
    with torch.inference_mode():
        conv_s = best_of(lambda: conv(x))
    matmul, conv1x1 = 2.0 * n**3 / matmul_s / 1e9, 2.0 * c * c * hw * hw / conv_s / 1e9
    return {"n": n, "seconds": matmul_s, "matmul_gflops": matmul, "conv1x1_channels": c, "conv1x1_pixels": hw * hw,
            "conv1x1_seconds": conv_s, "conv1x1_gflops": conv1x1, "gflops": max(matmul, conv1x1)}


def _rss_mb() -> float:
    with open("/proc/self/statm") as fh:
        return int(fh.read().split()[1]) * os.sysconf("SC_PAGE_SIZE") / 2**20


def _peak_rss_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0  # Linux: kilobytes


def _frame_and_features(n_points: int, f: int, seed: int, camera: PinholeCamera) -> tuple[Frame, FixedFeatures]:
    rng = np.random.default_rng(seed)
    pts = synthetic_scan(n_points, seed)
    image = np.zeros((camera.height, camera.width, 3), np.uint8)
    fcam = camera.scaled(0.25)
    F2d = rng.normal(size=(f, fcam.height, fcam.width)).astype(np.float32)
    F2d /= np.linalg.norm(F2d, axis=0, keepdims=True)
    F3d = rng.normal(size=(n_points, f)).astype(np.float32)
    F3d /= np.linalg.norm(F3d, axis=1, keepdims=True)
    p_cam = pts @ T_CAM_LIDAR_BENCH[:3, :3].T + T_CAM_LIDAR_BENCH[:3, 3]
    y3d = camera.in_frustum(p_cam).astype(np.float32)  # a perfect frustum head
    y2d = rng.uniform(size=(fcam.height, fcam.width)).astype(np.float32)
    return Frame(points=pts, image=image, camera=camera), FixedFeatures(F2d, F3d, y2d, y3d)


def _paper_init(seed: int) -> np.ndarray:
    """The seed's protocol: the cloud turned about camera y over the full circle and shifted +-10 m in x, z."""
    rng = np.random.default_rng(seed)
    T_rand = make_T(rot_y(rng.uniform(-np.pi, np.pi)), [rng.uniform(-10, 10), 0.0, rng.uniform(-10, 10)])
    return np.linalg.inv(T_rand) @ T_CAM_LIDAR_BENCH


class SteeredScorer:
    """Runs ``inner`` on every candidate (so all costs are real) but ranks them by closeness to ``T_gt``, as a trained
    scorer would: the benchmark's trajectory, hence the share of points in view at every iteration, is then that of
    a converging run instead of a random walk of a random-weight F_s."""

    name = "steered"

    def __init__(self, inner: CostVolumeScorer, T_gt: np.ndarray):
        self.inner, self.T_gt = inner, np.asarray(T_gt, dtype=np.float64)
        self.last_timings: dict = {}

    def prepare(self, frame: Frame):
        return self.inner.prepare(frame)

    def score(self, prepared, T_cand: np.ndarray, level=None) -> np.ndarray:
        real = self.inner.score(prepared, T_cand, level)
        self.last_timings = self.inner.last_timings
        d_rot = np.linalg.norm((T_cand[:, :3, :3] - self.T_gt[:3, :3]).reshape(len(T_cand), -1), axis=1)
        d_trans = np.linalg.norm(T_cand[:, :3, 3] - self.T_gt[:3, 3], axis=1)
        return -(20.0 * d_rot + d_trans) + 1e-9 * np.tanh(real)


def _one_level(scorer: CostVolumeScorer, prepared, level: Level, T_center: np.ndarray) -> dict:
    sched = Schedule(name="bench", levels=(level,))
    c0, t0 = time.process_time(), time.perf_counter()
    tr = retrieve(scorer, None, T_center, sched, prepared=prepared)
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    it = tr.iterations[0]
    tim = scorer.last_timings
    m = len(it.scores)
    return {"candidates": m, "seconds": wall, "cpu_s": cpu, "project_s": tim["project_s"],
            "scatter_s": tim["scatter_s"], "score_s": tim["score_s"], "candidates_per_s": m / it.t_total_s,
            "points_kept_fraction": it.points_considered / max(1, m * len(prepared.volume.points))}


@dataclass(frozen=True)
class BenchConfig:
    """The benchmark's sizes: n_points, feature width f, image_size (W, H); similarity: F_s (None: BenchSimilarity,
    named model_name); threads / workers / max_candidates: torch threads and the scorer's parallelism and chunk;
    scaling_points / scaling_candidates: the scaling rows (empty: none); schedule (None: paper); gemm_n: the GEMM
    bound's size; compare_naive: also time the materialised path; repeats: retrieval runs (the fastest counts);
    correlation: the F2d . F~3d channel."""

    n_points: int = 40960
    f: int = 32
    image_size: tuple[int, int] = (512, 160)
    similarity: nn.Module | None = None
    model_name: str | None = None
    threads: int | None = None
    workers: int | None = None
    max_candidates: int = 32
    scaling_points: tuple[int, ...] = (10_000, 20_000, 40_960, 80_000, 160_000)
    scaling_candidates: tuple[int, ...] = (81, 729, 6561)
    schedule: Schedule | None = None
    gemm_n: int = 2048
    compare_naive: bool = True
    seed: int = 0
    repeats: int = 3
    correlation: bool = False


@dataclass
class _Bench:
    """The benchmark's shared state: config, F_s, the scorer and its prepared frame, features, schedule, camera."""

    cfg: BenchConfig
    sim: nn.Module
    model_name: str
    scorer: CostVolumeScorer
    frame: Frame
    feats: FixedFeatures
    schedule: Schedule
    camera: PinholeCamera
    prepared: object = None


def _setup(cfg: BenchConfig) -> tuple[_Bench, dict]:
    if cfg.threads:
        torch.set_num_threads(int(cfg.threads))
    camera = bench_camera(*cfg.image_size)
    schedule = cfg.schedule or paper_schedule()
    sim = cfg.similarity if cfg.similarity is not None else BenchSimilarity(2 * cfg.f + 2 + int(cfg.correlation),
                                                                            correlation=cfg.correlation)
    model_name = cfg.model_name or ("BenchSimilarity (random init, 10 conv layers, factored 1x1 first layer)"
                                    if cfg.similarity is None else type(cfg.similarity).__name__)
    frame, feats = _frame_and_features(cfg.n_points, cfg.f, cfg.seed, camera)
    scorer = CostVolumeScorer(feats, sim, CostVolumeConfig(), max_candidates=cfg.max_candidates, workers=cfg.workers)
    out: dict = {"machine": {"cpu": platform.processor() or platform.machine(), "cpus": os.cpu_count(),
                             "torch_threads": torch.get_num_threads(), "torch": torch.__version__,
                             "python": platform.python_version()},
                 "setup": {"points": cfg.n_points, "image": list(cfg.image_size), "f": cfg.f, "model": model_name,
                           "schedule": schedule.name, "iterations": schedule.n_iterations,
                           "candidates_per_iteration": [lv.n_candidates for lv in schedule.levels],
                           "factored": scorer.factored, "frame": "synthetic 64-beam scan, random features",
                           "correlation": bool(getattr(sim, "correlation", False)),
                           "fused_kernel": native.library() is not None}}
    return _Bench(cfg, sim, model_name, scorer, frame, feats, schedule, camera), out


def _model_flops(b: _Bench) -> dict:
    fcam = b.prepared.volume.camera
    example = torch.zeros(1, b.prepared.volume.n_channels, fcam.height, fcam.width)
    if b.scorer.factored:
        c1 = b.sim.first_layer_linear()[0].shape[0]
        flops_after = conv_flops(b.sim.forward_after_first, torch.zeros(1, c1, fcam.height, fcam.width), b.sim)
        flops_all = conv_flops(b.sim, example, b.sim)
    else:
        flops_after = flops_all = conv_flops(b.sim, example, b.sim)
    return {"name": b.model_name, "conv_flops_per_unit": flops_all, "scored_flops_per_unit": flops_after,
            "parameters": int(sum(p.numel() for p in b.sim.parameters()))}


def _retrieval(b: _Bench, out: dict, log: Callable[[str], None]) -> dict:
    """The paper-size retrieval, steered to the truth, timed over ``repeats`` runs (the fastest counts)."""
    T_gt, T_init = T_CAM_LIDAR_BENCH, _paper_init(b.cfg.seed)
    steered = SteeredScorer(b.scorer, T_gt)
    log("warm-up ...")
    t0 = time.perf_counter()
    retrieve(steered, None, T_init, b.schedule, prepared=b.prepared, n_iterations=1)
    out["setup"]["warmup_s"] = time.perf_counter() - t0
    rss0, load0 = _rss_mb(), os.getloadavg()[0]
    runs = []
    for r in range(max(1, b.cfg.repeats)):
        log(f"paper-size retrieval, run {r + 1}/{max(1, b.cfg.repeats)} ...")
        c0, t0 = time.process_time(), time.perf_counter()
        tr = retrieve(steered, None, T_init, b.schedule, prepared=b.prepared, T_gt=T_gt)
        runs.append((time.perf_counter() - t0, time.process_time() - c0, tr))
    peak = _peak_rss_mb()
    totals = [r[0] for r in runs]
    total, cpu, trace = min(runs, key=lambda r: r[0])  # the least disturbed run (the machine may be shared)
    iters = [{"iteration": it.index, "candidates": len(it.scores), "t_total_s": it.t_total_s,
              "t_project_scatter_s": it.t_project_scatter_s, "t_score_s": it.t_score_s,
              "points_kept_fraction": it.points_considered / max(1, len(it.scores) * b.cfg.n_points),
              "hits_per_candidate": it.hits / max(1, len(it.scores))} for it in trace.iterations]
    n_cand = sum(len(it.scores) for it in trace.iterations)
    score_s = sum(it.t_score_s for it in trace.iterations)
    ps_s = sum(it.t_project_scatter_s for it in trace.iterations)
    out["gemm_after"] = gemm_gflops(b.cfg.gemm_n)
    bound = max(out["gemm_before"]["gflops"], out["gemm_after"]["gflops"])
    scoring_gflops = out["model"]["scored_flops_per_unit"] * n_cand / max(score_s, 1e-12) / 1e9
    errors = trace.errors_vs()
    return {
        "trajectory": "steered to the ground truth (SteeredScorer); every candidate is scored by the real F_s",
        "workers": b.scorer.last_timings.get("workers"), "load_average_1min_before": load0,
        "runs": len(runs), "total_s_all_runs": totals, "total_s_median": float(np.median(totals)),
        "load_average_1min_after": os.getloadavg()[0],
        "total_s": total, "cpu_s": cpu, "project_scatter_s": ps_s, "score_s": score_s,
        "other_s": total - ps_s - score_s,
        "final_error": {"rte_m": float(errors["rte_m"][-1]), "rre_geodesic_deg": float(errors["rre_geodesic_deg"][-1])},
        "candidates": n_cand, "candidates_per_s": n_cand / total,
        "rss_before_mb": rss0, "peak_rss_mb": peak,
        "scoring_gflops": scoring_gflops, "gemm_gflops": bound, "scoring_fraction_of_gemm": scoring_gflops / bound,
        "iterations": iters,
        "targets": {"total_le_3s": total <= 3.0, "peak_le_2gb": peak <= 2048.0,
                    "scoring_ge_half_gemm": scoring_gflops / bound >= 0.5},
    }


def _naive_vs_factored(b: _Bench) -> dict:
    """The last level through the materialised path against the factored one."""
    naive = CostVolumeScorer(b.feats, b.sim, CostVolumeConfig(), factored=False, max_candidates=b.cfg.max_candidates,
                             workers=b.cfg.workers)
    prep_n = naive.prepare(b.frame)
    lv = b.schedule.levels[-1]
    r_f = _one_level(b.scorer, b.prepared, lv, T_CAM_LIDAR_BENCH)
    r_n = _one_level(naive, prep_n, lv, T_CAM_LIDAR_BENCH)
    return {"factored": r_f, "naive": r_n, "speedup": r_n["seconds"] / r_f["seconds"],
            "cpu_speedup": r_n["cpu_s"] / r_f["cpu_s"]}


def _scaling(b: _Bench, log: Callable[[str], None]) -> dict:
    """One level's cost against the number of points and of candidates."""
    scaling: dict = {"points": [], "candidates": []}
    mid = b.schedule.levels[len(b.schedule.levels) // 2]
    for n in b.cfg.scaling_points:
        log(f"scaling: {n} points ...")
        fr, ft = _frame_and_features(n, b.cfg.f, b.cfg.seed, b.camera)
        sc = CostVolumeScorer(ft, b.sim, CostVolumeConfig(), max_candidates=b.cfg.max_candidates,
                              workers=b.cfg.workers)
        pr = sc.prepare(fr)
        scaling["points"].append({"points": n, "first_level": _one_level(sc, pr, b.schedule.levels[0],
                                                                          _paper_init(b.cfg.seed)),
                                  "middle_level": _one_level(sc, pr, mid, T_CAM_LIDAR_BENCH)})
    for m in b.cfg.scaling_candidates:
        nt = int(round(np.sqrt(m / 9)))
        if 9 * nt * nt != m or nt % 2 == 0:
            raise ValueError(f"scaling candidates must be 9 x n^2 with n odd, got {m}")
        log(f"scaling: {m} candidates ...")
        lv = Level(rot_range_deg=mid.rot_range_deg, rot_counts=(1, 9, 1), trans_range_m=mid.trans_range_m,
                   trans_counts=(nt, 1, nt))
        scaling["candidates"].append(_one_level(b.scorer, b.prepared, lv, T_CAM_LIDAR_BENCH))
    return scaling


def run_bench(config: BenchConfig = BenchConfig(), log: Callable[[str], None] | None = None) -> dict:
    """Run the benchmark and return its results as a JSON-ready dict (see the module docstring)."""
    log = log or (lambda s: None)
    b, out = _setup(config)
    log("gemm ...")
    out["gemm_before"] = gemm_gflops(config.gemm_n)
    t0 = time.perf_counter()
    b.prepared = b.scorer.prepare(b.frame)
    out["setup"]["prepare_s"] = time.perf_counter() - t0
    out["model"] = _model_flops(b)
    out["retrieval"] = _retrieval(b, out, log)
    log(f"retrieval {out['retrieval']['total_s']:.2f} s")
    if config.compare_naive and b.scorer.factored:
        log("naive (materialised) path, one iteration ...")
        out["naive_vs_factored_last_level"] = _naive_vs_factored(b)
    out["scaling"] = _scaling(b, log)
    out["final_peak_rss_mb"] = _peak_rss_mb()
    return out


def gemm_pair(res: dict, key: str) -> str:
    """'a / b' GFLOP/s of one GEMM kind measured before and after the retrieval ('?' in older reports)."""
    return " / ".join(f"{res[k][key]:.0f}" if key in res.get(k, {}) else "?" for k in ("gemm_before", "gemm_after"))


def format_report(res: dict) -> str:
    """A short human-readable summary of ``run_bench``'s result."""
    r, s = res["retrieval"], res["setup"]
    lines = [f"calib-app bench: {s['points']} points, image {s['image'][0]}x{s['image'][1]}, f={s['f']}, "
             f"model: {s['model']}, torch threads {res['machine']['torch_threads']}, "
             f"projection: {'fused C kernel' if s.get('fused_kernel') else 'torch path'}",
             f"GEMM float32: {r['gemm_gflops']:.0f} GFLOP/s (the faster of matmul {gemm_pair(res, 'matmul_gflops')} "
             f"and a 1x1 convolution {gemm_pair(res, 'conv1x1_gflops')}, before / after the retrieval)",
             f"retrieval ({s['schedule']}, {s['iterations']} it, {r['candidates']} candidates): {r['total_s']:.2f} s "
             f"(projection+scatter {r['project_scatter_s']:.2f} s, scoring {r['score_s']:.2f} s), "
             f"{r['candidates_per_s']:.0f} candidates/s, CPU {r['cpu_s']:.2f} s, peak RSS {r['peak_rss_mb']:.0f} MB, "
             f"{r['workers']} workers; best of {r['runs']} runs (median {r['total_s_median']:.2f} s), "
             f"load average {r['load_average_1min_before']:.1f} before, {r['load_average_1min_after']:.1f} after",
             f"scoring: {r['scoring_gflops']:.0f} GFLOP/s = {100 * r['scoring_fraction_of_gemm']:.0f}% of GEMM",
             "iteration  total_s  proj+scatter_s  score_s  points_kept"]
    for it in r["iterations"]:
        lines.append(f"{it['iteration']:9d}  {it['t_total_s']:7.3f}  {it['t_project_scatter_s']:14.3f}  "
                     f"{it['t_score_s']:7.3f}  {it['points_kept_fraction']:11.3f}")
    if "naive_vs_factored_last_level" in res:
        nv = res["naive_vs_factored_last_level"]
        lines.append(f"last level, naive materialised units: {nv['naive']['seconds']:.3f} s "
                     f"(CPU {nv['naive']['cpu_s']:.3f} s) vs factored {nv['factored']['seconds']:.3f} s "
                     f"(CPU {nv['factored']['cpu_s']:.3f} s): x{nv['speedup']:.1f} wall, x{nv['cpu_speedup']:.1f} CPU")
    for row in res["scaling"]["points"]:
        lines.append(f"points {row['points']:7d}: first level {row['first_level']['seconds']:.3f} s, "
                     f"middle level {row['middle_level']['seconds']:.3f} s")
    for row in res["scaling"]["candidates"]:
        lines.append(f"candidates {row['candidates']:5d}: {row['seconds']:.3f} s "
                     f"({row['candidates_per_s']:.0f} candidates/s)")
    t = r["targets"]
    lines.append(f"targets: total <= 3 s: {t['total_le_3s']}, peak <= 2 GB: {t['peak_le_2gb']}, "
                 f"scoring >= 50% GEMM: {t['scoring_ge_half_gemm']}")
    return "\n".join(lines)


def write_json(res: dict, path: str | Path) -> Path:
    return atomic_write_text(path, json.dumps(res, indent=1) + "\n")
