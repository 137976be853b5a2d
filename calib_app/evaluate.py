"""The eval job: run the calibrate pipeline over a protocol's pairs and report the seed's metrics.

For each pair of a ``paper`` or ``calib`` PairDataset (calib_app.data.protocol) the search starts where the protocol
puts it (the identity in the cloud frame, i.e. T_cam_lidar_init = T_cloud_lidar) and runs
``calib_app.calibrate.calibrate_frame``: the ``paper`` protocol plans as a run without an initial guess (global
retrieval, paper schedule), ``calib`` as one with it (fine schedule). Inputs per scorer as in calibrate: the
learned/distance scorers get the protocol's own item (voxelised, sampled, resized and cropped, exactly what the
network is evaluated on), the edge scorer the pair's whole scan and full image (its edge detector needs the scan
order and the full resolution) with the same initial guess and truth.

Errors are computed in the protocol's frame (T_cam_cloud, as CorrI2P/CFI2P do): RTE (m), RRE as the sum of absolute
Euler angles (deg) and as the geodesic angle (deg); RR = share with RTE < 5 m and RRE < 10 deg; mean +- std over
the successful pairs; medians (and maxima) over all pairs, which is what calibration users look at. "after
iteration k" rows use the pose each trace chose at iteration k (stages chained), the seed's Table 3.
``ablation`` reruns the learned stage with the cost-volume switches of the seed's ablation, cumulative:
baseline (no ZOIF, no W2d, no W3d), +ZOIF, +W2d, +W3d (= the full model), on the same network features.
"""

from __future__ import annotations

import dataclasses
import hashlib
import io
import json
import math
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from tqdm import tqdm

from calib_app import calibrate as cal  # module-level access, so that tests can wrap its functions
from calib_app.data.protocol import PROTOCOL_SIZES, PROTOCOLS, PairDataset, protocol_config
from calib_app.data.rigs import is_rig_data
from calib_app.edges.repeatability import RepeatabilityConfig
from calib_app.errors import InputError
from calib_app.geometry.camera import PinholeCamera
from calib_app.geometry.metrics import per_axis_errors, registration_summary, rre_euler_sum_deg, rre_geodesic_deg, rte_m
from calib_app.geometry.se3 import apply, invert
from calib_app.io.atomic import atomic_write_bytes, atomic_write_text
from calib_app.io.csv_text import rows_to_csv
from calib_app.mafree.cost_volume import CostVolumeConfig
from calib_app.mafree.scorers import run_backbone
from calib_app.retrieval.frames import Frame
from calib_app.retrieval.schedule import load_schedule

TABLE3_ITERATIONS = (1, 3, 5, 7, 9)
ABLATION = (("baseline", dict(zoif=False, use_w2d=False, use_w3d=False)),
            ("+ZOIF", dict(zoif=True, use_w2d=False, use_w3d=False)),
            ("+W2d", dict(zoif=True, use_w2d=True, use_w3d=False)),
            ("+W3d", dict(zoif=True, use_w2d=True, use_w3d=True)))
CSV_FIELDS = ("variant", "method", "index", "sequence", "frame", "camera", "success", "rte_m", "rre_deg",
              "rre_geodesic_deg", "roll_deg", "pitch_deg", "yaw_deg", "x_m", "y_m", "z_m", "init_rte_m",
              "init_rre_geodesic_deg", "score", "start_score", "reverted", "heading", "failed", "iterations",
              "seconds")  # heading: auto after a global stage, which path was kept (found / turned round)


@dataclass
class EvalReport:
    """What ``evaluate`` returns: the run's settings, one summary per variant, and per-pair rows (CSV_FIELDS)."""

    settings: dict[str, Any]
    summaries: dict[str, dict[str, Any]]
    rows: list[dict[str, Any]] = field(default_factory=list)

    def to_json(self) -> dict:
        return {"settings": self.settings, "summaries": self.summaries}


