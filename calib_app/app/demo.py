"""The demo session: one simulator frame with its exact ground truth, written as ordinary input files.

``create_demo_session`` renders a frame with ``calib_app.synth.generate.make_demo_frame``, writes the cloud, image,
intrinsics, ground truth and a perturbed initial guess into ``sessions/NAME/inputs/``, and creates the session from
them, so the demo is a session like any other (the io readers load it; reopening it needs no simulator).
"""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import yaml

from calib_app.app import engine
from calib_app.app.state import apply_nudge
from calib_app.errors import InputError
from calib_app.io.atomic import atomic_write_text
from calib_app.io.calibration import Calibration, calibration_to_dict, make_provenance, write_calibration
from calib_app.io.clouds import Cloud, write_cloud
from calib_app.io.images import write_image
from calib_app.sessions import Session, sessions_root, validate_session_name

# The initial guess: the true extrinsic nudged by this much in the camera frame (well inside the fine schedule's
# +-5 deg / +-0.3 m first level, and large enough to be plainly wrong in the overlay).
DEMO_PERTURBATION = (("yaw", 2.0), ("pitch", -1.5), ("roll", 1.0), ("x", 0.08), ("y", -0.05), ("z", 0.12))


def demo_initial_guess(T_gt: np.ndarray) -> np.ndarray:
    """T_gt nudged by DEMO_PERTURBATION (degrees / metres, camera frame)."""
    T = np.asarray(T_gt, dtype=np.float64)
    for axis, amount in DEMO_PERTURBATION:
        T = apply_nudge(T, axis, amount)
    return T


def create_demo_session(name: str = "demo", root: str | Path | None = None, *, seed: int = 0, small: bool = False,
                        max_points: int | None = None, method: str | None = None, fresh: bool = False) -> Session:
    """Make (or, when it exists and not ``fresh``, open) the demo session.

    small: a 32-beam LiDAR and a half-size KITTI camera (620x188), ~38k points: quick everywhere, including
    headless browsers without a GPU. max_points: keep a random subset of at most this many points.
    method: defaults to ``engine.default_method(has_init=True)`` (``edge``: the demo always has an initial guess).
    """
    from calib_app.synth.generate import make_demo_frame
    from calib_app.synth.sensors import resolve_camera

    validate_session_name(name)
    path = sessions_root(root) / name
    if Session.exists(name, root):
        session = Session.open(name, root)
        if not fresh:
            return session
        if not session.state["extra"].get("demo"):
            raise InputError(path, "not a demo session; refusing to replace it (choose another --session name)")
        session.claim()  # refuses when a server has it open
        session.release()
        shutil.rmtree(path)
    elif path.exists():
        raise InputError(path, "exists but is not a session; remove it or choose another --session name")
    camera = resolve_camera("kitti")
    frame = make_demo_frame(seed, lidar="vlp32" if small else "hdl64", camera=camera.scaled(0.5) if small else camera)
    points, intensity = frame.points, frame.intensity
    if max_points is not None and len(points) > max_points:
        keep = np.sort(np.random.default_rng(seed).choice(len(points), max_points, replace=False))
        points, intensity = points[keep], intensity[keep]
    T_gt = np.asarray(frame.T_cam_lidar, dtype=np.float64)
    T_init = demo_initial_guess(T_gt)
    staging = sessions_root(root) / f".{name}.inputs"  # written first, then moved into the new session
    if staging.exists():
        shutil.rmtree(staging)
    staging.mkdir(parents=True)
    try:
        files = {"cloud": write_cloud(staging / "cloud.bin", Cloud(points, intensity)),
                 "image": write_image(staging / "image.png", frame.image)}
        cam_block = calibration_to_dict(Calibration(np.eye(4), frame.camera))["camera"]
        files["intrinsics"] = atomic_write_text(staging / "intrinsics.yaml", yaml.safe_dump(cam_block, sort_keys=False))
        prov = make_provenance(simulator=f"calib_app.synth make_demo_frame(seed={seed}, small={small})")
        files["gt"] = write_calibration(staging / "ground_truth.yaml", Calibration(
            T_gt, frame.camera, method="synthetic-ground-truth", provenance=prov))
        files["init"] = write_calibration(staging / "initial_guess.yaml", Calibration(
            T_init, frame.camera, method="demo-perturbation", provenance={**prov, "perturbation": [
                f"{a} {v:+g}" for a, v in DEMO_PERTURBATION]}))
        session = Session.create(name, **files, camera=frame.camera, T_init=T_init, T_gt=T_gt,
                                 method=method or engine.default_method(True), schedule="fine", copy_inputs=True,
                                 root=root, extra={"demo": True, "seed": seed, "small": small,
                                                   "n_points": int(len(points))})
    finally:
        shutil.rmtree(staging, ignore_errors=True)
    return session
