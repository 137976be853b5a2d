"""``calib-app bench --calibrate``: how long a calibration without an initial guess takes, plan by plan.

Each plan runs ``calibrate.calibrate_frame(frame, None, ...)`` (method auto: the learned global stage, then the edge
path) on the same frames: the simulator's demo frames (seeds 0..n-1) or the test frames of rig folders
(``data.rigs``'s time split: one frame per camera, spread over the camera's test frames). Reported per plan and frame:
wall and CPU seconds, the result's geodesic rotation error and translation error against the reference, and which
of auto's paths was kept. Plans:

    default   calibrate's defaults: the global stage (3 hypotheses, tail consensus), the wide edge search and edge
              fine stage after it, the turned-heading path and the default-start path (each a wide edge search)
    fast      the global stage, then the edge fine stage alone (``--search fine``): no wide search, no turned
              heading, no default-start path
    global    the learned global stage alone (``--method learned``)
"""

from __future__ import annotations

import os
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from calib_app import calibrate as cal
from calib_app.data.rigs import RigPairIndex
from calib_app.errors import InputError
from calib_app.geometry.metrics import rre_geodesic_deg, rte_m
from calib_app.io.rig import load_view
from calib_app.retrieval.frames import Frame

PLANS = ("default", "fast", "global")


@dataclass(frozen=True)
class CalibrateBenchConfig:
    """plans: names from PLANS; data: rig folders (None: the simulator's demo frames); frames: frames to run (demo
    seeds 0..frames-1, or per camera of the rigs); checkpoint: the network (None: calibrate's default);
    cameras: only these rig cameras (None: all); the rigs' test frames follow the checkpoint's time split
    (``ProtocolConfig.rig_train_frames``)."""

    plans: tuple[str, ...] = ("fast",)
    data: str | None = None
    frames: int = 1
    checkpoint: str | None = None
    cameras: tuple[str, ...] | None = None

    def check(self) -> None:
        bad = [p for p in self.plans if p not in PLANS]
        if bad or not self.plans:
            raise InputError("--calibrate", f"unknown plan {bad[0] if bad else '(none)'!r}; expected some of "
                                            f"{', '.join(PLANS)}")
        if self.frames < 1:
            raise InputError("--calibrate-frames", f"must be >= 1, got {self.frames}")


def plan_config(name: str):
    """The CalibrateConfig of a plan (module docstring)."""
    if name == "default":
        return cal.CalibrateConfig(method="auto")
    if name == "fast":
        return cal.CalibrateConfig(method="auto", search="fine", start_hypothesis=False, heading_flip=False)
    return cal.CalibrateConfig(method="learned")


def bench_frames(config: CalibrateBenchConfig, model) -> list[tuple[str, Callable, np.ndarray]]:
    """[(name, load() -> Frame, T_ref (4, 4))]: demo frames, or test frames of the rigs (the model's time split)."""
    if config.data is None:
        from calib_app.synth.generate import make_demo_frame  # the simulator loads only here

        out = []
        for seed in range(config.frames):
            f = make_demo_frame(seed=seed)
            frame = Frame(points=f.points, image=f.image, camera=f.camera, intensity=f.intensity)
            out.append((f"synth seed {seed}", lambda fr=frame: fr, np.asarray(f.T_cam_lidar, np.float64)))
        return out
    specs = model.data.rig_train_frames if model is not None else ()
    index = RigPairIndex(config.data, "test", specs, cameras=config.cameras)
    if len(index) == 0:
        raise InputError(config.data, "no test frames with a reference (T_cam_lidar.txt) in these rig folders")
    by_camera: dict[tuple[str, str], list] = {}
    for p in index.pairs:
        by_camera.setdefault((p.sequence, p.camera), []).append(p)
    out = []
    for (rig, cam), pairs in by_camera.items():
        picks = np.unique(np.linspace(0, len(pairs) - 1, min(config.frames, len(pairs))).round().astype(int))
        for k in picks:
            p = pairs[int(k)]
            frame_obj = next(f for f in _rig_frames(index, rig) if f.name == p.frame)

            def load(fr=frame_obj, c=cam):
                lv = load_view(fr, c)
                return Frame(points=lv.points_at_image_time(), image=lv.image, camera=lv.view.camera,
                             intensity=lv.cloud.intensity, ring=lv.cloud.ring)
            out.append((f"{rig}/{cam}/{p.frame}", load, np.asarray(p.view.static_T_cam_lidar, np.float64)))
    return out