# -------------------------------------------------------------------------------------------------------- metrics
def summarize(T_pred: np.ndarray, T_gt: np.ndarray) -> dict[str, float]:
    """registration_summary (RR, mean/std over successes) plus medians and maxima over all pairs, for (B, 4, 4)."""
    out = registration_summary(T_pred, T_gt)
    rte = rte_m(T_pred, T_gt)
    geo = rre_geodesic_deg(T_pred, T_gt)
    nan = float("nan")
    out.update(rte_cm_median=float(np.median(rte)) * 100 if rte.size else nan,
               rte_cm_max=float(rte.max()) * 100 if rte.size else nan,
               rre_geodesic_deg_median=float(np.median(geo)) if geo.size else nan,
               rre_geodesic_deg_max=float(geo.max()) if geo.size else nan)
    return out


def iteration_rows(T_after: np.ndarray, T_gt: np.ndarray, stage_ends: list[int]) -> list[dict]:
    """Summaries after iterations 1, 3, 5, 7, 9 and at each stage's end. T_after: (B, K, 4, 4)."""
    K = T_after.shape[1]
    ks = sorted({k for k in TABLE3_ITERATIONS if k <= K} | {k for k in stage_ends if 1 <= k <= K})
    return [{"iteration": k, **summarize(T_after[:, k - 1], T_gt)} for k in ks]


# ------------------------------------------------------------------------------------------------------- the job
def check_data(data: str | Path) -> Path:
    """``data`` when it is a KITTI Odometry-layout folder or rig folders (calib_app.io.rig), else InputError."""
    data = Path(data)
    if not data.exists():
        raise InputError(data, "no such folder")
    if not data.is_dir():
        raise InputError(data, "not a folder (expected a dataset in the KITTI Odometry layout or rig folders)")
    if is_rig_data(data):
        return data
    seq = data / "sequences"
    if not seq.is_dir() or not any(p.is_dir() and p.name.isdigit() for p in seq.iterdir()):
        raise InputError(data, "no sequences found (expected sequences/NN/{velodyne,image_2,calib.txt}, or rig "
                               "folders RIG/FRAME/CAMERA/{image.*,camera_info.yaml,T_cam_lidar.txt})")
    return data


def group_summaries(rows: list[dict], T_pred: np.ndarray, T_gt: np.ndarray) -> dict[str, dict]:
    """``summarize`` per sequence (a rig's name) and per sequence/camera, for one variant's rows in pair order;
    {} when all pairs share one sequence and camera. Keys: "RIG" and "RIG/CAMERA", sorted."""
    keys = [(str(r["sequence"]), str(r["camera"])) for r in rows]
    if len(set(keys)) < 2:
        return {}
    groups: dict[str, list[int]] = {}
    for i, (seq, cam) in enumerate(keys):
        groups.setdefault(seq, []).append(i)
        groups.setdefault(f"{seq}/{cam}", []).append(i)
    return {k: summarize(T_pred[idx], T_gt[idx]) for k, idx in sorted(groups.items())}


def _item_frame(item: dict):
    """The protocol's item as an engine Frame with its points back in the LiDAR frame."""
    T_cloud_lidar = item["T_cloud_lidar"].numpy()
    img = (item["image"].permute(1, 2, 0).numpy() * 255.0).round().astype(np.uint8)  # (h, w, 3)
    cam = PinholeCamera(img.shape[1], img.shape[0], item["K"].numpy())
    pts = apply(invert(T_cloud_lidar), item["points"].numpy().astype(np.float64)).astype(np.float32)  # (N, 3)
    return Frame(points=pts, image=img, camera=cam, intensity=item["intensity"].numpy())


def _raw_frame(dataset, i: int):
    points, intensity, image, K, _ = dataset.index.load(i)
    return Frame(points=points, image=image, camera=PinholeCamera(image.shape[1], image.shape[0], K),
                 intensity=intensity)


