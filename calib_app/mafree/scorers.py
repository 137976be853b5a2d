"""The MaFreeI2P scorers: ``learned`` (the cost volume scored by the similarity network F_s) and ``distance`` (the
seed's "intuitive" feature distance), both over backbone features; registered with the engine's registry.

    ``distance``  minus the sum over the H x W feature grid of ||F2d - F~3d|| (F~3d zero where no point lands, so an
                  empty pixel costs ||F2d||), or with reduction="covered" minus the mean over covered pixels only.
    ``learned``   ``CostVolumeScorer``: a backbone gives F2d, F3d, y2d, y3d; a similarity net F_s maps cost-volume
                  units (M, 2f+2, H, W) to (M,) scores. If F_s has ``first_layer_linear()`` and
                  ``forward_after_first(z)``, the factored path is used (see cost_volume.py).

Backbone interface:
    features(image (1, 3, H, W) float in [0, 1], points (N, 3) float32 LiDAR frame) -> dict with
        F2d (f, H/4, W/4), F3d (N, f), and optionally y2d (H/4, W/4), y3d (N,) (probabilities; default ones)
F_s interface: nn.Module, forward(units (M, 2f+2, H/4, W/4)) -> (M,); optional factored hooks
    first_layer_linear() -> (weight (c, 2f+2), bias (c,) or None)      its first layer, a 1x1 conv
    forward_after_first(z (M, c, H/4, W/4)) -> (M,)                     the rest, applied to that layer's output
    correlation = True (attribute)      the units carry a last channel F2d . F~3d (2f+3 channels)
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Any, Callable

import numpy as np
import torch

from calib_app.mafree.cost_volume import CostVolumeConfig, PoseCostVolume, Timings
from calib_app.retrieval.frames import Frame
from calib_app.retrieval.scorers import SearchLevel, check_candidates, register_scorer

Backbone = Callable[[torch.Tensor, torch.Tensor], dict]


@dataclass
class FeaturePrepared:
    """What feature-based scorers keep per frame."""

    volume: PoseCostVolume
    extras: dict[str, Any] = field(default_factory=dict)


def run_backbone(backbone: Backbone, frame: Frame) -> dict[str, torch.Tensor]:
    """Call ``backbone`` on ``frame`` under inference mode and check its outputs' shapes."""
    with torch.inference_mode():
        out = backbone(frame.image_tensor(), torch.from_numpy(frame.points))
    if not isinstance(out, dict) or "F2d" not in out or "F3d" not in out:
        raise ValueError("the backbone must return a dict with F2d (f, h, w) and F3d (N, f)")
    F2d, F3d = out["F2d"], out["F3d"]
    if F2d.ndim == 4 and F2d.shape[0] == 1:
        F2d = F2d[0]
    if F3d.ndim == 3 and F3d.shape[0] == 1:
        F3d = F3d[0]
    res = {"F2d": F2d, "F3d": F3d}
    for k in ("y2d", "y3d"):
        if out.get(k) is not None:
            res[k] = out[k].reshape(F2d.shape[1:] if k == "y2d" else (-1,))
    return res


def feature_volume(frame: Frame, feats: dict[str, torch.Tensor], config: CostVolumeConfig,
                   correlation: bool = False) -> PoseCostVolume:
    """A PoseCostVolume at the resolution of F2d (the frame's camera resized to it, K kept consistent)."""
    _, h, w = feats["F2d"].shape
    camera = frame.camera.resized(int(w), int(h))
    return PoseCostVolume(frame.points, camera, feats["F2d"], feats["F3d"], feats.get("y2d"), feats.get("y3d"),
                          config, correlation)


class FixedFeatures:
    """A 'backbone' that returns given features (for tests, benchmarks, or features computed elsewhere)."""

    def __init__(self, F2d, F3d, y2d=None, y3d=None):
        self.out = {"F2d": torch.as_tensor(F2d, dtype=torch.float32), "F3d": torch.as_tensor(F3d, dtype=torch.float32)}
        if y2d is not None:
            self.out["y2d"] = torch.as_tensor(y2d, dtype=torch.float32)
        if y3d is not None:
            self.out["y3d"] = torch.as_tensor(y3d, dtype=torch.float32)

    def __call__(self, image: torch.Tensor, points: torch.Tensor) -> dict:
        if points.shape[0] != self.out["F3d"].shape[0]:
            raise ValueError(f"FixedFeatures has {self.out['F3d'].shape[0]} point features, the frame "
                             f"{points.shape[0]} points")
        return self.out


def _workers(workers: int | None) -> int:
    return max(1, int(workers)) if workers else max(1, torch.get_num_threads())


