"""The perturbation study: ``run_calibrate`` with an initial guess at seeded perturbations of the truth, per frame.

Perturbation k of frame f: roll, pitch, yaw each U(+-rotation_deg) and x, y, z each U(+-translation_m), applied in
the camera frame (T_init = T_delta @ T_true), drawn from default_rng([seed, f, k]). Errors are geodesic degrees and
|dt| in cm; a run "ended worse" when either error is larger than at its start.
"""

from __future__ import annotations

import dataclasses
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from calib_app.calibrate.config import CalibrateConfig, CalibrationFailed
from calib_app.calibrate.job import CalibrateJob, run_calibrate
from calib_app.geometry.metrics import rre_geodesic_deg, rte_m
from calib_app.geometry.se3 import T_from_xyz_rpy
from calib_app.io.extrinsics import read_extrinsic


@dataclass(frozen=True)
class StudyConfig:
    """n perturbations per frame within +-rotation_deg / +-translation_m per axis, seeded; method, schedule,
    ego_speed and restarts as ``calibrate``'s options (restarts None: calibrate's default, what a user gets)."""

    n: int = 10
    rotation_deg: float = 2.0
    translation_m: float = 0.1
    seed: int = 0
    method: str = "edge"
    schedule: str | None = None
    ego_speed: str | None = None
    restarts: int | None = None


def perturbed_start(T_true: np.ndarray, config: StudyConfig, f: int, k: int) -> np.ndarray:
    """T_init (4, 4) of perturbation k of frame f."""
    rng = np.random.default_rng([config.seed, f, k])
    T_delta = T_from_xyz_rpy(rng.uniform(-config.translation_m, config.translation_m, 3),
                             np.radians(rng.uniform(-config.rotation_deg, config.rotation_deg, 3)))
    return T_delta @ T_true


def _one_run(frame: tuple, T_true: np.ndarray, T_init: np.ndarray, job: CalibrateJob, tmp: Path, k: int) -> dict:
    name, cloud, image, intrinsics = frame
    init_path = tmp / f"{name}_{k}_init.txt"
    init_path.write_text("\n".join(" ".join(repr(float(x)) for x in row) for row in T_init) + "\n")
    t0 = time.perf_counter()
    try:
        result, _ = run_calibrate(cloud, image, intrinsics, tmp / f"{name}_{k}.yaml",
                                  dataclasses.replace(job, init=init_path))
    except CalibrationFailed:
        return {"k": k, "rc": 1}
    T = result.T_cam_lidar
    return {"k": k, "rc": 0, "seconds": time.perf_counter() - t0, "score": result.score,
            "reverted": bool(result.reverted), "ego_speed_mps": result.ego_speed_mps,
            "restarts": int((result.repeatability or {}).get("restarts", 0)),
            "start_rot_deg": float(rre_geodesic_deg(T_init, T_true)),
            "start_trans_cm": 100 * float(rte_m(T_init, T_true)),
            "rot_deg": float(rre_geodesic_deg(T, T_true)), "trans_cm": 100 * float(rte_m(T, T_true))}


def summarise(runs: list[dict]) -> dict:
    """Medians, maxima and the count of runs that ended worse than they started."""
    ok = [r for r in runs if r["rc"] == 0]
    nan = float("nan")
    rot = np.array([r["rot_deg"] for r in ok])
    tr = np.array([r["trans_cm"] for r in ok])
    worse = sum(r["rot_deg"] > r["start_rot_deg"] or r["trans_cm"] > r["start_trans_cm"] for r in ok)
    return {"runs": runs, "ok": len(ok), "reverted": sum(r["reverted"] for r in ok),
            "median_rot_deg": float(np.median(rot)) if ok else nan, "max_rot_deg": float(rot.max()) if ok else nan,
            "median_trans_cm": float(np.median(tr)) if ok else nan, "max_trans_cm": float(tr.max()) if ok else nan,
            "start_median_rot_deg": float(np.median([r["start_rot_deg"] for r in ok])) if ok else nan,
            "start_median_trans_cm": float(np.median([r["start_trans_cm"] for r in ok])) if ok else nan,
            "worse_than_start": int(worse)}


def perturbation_study(frames: list[tuple[str, str, str, str]], config: StudyConfig = StudyConfig(),
                       workdir: str | Path | None = None) -> dict:
    """The study on frames (name, cloud, image, intrinsics), the truth read from the intrinsics file as an
    extrinsic (KITTI calib files hold both). Returns {"frames": {name: summary}, "settings": {...}}."""
    job = CalibrateJob(ego_speed=config.ego_speed, config=CalibrateConfig(method=config.method,
                                                                          schedule=config.schedule))
    if config.restarts is not None:
        job = dataclasses.replace(job, restarts=int(config.restarts))
    out: dict[str, Any] = {"settings": dataclasses.asdict(config), "frames": {}}
    with tempfile.TemporaryDirectory(dir=workdir) as tmp:
        for f, frame in enumerate(frames):
            T_true = read_extrinsic(frame[3])
            runs = [_one_run(frame, T_true, perturbed_start(T_true, config, f, k), job, Path(tmp), k)
                    for k in range(config.n)]
            out["frames"][frame[0]] = summarise(runs)
    return out