@dataclass(frozen=True)
class EvalConfig:
    """What ``evaluate`` runs (the ``calib-app eval`` options on a KITTI Odometry-layout dataset).

    method / checkpoint / schedule / search: as in calibrate; protocol: paper or calib; split: train, test or all;
    limit: at most this many pairs; iterations: only the first K iterations of every stage; ablation: also the
    cost-volume rows baseline, +ZOIF, +W2d, +W3d; size: the protocol size (paper/small; default the checkpoint's
    training size, else paper); rotation_deg / translation_m: the calib protocol's per-axis perturbation bounds
    (default +-10 deg, +-0.5 m); seed: the protocol's test transforms; hypotheses: paths of the global stage (paper
    protocol; default ``calibrate.GLOBAL_HYPOTHESES``, 1 = the seed's single path); restarts: after an edge stage,
    restart the edge plan this many times near the result and keep the best-rated end (``calibrate.apply_restarts``,
    as ``calibrate --restarts``; 0 = the plan alone, the default here); tail_restarts: reruns of the global stage's
    last levels averaged into its result (paper protocol; default ``calibrate.GLOBAL_TAIL_RESTARTS``; 0 = off), of
    the levels from index tail_from_level on (None: TailConfig's default), spread over tail_views image phase views
    (default ``calibrate.GLOBAL_TAIL_VIEWS``).
    """

    method: str = "auto"
    checkpoint: str | Path | None = None
    protocol: str = "paper"
    split: str = "test"
    limit: int | None = None
    iterations: int | None = None
    ablation: bool = False
    size: str | None = None
    schedule: str | None = None
    rotation_deg: float | None = None
    translation_m: float | None = None
    seed: int = 0
    search: str | None = None
    hypotheses: int | None = None
    restarts: int = 0
    tail_restarts: int | None = None
    tail_from_level: int | None = None
    tail_views: int | None = None

    def check(self) -> None:
        """InputError for an unknown method, protocol, split or size, and for bounds out of range."""
        if self.method not in cal.METHODS:
            raise InputError(None, f"unknown --method {self.method!r}; expected one of {', '.join(cal.METHODS)}")
        if self.protocol not in PROTOCOLS:
            raise InputError(None, f"unknown --protocol {self.protocol!r}; expected one of {', '.join(PROTOCOLS)}")
        if self.split not in ("train", "test", "all"):
            raise InputError(None, f"unknown --split {self.split!r}; expected train, test or all")
        if self.size is not None and self.size not in PROTOCOL_SIZES:
            raise InputError(None, f"unknown --size {self.size!r}; expected one of {', '.join(PROTOCOL_SIZES)}")
        if self.limit is not None and self.limit < 1:
            raise InputError(None, f"--limit must be >= 1, got {self.limit}")
        if self.iterations is not None and self.iterations < 1:
            raise InputError(None, f"--iterations must be >= 1, got {self.iterations}")
        for name, v in (("rotation", self.rotation_deg), ("translation", self.translation_m)):
            if v is not None and not (math.isfinite(v) and v > 0):
                raise InputError(None, f"the calib protocol's {name} bound must be > 0, got {v}")


@dataclass(frozen=True, eq=False)
class EvalPlan:
    """An EvalConfig resolved against its data: the stages, the model, the protocol's dataset and the run's knobs."""

    root: Path
    has_init: bool
    hypotheses: int
    tail_restarts: int
    tail_views: int
    tail_used: int  # the tail reruns that run (the calib protocol has no global stage)
    tail_level: int | None
    views_used: int | None
    search: str
    schedule: Any
    checkpoint: Path | None
    model: Any
    stages: list
    repeat: RepeatabilityConfig
    protocol: Any  # ProtocolConfig
    dataset: Any  # PairDataset
    variants: tuple

    @property
    def uses_features(self) -> bool:
        return any(s.scorer in cal.FEATURE_SCORERS for s in self.stages)

    @property
    def uses_raw(self) -> bool:
        return any(s.scorer not in cal.FEATURE_SCORERS for s in self.stages)


def _tail_settings(config: EvalConfig) -> tuple[int, int, int, Any]:
    """(hypotheses, tail_restarts, tail_views, TailConfig or None), checked."""
    hypotheses = cal.check_hypotheses(cal.GLOBAL_HYPOTHESES if config.hypotheses is None else config.hypotheses)
    tail_restarts = cal.GLOBAL_TAIL_RESTARTS if config.tail_restarts is None else int(config.tail_restarts)
    tail_views = cal.GLOBAL_TAIL_VIEWS if config.tail_views is None else int(config.tail_views)
    return hypotheses, tail_restarts, tail_views, cal.check_tail_restarts(tail_restarts, config.tail_from_level,
                                                                          tail_views)