class DistanceScorer:
    """The seed's intuitive score: -sum over pixels of ||F2d - F~3d|| (reduction "all"), or -mean over covered pixels
    (reduction "covered"). ZOIF follows ``config.zoif``; weights are not used."""

    name = "distance"

    def __init__(self, backbone: Backbone, config: CostVolumeConfig = CostVolumeConfig(), reduction: str = "all",
                 max_candidates: int | None = 32, workers: int | None = None):
        if reduction not in ("all", "covered"):
            raise ValueError(f"reduction must be 'all' or 'covered', got {reduction!r}")
        self.backbone, self.config, self.reduction = backbone, config, reduction
        self.max_candidates, self.workers = max_candidates, workers
        self.last_timings: dict[str, float] = {}

    def prepare(self, frame: Frame) -> FeaturePrepared:
        feats = run_backbone(self.backbone, frame)
        return FeaturePrepared(feature_volume(frame, feats, self.config))

    def score(self, prepared: FeaturePrepared, T_cand: np.ndarray, level: SearchLevel | None = None) -> np.ndarray:
        T_cand = check_candidates(T_cand)
        vol = prepared.volume
        vol.timings = Timings()
        F2d_hw = vol.F2d.permute(1, 2, 0).reshape(vol.HW, vol.f)  # (HW, f)
        covered_only = self.reduction == "covered"

        def fn(cand, mean, count, _wsum, tim: Timings):
            t0 = time.perf_counter()
            dist = torch.linalg.vector_norm(mean - F2d_hw, dim=-1)  # (Mc, HW)
            if covered_only:
                covered = (count > 0).to(dist.dtype)  # (Mc, HW)
                s = -(dist * covered).sum(1) / covered.sum(1).clamp(min=1)
            else:
                s = -dist.sum(dim=1)
            tim.score_s += time.perf_counter() - t0
            return cand, s

        out = np.empty(len(T_cand))
        workers = _workers(self.workers)
        t0 = time.perf_counter()
        with torch.inference_mode():
            for cand, s in vol.map_mean_sum(T_cand, vol.F3d_used, None, fn, self.max_candidates, workers=workers):
                out[cand.numpy()] = s.double().numpy()
        self.last_timings = vol.timings.wall_split(time.perf_counter() - t0, workers)
        return out


class CostVolumeScorer:
    """The learned scorer: S_i = F_s(unit_i) (MaFreeI2P Eq. 7), chunked; factored first layer when F_s offers it.

    workers: threads that each run whole chunks (projection, scatter, F_s) with single-threaded torch ops
    (default: torch.get_num_threads()); max_candidates: candidates per chunk.
    """

    name = "learned"

    def __init__(self, backbone: Backbone, similarity: torch.nn.Module,
                 config: CostVolumeConfig = CostVolumeConfig(), factored: bool | None = None,
                 max_candidates: int | None = 32, channels_last: bool = True, workers: int | None = None):
        self.backbone, self.similarity, self.config = backbone, similarity, config
        has_hooks = hasattr(similarity, "first_layer_linear") and hasattr(similarity, "forward_after_first")
        if factored and not has_hooks:
            raise ValueError("factored=True needs first_layer_linear() and forward_after_first() on the similarity net")
        self.factored = has_hooks if factored is None else bool(factored)
        self.max_candidates, self.channels_last, self.workers = max_candidates, channels_last, workers
        self.similarity.eval()
        if channels_last:
            self.similarity.to(memory_format=torch.channels_last)
        self.last_timings: dict[str, float] = {}

    def prepare(self, frame: Frame) -> FeaturePrepared:
        feats = run_backbone(self.backbone, frame)
        # the unit layout follows F_s: the correlation channel only for a net built with it
        vol = feature_volume(frame, feats, self.config, bool(getattr(self.similarity, "correlation", False)))
        prep = FeaturePrepared(vol)
        if self.factored:
            with torch.inference_mode():
                weight, bias = self.similarity.first_layer_linear()
                prep.extras["first"] = vol.factored_first_layer(weight, bias)
        return prep

    def score(self, prepared: FeaturePrepared, T_cand: np.ndarray, level: SearchLevel | None = None) -> np.ndarray:
        T_cand = check_candidates(T_cand)
        vol = prepared.volume
        vol.timings = Timings()
        dtype = next(self.similarity.parameters()).dtype
        sim = self.similarity

        def fn(cand, x, tim: Timings):
            t0 = time.perf_counter()
            x = x.to(dtype) if self.channels_last else x.to(dtype).contiguous()
            s = sim.forward_after_first(x) if self.factored else sim(x)
            tim.score_s += time.perf_counter() - t0
            return cand, s.reshape(len(cand))

        workers = _workers(self.workers)
        out = np.empty(len(T_cand))
        t0 = time.perf_counter()
        with torch.inference_mode():
            if self.factored:
                results = prepared.extras["first"].map(T_cand, fn, self.max_candidates, workers)
            else:
                results = vol.map_units(T_cand, fn, self.max_candidates, workers)
            for cand, s in results:
                out[cand.numpy()] = s.double().numpy()
        self.last_timings = vol.timings.wall_split(time.perf_counter() - t0, workers)
        return out


register_scorer("distance", DistanceScorer)
register_scorer("learned", CostVolumeScorer)