def _rig_frames(index, rig: str):
    return next(r for r in index.rigs if r.name == rig).frames


def run_calibrate_bench(config: CalibrateBenchConfig, log: Callable[[str], None] | None = None) -> dict:
    """Every plan on every frame: {"setup": ..., "runs": [{plan, frame, seconds, cpu_s, rot_deg, trans_cm, kept}],
    "plans": {plan: {median/max seconds, median errors}}}."""
    log = log or (lambda s: None)
    config.check()
    ckpt = cal.resolve_checkpoint("learned", config.checkpoint, False)
    model = cal.load_learned_model(ckpt)
    frames = bench_frames(config, model)
    runs = []
    for name, load, T_ref in frames:
        frame = load()
        for plan in config.plans:
            t0, c0 = time.perf_counter(), time.process_time()
            try:
                res = cal.calibrate_frame(frame, None, plan_config(plan), model)
                T = res.T_cam_lidar
                kept = ", ".join(f"{k}: {v['kept']}" for k, v in (("start", res.start_choice),
                                                                   ("heading", res.heading_choice)) if v)
            except cal.CalibrationFailed as e:
                T, kept = None, f"failed: {e}"
            row = {"plan": plan, "frame": name, "seconds": time.perf_counter() - t0,
                   "cpu_s": time.process_time() - c0, "kept": kept,
                   "rot_deg": float(rre_geodesic_deg(T, T_ref)) if T is not None else float("nan"),
                   "trans_cm": 100 * float(rte_m(T, T_ref)) if T is not None else float("nan")}
            runs.append(row)
            log(f"{plan} {name}: {row['seconds']:.1f} s, {row['rot_deg']:.2f} deg / {row['trans_cm']:.1f} cm")
    plans = {}
    for plan in config.plans:
        rows = [r for r in runs if r["plan"] == plan]
        sec = np.array([r["seconds"] for r in rows])
        plans[plan] = {"frames": len(rows), "seconds_median": float(np.median(sec)), "seconds_max": float(sec.max()),
                       "rot_deg_median": float(np.nanmedian([r["rot_deg"] for r in rows])),
                       "trans_cm_median": float(np.nanmedian([r["trans_cm"] for r in rows])),
                       "within_60s": bool(sec.max() <= 60.0)}
    setup = {"data": config.data or "simulator demo frames", "checkpoint": str(ckpt), "cpus": os.cpu_count(),
             "plans": list(config.plans)}
    return {"setup": setup, "runs": runs, "plans": plans}


def format_calibrate_report(res: dict) -> str:
    """The table ``calib-app bench --calibrate`` prints."""
    s = res["setup"]
    lines = [f"no-guess calibrate on {s['data']} ({Path(s['checkpoint']).name}, {s['cpus']} CPUs)",
             f"{'plan':<8} {'frame':<44} {'s':>7} {'CPU s':>7} {'rot (°)':>8} {'trans (cm)':>10}  kept"]
    for r in res["runs"]:
        lines.append(f"{r['plan']:<8} {r['frame']:<44} {r['seconds']:7.1f} {r['cpu_s']:7.1f} {r['rot_deg']:8.2f} "
                     f"{r['trans_cm']:10.1f}  {r['kept']}")
    for plan, p in res["plans"].items():
        lines.append(f"{plan}: {p['frames']} frames, median {p['seconds_median']:.1f} s (max {p['seconds_max']:.1f} s;"
                     f" <= 60 s: {p['within_60s']}), median error {p['rot_deg_median']:.2f}° / "
                     f"{p['trans_cm_median']:.1f} cm")
    return "\n".join(lines)