def _protocol_config(config: EvalConfig, model: Any):
    """The protocol's config: the checkpoint's training view (unless --size) with the run's changes."""
    changes: dict[str, Any] = {"seed": config.seed}
    if config.rotation_deg is not None:
        changes["calib_rotation_deg"] = float(config.rotation_deg)
    if config.translation_m is not None:
        changes["calib_translation_m"] = float(config.translation_m)
    if config.size is None and model is not None:
        return model.data.replace(protocol=config.protocol, **changes)
    return protocol_config(config.protocol, config.size or "paper", **changes)


def plan_eval(data: str | Path, config: EvalConfig) -> EvalPlan:
    """Check everything (InputError before any pair runs) and load the model and the dataset."""
    hypotheses, tail_restarts, tail_views, tail_cfg = _tail_settings(config)
    try:
        repeat = RepeatabilityConfig(restarts=config.restarts)
    except ValueError as e:
        raise InputError(None, f"--restarts: {e}") from None
    root = check_data(data)
    config.check()
    has_init = config.protocol == "calib"
    tail_used = 0 if has_init else tail_restarts
    tail_level = tail_cfg.from_level if tail_cfg is not None and tail_used else None
    search = cal.check_search(config.search, has_init, config.method)
    sched = None if config.schedule is None else load_schedule(config.schedule)
    ckpt = cal.resolve_checkpoint(config.method, config.checkpoint, has_init)
    if config.ablation and ckpt is None:
        raise InputError(None, "--ablation switches the learned scorer's cost volume: it needs a checkpoint")
    model = None if ckpt is None else cal.load_learned_model(ckpt)
    stages = cal.plan_stages(config.method, has_init, model is not None, sched)
    if config.ablation and stages[0].scorer != "learned":
        raise InputError(None, f"--ablation needs the learned scorer as the first stage; --method {config.method} "
                               f"runs {'+'.join(s.scorer for s in stages)}")
    # phase views wrap a global feature scorer that computes its own features (not the ablation's shared ones)
    views_used = ((tail_cfg.views if stages[0].scorer in cal.FEATURE_SCORERS and not config.ablation else 1)
                  if tail_level else None)
    cfg = _protocol_config(config, model)
    dataset = PairDataset(root, cfg, config.split, config.limit)  # InputError when the split has no pairs
    return EvalPlan(root, has_init, hypotheses, tail_restarts, tail_views, tail_used, tail_level, views_used, search,
                    sched, ckpt, model, stages, repeat, cfg, dataset,
                    ABLATION if config.ablation else (("result", {}),))


def run_fingerprint(config: EvalConfig, plan: EvalPlan) -> dict[str, Any]:
    """The settings a saved state must match to be resumed."""
    return dict(data=str(plan.root), method=config.method, protocol=config.protocol, split=config.split,
                size=config.size, search=plan.search, hypotheses=plan.hypotheses, iterations=config.iterations,
                ablation=config.ablation, seed=config.seed, restarts=config.restarts, tail_restarts=plan.tail_used,
                **({"tail_from_level": plan.tail_level} if plan.tail_level else {}),
                **({"tail_views": plan.views_used} if plan.views_used and plan.views_used > 1 else {}),
                checkpoint=None if plan.checkpoint is None else file_digest(plan.checkpoint),
                schedule=None if plan.schedule is None else plan.schedule.to_dict(),
                protocol_config=plan.protocol.to_dict())


@dataclass
class EvalProgress:
    """What the pairs so far gave: the CSV rows, per variant the predictions ``pred`` (4, 4) and per-iteration poses
    ``after`` (K, 4, 4) in the cloud frame, the truths and starts, and the stages' last iterations."""

    rows: list[dict] = field(default_factory=list)
    per_variant: dict[str, dict[str, list]] = field(default_factory=dict)
    gts: list[np.ndarray] = field(default_factory=list)
    inits: list[np.ndarray] = field(default_factory=list)
    stage_ends: list[int] = field(default_factory=list)


def _calibrate_variant(plan: EvalPlan, config: EvalConfig, pair: dict, switches: dict) -> tuple:
    """One variant on one pair -> (T_pred (4, 4), after (K, 4, 4), info, failed), poses in the cloud frame."""
    to_cloud = invert(pair["T_cloud_lidar"])
    calib = cal.CalibrateConfig(method=config.method, schedule=plan.schedule, n_iterations=config.iterations,
                                seed=config.seed, global_search=not plan.has_init, search=plan.search,
                                hypotheses=plan.hypotheses,
                                tail=cal.TailSettings(plan.tail_restarts, config.tail_from_level, plan.tail_views),
                                cost_volume=CostVolumeConfig(**switches) if switches else None)
    try:
        res = cal.calibrate_frame(pair["raw"] if pair["raw"] is not None else pair["net"], pair["T_cloud_lidar"],
                                  calib, plan.model, T_gt=pair["T_gt_lidar"], net_frame=pair["net"],
                                  features=pair["features"])
        cal.apply_restarts(res, plan.repeat)
    except cal.CalibrationFailed:
        K = sum(s.schedule.n_iterations if config.iterations is None
                else min(config.iterations, s.schedule.n_iterations) for s in plan.stages)
        info = dict(method="", score=float("nan"), start_score=float("nan"), reverted=False, iterations=K, heading="")
        return np.eye(4), np.repeat(np.eye(4)[None], K, axis=0), info, [], True
    info = dict(method=res.method, score=res.score, start_score=res.start_score, reverted=res.reverted,
                iterations=res.iterations, heading=res.heading_choice["kept"] if res.heading_choice else "")
    ends = [s["iterations"][1] for s in res.stage_summary()]
    return res.T_cam_lidar @ to_cloud, res.iteration_poses() @ to_cloud, info, ends, False


def _load_pair(plan: EvalPlan, config: EvalConfig, i: int) -> dict[str, Any]:
    """Pair i: its poses, the scorers' frames (raw: the whole scan and image; net: the protocol's item) and, for the
    ablation, the network's features shared by its variants."""
    item = plan.dataset[i]
    T_cloud_lidar = item["T_cloud_lidar"].numpy()
    net = _item_frame(item) if plan.uses_features else None
    features = None
    if config.ablation:
        features = run_backbone(cal.PointsInStartFrame(plan.model.model.features, T_cloud_lidar,
                                                       level=plan.has_init), net)
    return {"item": item, "T_cloud_lidar": T_cloud_lidar, "T_gt_cloud": item["T_cam_cloud"].numpy(),
            "T_gt_lidar": item["T_cam_lidar"].numpy(), "raw": _raw_frame(plan.dataset, i) if plan.uses_raw else None,
            "net": net, "features": features}


def _pair_row(name: str, i: int, pair: dict, T_pred: np.ndarray, info: dict, failed: bool,
              seconds: float) -> dict[str, Any]:
    """The per-pair CSV row of one variant (CSV_FIELDS), errors in the protocol's cloud frame."""
    T_gt = pair["T_gt_cloud"]
    item = pair["item"]
    rte, rre = float(rte_m(T_pred, T_gt)), float(rre_euler_sum_deg(T_pred, T_gt))
    return {"variant": name, "index": i, "sequence": item["sequence"], "frame": item["frame"],
            "camera": item["camera"], "success": bool(rte < 5.0 and rre < 10.0), "rte_m": rte, "rre_deg": rre,
            "rre_geodesic_deg": float(rre_geodesic_deg(T_pred, T_gt)),
            **{k: float(v) for k, v in per_axis_errors(T_pred, T_gt).items()},
            "init_rte_m": float(rte_m(np.eye(4), T_gt)),
            "init_rre_geodesic_deg": float(rre_geodesic_deg(np.eye(4), T_gt)),
            **info, "failed": failed, "seconds": seconds}


def run_pair(plan: EvalPlan, config: EvalConfig, i: int, acc: EvalProgress) -> None:
    """Every variant on pair i; appends its rows, poses and truth to ``acc``."""
    pair = _load_pair(plan, config, i)
    acc.gts.append(pair["T_gt_cloud"])
    acc.inits.append(np.eye(4))
    for name, switches in plan.variants:
        t0 = time.perf_counter()
        T_pred, after, info, ends, failed = _calibrate_variant(plan, config, pair, switches)
        if ends and not acc.stage_ends:
            acc.stage_ends = ends
        acc.per_variant[name]["pred"].append(T_pred)
        acc.per_variant[name]["after"].append(after)
        acc.rows.append(_pair_row(name, i, pair, T_pred, info, failed, time.perf_counter() - t0))


def _summaries(plan: EvalPlan, acc: EvalProgress) -> dict[str, dict]:
    T_gt = np.stack(acc.gts)
    out: dict[str, dict] = {"start": {**summarize(np.stack(acc.inits), T_gt), "per_iteration": []}}
    for name, _ in plan.variants:
        pred = np.stack(acc.per_variant[name]["pred"])
        after = np.stack(acc.per_variant[name]["after"])  # (B, K, 4, 4)
        rows = [r for r in acc.rows if r["variant"] == name]
        out[name] = {**summarize(pred, T_gt), "per_iteration": iteration_rows(after, T_gt, acc.stage_ends),
                     "groups": group_summaries(rows, pred, T_gt),
                     "reverted": int(sum(r["reverted"] for r in acc.rows if r["variant"] == name)),
                     "failed": int(sum(r["failed"] for r in acc.rows if r["variant"] == name))}
    return out


def _settings(plan: EvalPlan, config: EvalConfig, acc: EvalProgress, start: int, seconds: float) -> dict[str, Any]:
    cfg = plan.protocol
    return {"data": str(plan.root), "protocol": config.protocol, "split": config.split, "size": config.size,
            "pairs": len(plan.dataset), "search": plan.search, "restarts": config.restarts,
            "hypotheses": plan.hypotheses if not plan.has_init else 1,
            "tail_restarts": plan.tail_used, "tail_from_level": plan.tail_level, "tail_views": plan.views_used,
            "method": config.method, "methods": sorted({r["method"] for r in acc.rows if r["method"]}),
            "stages": [{"scorer": s.scorer, "role": s.role, "schedule": s.schedule.name} for s in plan.stages],
            "checkpoint": None if plan.checkpoint is None else str(plan.checkpoint), "iterations": config.iterations,
            "ablation": config.ablation, "seed": config.seed, "num_points": cfg.num_points, "crop": list(cfg.crop),
            "resize": cfg.resize, "calib_rotation_deg": cfg.calib_rotation_deg if plan.has_init else None,
            "calib_translation_m": cfg.calib_translation_m if plan.has_init else None,
            "resumed_pairs": start, "seconds": seconds}


def evaluate(data: str | Path, config: EvalConfig | None = None, progress: bool = True,
             state: str | Path | None = None, resume: bool = False, **options: Any) -> EvalReport:
    """Evaluate ``config.method`` on the pairs of ``data`` under ``config.protocol``; see the module docstring.

    config: an EvalConfig, or its fields as keyword ``options``; state: a ``.npz`` rewritten atomically after every
    pair (the per-pair poses and rows, see ``save_state``); resume: continue from ``state`` when it exists,
    skipping its pairs (it must come from the same settings, any ``limit``: a longer run extends it).
    Raises InputError for bad inputs (before any pair is run)."""
    config = EvalConfig(**options) if config is None else dataclasses.replace(config, **options)
    plan = plan_eval(data, config)
    n = len(plan.dataset)
    acc = EvalProgress(per_variant={name: {"pred": [], "after": []} for name, _ in plan.variants})
    fingerprint = run_fingerprint(config, plan)
    start, seconds_before = 0, 0.0
    if resume and state is not None and Path(state).is_file():
        start, seconds_before, acc.stage_ends = load_state(state, fingerprint, n, acc.rows, acc.per_variant, acc.gts,
                                                           acc.inits)
    t_run = time.perf_counter()
    for i in tqdm(range(start, n), desc="eval", unit="pair", file=sys.stderr, disable=not progress,
                  initial=start, total=n):
        run_pair(plan, config, i, acc)
        if state is not None:
            save_state(state, fingerprint, acc.rows, acc.per_variant, acc.gts, acc.stage_ends,
                       seconds_before + time.perf_counter() - t_run)
    settings = _settings(plan, config, acc, start, seconds_before + time.perf_counter() - t_run)
    return EvalReport(settings, _summaries(plan, acc), acc.rows)


# ---------------------------------------------------------------------------------------------------- run state
STATE_FORMAT = "calib_app.eval-state/1"


def file_digest(path: str | Path) -> str:
    """sha256 of a file's bytes: a checkpoint replaced under the same name makes a saved state stale."""
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


def save_state(path: str | Path, fingerprint: dict, rows: list[dict], per_variant: dict[str, dict[str, list]],
               gts: list[np.ndarray], stage_ends: list[int], seconds: float) -> Path:
    """Write the pairs done so far atomically: ``T_gt`` (B, 4, 4), per variant ``pred/<name>`` (B, 4, 4) and
    ``after/<name>`` (B, K, 4, 4) in the protocol's cloud frame, the CSV rows and the settings as JSON strings.
    Plain arrays only, so ``np.load(allow_pickle=False)`` reads it back."""

    arrays = {"format": np.array(STATE_FORMAT), "fingerprint": np.array(json.dumps(fingerprint, sort_keys=True)),
              "rows": np.array(json.dumps(rows)), "T_gt": np.stack(gts), "stage_ends": np.asarray(stage_ends, int),
              "seconds": np.array(seconds)}
    for name, v in per_variant.items():
        arrays[f"pred/{name}"] = np.stack(v["pred"])
        arrays[f"after/{name}"] = np.stack(v["after"])
    buf = io.BytesIO()
    np.savez(buf, **arrays)
    return atomic_write_bytes(path, buf.getvalue())


def load_state(path: str | Path, fingerprint: dict, n: int, rows: list[dict], per_variant: dict[str, dict[str, list]],
               gts: list[np.ndarray], inits: list[np.ndarray]) -> tuple[int, float, list[int]]:
    """Fill rows, per_variant, gts and inits from a saved state (its first ``n`` pairs) and return (pairs done,
    seconds spent, stage_ends). InputError when the file is not a state or was saved with other settings."""
    try:
        with np.load(path, allow_pickle=False) as z:
            if str(z["format"]) != STATE_FORMAT:
                raise ValueError(f"format {str(z['format'])!r}")
            saved = json.loads(str(z["fingerprint"]))
            data = {k: z[k] for k in z.files}
    except (OSError, ValueError, KeyError) as e:
        raise InputError(path, f"not an eval state file ({e}); delete it or drop --resume") from None
    current = json.loads(json.dumps(fingerprint, sort_keys=True))  # the same JSON round trip as the saved one
    if saved != current:
        differ = sorted(k for k in set(saved) | set(current) if saved.get(k) != current.get(k))
        raise InputError(path, f"saved by an eval with other settings ({', '.join(differ)} differ); "
                               "delete it or drop --resume")
    k = min(len(data["T_gt"]), n)
    n_variants = len(per_variant)
    rows.extend(json.loads(str(data["rows"]))[:k * n_variants])
    for name, v in per_variant.items():
        v["pred"].extend(data[f"pred/{name}"][:k])
        v["after"].extend(data[f"after/{name}"][:k])
    gts.extend(data["T_gt"][:k])
    inits.extend(np.eye(4) for _ in range(k))
    seconds = float(data["seconds"]) * k / len(data["T_gt"])  # the share of the saved time these k pairs took
    return k, seconds, [int(e) for e in data["stage_ends"]]


# --------------------------------------------------------------------------------------------------------- output
def _pm(mean: float, std: float, digits: int) -> str:
    if math.isnan(mean):
        return "-"
    return f"{mean:.{digits}f} ± {std:.{digits}f}"


def format_report(report: EvalReport) -> str:
    """The tables that ``calib-app eval`` prints."""
    s = report.settings
    stages = " then ".join(f"{st['scorer']} ({st['schedule']})" for st in s["stages"])
    ran = f" [{', '.join(s['methods'])}]" if s.get("methods") else ""
    lines = [f"eval: {s['pairs']} pairs of {s['data']} ({s['split']} split), protocol {s['protocol']}, "
             f"method {s['method']}: {stages}{ran}; {s['seconds']:.1f} s"]
    if s["protocol"] == "calib":
        lines[0] += f"; start perturbation ±{s['calib_rotation_deg']:g}° / ±{s['calib_translation_m']:g} m per axis"
    if s.get("search") == "wide":
        lines[0] += "; wide search"
    head = f"{'':<10} {'RR':>7}  {'RTE (m)':>15}  {'RRE (°, Euler sum)':>18}  {'RRE geodesic (°)':>16}  " \
           f"{'median rot (°)':>14}  {'median trans (cm)':>17}"
    lines += ["", "success: RTE < 5 m and RRE < 10°; mean ± std over the successful pairs, medians over all", head]
    for name, sm in report.summaries.items():
        lines.append(f"{name:<10} {100 * sm['rr']:6.2f}%  {_pm(sm['rte_m_mean'], sm['rte_m_std'], 3):>15}  "
                     f"{_pm(sm['rre_deg_mean'], sm['rre_deg_std'], 3):>18}  "
                     f"{_pm(sm['rre_geodesic_deg_mean'], sm['rre_geodesic_deg_std'], 3):>16}  "
                     f"{sm['rre_geodesic_deg_median']:>14.3f}  {sm['rte_cm_median']:>17.2f}")
    if s["protocol"] == "calib":
        for name, sm in report.summaries.items():
            if name == "start":
                continue
            lines.append(f"{name}: median {sm['rre_geodesic_deg_median']:.3f}° / {sm['rte_cm_median']:.2f} cm, "
                         f"max {sm['rre_geodesic_deg_max']:.3f}° / {sm['rte_cm_max']:.2f} cm over all pairs")
    for name, sm in report.summaries.items():
        if sm.get("groups"):
            lines += ["", f"per rig and camera ({name})", f"{'':<40} {'n':>3} {'RR':>7}  {'RTE (m)':>15}  "
                      f"{'RRE (°)':>15}  {'median rot (°)':>14}  {'median trans (cm)':>17}"]
            for key, g in sm["groups"].items():
                lines.append(f"{key:<40} {g['n']:>3} {100 * g['rr']:6.2f}%  "
                             f"{_pm(g['rte_m_mean'], g['rte_m_std'], 3):>15}  "
                             f"{_pm(g['rre_deg_mean'], g['rre_deg_std'], 3):>15}  "
                             f"{g['rre_geodesic_deg_median']:>14.3f}  {g['rte_cm_median']:>17.2f}")
    for name, sm in report.summaries.items():
        if name == "start":
            continue
        extra = [f"{sm[k]} {k}" for k in ("reverted", "failed") if sm.get(k)]
        if extra:
            lines.append(f"{name}: {', '.join(extra)} (kept the start)")
        if not sm["per_iteration"]:
            continue
        note = " (grid iterations only; the result row above also includes the refinement)" \
            if any("+refine" in m for m in s.get("methods", [])) else ""
        lines += ["", f"after iteration ({name}){note}",
                  f"{'iteration':>9} {'RR':>7}  {'RTE (m)':>15}  {'RRE (°)':>15}  "
                  f"{'RRE geo (°)':>15}  {'median rot (°)':>14}  {'median cm':>9}"]
        for r in sm["per_iteration"]:
            lines.append(f"{r['iteration']:>9} {100 * r['rr']:6.2f}%  {_pm(r['rte_m_mean'], r['rte_m_std'], 3):>15}  "
                         f"{_pm(r['rre_deg_mean'], r['rre_deg_std'], 3):>15}  "
                         f"{_pm(r['rre_geodesic_deg_mean'], r['rre_geodesic_deg_std'], 3):>15}  "
                         f"{r['rre_geodesic_deg_median']:>14.3f}  {r['rte_cm_median']:>9.2f}")
    return "\n".join(lines)


def rows_csv(rows: list[dict]) -> str:
    return rows_to_csv(rows, CSV_FIELDS, 9)


def write_outputs(report: EvalReport, json_path: str | Path | None, csv_path: str | Path | None) -> list[Path]:
    """Write the JSON metrics and the per-pair CSV atomically; returns the written paths."""

    written = []
    if json_path is not None:
        written.append(atomic_write_text(json_path, json.dumps(report.to_json(), indent=1, allow_nan=True) + "\n"))
    if csv_path is not None:
        written.append(atomic_write_text(csv_path, rows_csv(report.rows)))
    return [Path(p) for p in written]
