"""Measure the training-free edge method on real or synthetic frames from seeded random perturbations of the truth.

    python -m calib_app.targetless_eval --frames ../shared/data/kitti_object --perturbations 10 --seed 0 \\
        [--rot-deg 2] [--trans-m 0.10] [--schedule edge-fine|fine|FILE] [--no-refine] [--search fine|wide] \\
        [--ego-speed 0|V|auto] [--order file|firing|firing-no-ring] [--rings-every K] [--json out.json]
    python -m calib_app.targetless_eval --synth 4 --perturbations 5 --seed 0 [--lidar hdl64|vlp32|os128]

For every frame and perturbation: T_init = T_delta @ T_gt with T_delta's six offsets (rotation about the camera's
x, y, z, translation along them; the engine's candidate convention) drawn uniformly from +-rot_deg and +-trans_m;
then ``retrieve_and_refine`` (the engine's ``retrieve`` with the edge scorer, then point-to-line LM). Errors are the
geodesic rotation angle (deg) and the translation error (cm) of inv(T) @ T_gt (calib_app.geometry.metrics), before
and after; "worse" counts runs that end with a larger rotation OR translation error than they started with. The
per-axis columns are the median |error| after, in the camera frame (rotation about x right, y down, z forward; the
translation of T @ inv(T_gt)), which shows what a single frame cannot pin down (z: the optical axis).

Frames: ``--frames DIR`` takes KITTI object-layout folders: DIR itself or each sub-folder of DIR with calib/,
image_2/ and velodyne/ (every calib/<id>.txt with its image_2/<id>.png and velodyne/<id>.bin is one frame; camera
2). ``--synth N`` renders the simulator's demo frames with seeds 0..N-1 (calib_app.synth.generate.make_demo_frame).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from calib_app.errors import InputError


@dataclass(frozen=True, eq=False)
class EvalFrame:
    """One frame with its truth: name, points (N, 3) float32, intensity (N,) or None, image (H, W, 3) uint8 RGB,
    camera (PinholeCamera), T_cam_lidar (4, 4) the ground truth, ring (N,) the laser rings when the file has them."""

    name: str
    points: np.ndarray
    intensity: np.ndarray | None
    image: np.ndarray
    camera: object
    T_cam_lidar: np.ndarray
    ring: np.ndarray | None = None


# ------------------------------------------------------------------------------------------------------ frames
def kitti_object_frames(root: str | Path) -> list[EvalFrame]:
    """Every frame of the KITTI object-layout folder(s) under ``root`` (see module docstring), sorted by path."""
    from calib_app.io.clouds import read_cloud
    from calib_app.io.images import read_image
    from calib_app.io.kitti import read_kitti_calib

    root = Path(root)
    if not root.is_dir():
        raise InputError(root, "no such folder")
    folders = [root] if (root / "calib").is_dir() else sorted(p for p in root.iterdir() if (p / "calib").is_dir())
    frames = []
    for folder in folders:
        for calib_path in sorted((folder / "calib").glob("*.txt")):
            stem = calib_path.stem
            image_path = folder / "image_2" / f"{stem}.png"
            cloud_path = folder / "velodyne" / f"{stem}.bin"
            for p in (image_path, cloud_path):
                if not p.is_file():
                    raise InputError(p, f"missing (frame {stem} has {calib_path})")
            calib = read_kitti_calib(calib_path, camera=2)
            image = read_image(image_path)
            cloud = read_cloud(cloud_path)
            camera = calib.pinhole(image.shape[1], image.shape[0])
            name = stem if folder == root else f"{folder.name}/{stem}" if folder.name != stem else stem
            frames.append(EvalFrame(name, cloud.points, cloud.intensity, image, camera, calib.T_cam_lidar, cloud.ring))
    if not frames:
        raise InputError(root, "no KITTI object frames (expected calib/, image_2/ and velodyne/ folders)")
    return frames


def synthetic_frames(n: int, lidar: str = "hdl64") -> list[EvalFrame]:
    """The simulator's demo frames with seeds 0..n-1, scanned by ``lidar`` (calib_app.synth.LIDARS)."""
    from calib_app.synth.generate import make_demo_frame

    out = []
    for seed in range(int(n)):
        f = make_demo_frame(seed=seed, lidar=lidar)
        out.append(EvalFrame(f"synth{seed}", f.points, f.intensity, f.image, f.camera, f.T_cam_lidar))
    return out


# ------------------------------------------------------------------------------------------------- measurement
def firing_order(frame: EvalFrame, keep_ring: bool = True) -> EvalFrame:
    """The frame's scan stored as ROS drivers store it: column by column in azimuth (every laser at each firing),
    with the ring of each point (their ``ring`` field) or without. KITTI's .bin is ring by ring, which is what lets
    the edge scorer read the rings from the order; this measures what a ring field is worth when it cannot."""
    from calib_app.io.rings import rings_for

    rings = rings_for(frame.points, frame.ring)
    az = np.degrees(np.arctan2(frame.points[:, 1], frame.points[:, 0]))
    order = np.lexsort((rings, np.round(az / 0.17)))  # (N,): columns of ~one firing (HDL-64: 0.17 deg apart)
    return dataclasses.replace(frame, points=np.ascontiguousarray(frame.points[order]),
                               intensity=None if frame.intensity is None else frame.intensity[order],
                               ring=rings[order] if keep_ring else None)


def every_kth_ring(frame: EvalFrame, k: int) -> EvalFrame:
    """The frame's scan with every k-th laser ring kept (rings numbered by elevation), each point's ring carried:
    a sparser LiDAR on the same scene (KITTI's HDL-64E with k = 2 is a 32-beam scan about 0.8 deg apart, k = 4 a
    16-beam one about 1.7 deg apart, near a VLP-16's 2 deg), to see what the beam count costs the edge method."""
    from calib_app.io.rings import rings_for

    if k < 1:
        raise ValueError(f"k must be >= 1, got {k}")
    rings = rings_for(frame.points, frame.ring)
    keep = rings % int(k) == 0
    return dataclasses.replace(frame, points=np.ascontiguousarray(frame.points[keep]),
                               intensity=None if frame.intensity is None else frame.intensity[keep],
                               ring=rings[keep] // int(k))


def perturbations(n: int, seed: int, frame_index: int, rot_deg: float, trans_m: float) -> np.ndarray:
    """(n, 6) offsets (rx, ry, rz rad, tx, ty, tz m), uniform in +-rot_deg / +-trans_m, seeded by (seed, frame)."""
    rng = np.random.default_rng([int(seed), int(frame_index)])
    return rng.uniform(-1.0, 1.0, (int(n), 6)) * np.array([np.radians(rot_deg)] * 3 + [trans_m] * 3)


def camera_axis_errors(T: np.ndarray, T_gt: np.ndarray) -> np.ndarray:
    """(6,) |error| about/along the camera axes: rotation vector of R R_gt^T in degrees, translation of
    T @ inv(T_gt) in cm."""
    from calib_app.geometry.se3 import invert, matrix_to_axis_angle

    D = np.asarray(T) @ invert(T_gt)
    return np.abs(np.concatenate([np.degrees(matrix_to_axis_angle(D[:3, :3])), 100.0 * D[:3, 3]]))


def evaluate(frames: list[EvalFrame], n_perturbations: int = 10, seed: int = 0, rot_deg: float = 2.0,
             trans_m: float = 0.10, schedule=None, refine: bool = True, scorer_config=None,
             progress=None, speeds: tuple[float, ...] = (0.0,), sweep_hz: float = 10.0,
             clockwise: bool = True, search: str = "fine", wide_config=None, joint: bool = False,
             restarts: int = 0) -> dict:
    """Run the edge method on every frame and perturbation; returns the report dict (see ``format_table``).

    schedule: None (the edge scorer's fine_schedule), a Schedule, or a name / YAML path for load_schedule;
    refine: add the point-to-line LM stage; progress(done, total) after every run; speeds: forward ego speeds (m/s)
    to de-skew the cloud for (calib_app.io.deskew); with several, each run keeps the best-scoring one, as
    ``calibrate --ego-speed auto`` does; search: ``wide`` runs the wide-basin search (calib_app.edges.wide)
    before the edge plan, as ``calibrate --search wide`` does (wide_config: its WideConfig, default the default);
    joint: frames with the same true extrinsic are calibrated together (retrieval.multi_frame, as ``calibrate``
    with several --cloud/--image), one row per group, named "a+b"; a group's perturbations are its first frame's.
    restarts: with N >= 2, each run's edge plan is restarted from N nearby starts (calib_app.edges.repeatability)
    and, as ``calibrate --restarts N`` does, the best-rated of the result and the restarts' ends that passes the
    guard against the start is kept; the row gets the restarts' per-axis spread; ``format_spread`` tabulates it.
    """
    from calib_app.edges.wide import WideConfig, wide_search

    if search not in ("fine", "wide"):
        raise ValueError(f"search must be fine or wide, got {search!r}")
    from calib_app.calibrate import start_guard
    from calib_app.edges.multi_frame import MultiFrameEdgeScorer
    from calib_app.edges.pick import pick_by_edge_score
    from calib_app.edges.refine import RefineConfig, retrieve_and_refine
    from calib_app.edges.repeatability import RepeatabilityConfig, best_of_restarts, repeatability
    from calib_app.edges.scorer import EdgeScorer, EdgeScorerConfig, fine_schedule
    from calib_app.geometry.metrics import rre_geodesic_deg, rte_m
    from calib_app.retrieval.frames import Frame, MultiFrame, deskewed_frame, map_frames
    from calib_app.retrieval.sampling import offsets_to_T
    from calib_app.retrieval.schedule import load_schedule

    if n_perturbations < 1:
        raise ValueError(f"n_perturbations must be >= 1, got {n_perturbations}")
    sched = None if schedule is None or schedule == "edge-fine" else load_schedule(schedule)
    config = scorer_config or EdgeScorerConfig()
    scorer = MultiFrameEdgeScorer(config) if joint else EdgeScorer(config)
    refine_cfg = RefineConfig() if refine else RefineConfig(gates_px=())
    repeat_cfg = RepeatabilityConfig(restarts=restarts)  # validates restarts
    groups: list[list[int]] = []  # frame indices calibrated together
    for fi, fr in enumerate(frames):
        same = [g for g in groups if joint and np.array_equal(frames[g[0]].T_cam_lidar, fr.T_cam_lidar)]
        if same:
            same[0].append(fi)
        else:
            groups.append([fi])
    runs, per_frame = [], []
    total, done = len(groups) * n_perturbations, 0
    t_all = time.perf_counter()
    for group in groups:
        fi, fr = group[0], frames[group[0]]
        views = [Frame(points=frames[i].points, image=frames[i].image, camera=frames[i].camera,
                       intensity=frames[i].intensity, ring=frames[i].ring) for i in group]
        frame = MultiFrame(tuple(views)) if joint else views[0]
        name = "+".join(frames[i].name for i in group)
        t0 = time.perf_counter()
        prepared = [scorer.prepare(map_frames(frame, lambda f, v=v: deskewed_frame(f, v, sweep_hz, clockwise)))
                    for v in speeds]
        t_prepare = time.perf_counter() - t0
        rows = []
        for k, d in enumerate(perturbations(n_perturbations, seed, fi, rot_deg, trans_m)):
            T_gt = np.asarray(fr.T_cam_lidar, dtype=np.float64)
            T0 = offsets_to_T(d[None])[0] @ T_gt
            t0 = time.perf_counter()
            starts = [wide_search(scorer, p, T0, wide_config or WideConfig()).T_cam_lidar if search == "wide" else T0
                      for p in prepared]
            tried = [retrieve_and_refine(scorer, None, S, sched, prepared=p, refine=refine_cfg)
                     for S, p in zip(starts, prepared)]
            best = 0 if len(tried) == 1 else pick_by_edge_score(
                scorer, [(p, r.T_cam_lidar) for p, r in zip(prepared, tried)])[0]
            res = tried[best]
            T, extra = res.T_cam_lidar, {}
            if restarts:  # around the result, on the prepared frame (de-skew speed) it came from, as calibrate
                rep = repeatability(scorer, prepared[best], T, repeat_cfg, sched, refine_cfg)
                kept = 0
                if repeat_cfg.keep_best and not np.array_equal(T, T0):  # calibrate: a reverted run stays
                    guard = start_guard(scorer, prepared[best], sched or fine_schedule(), T0)
                    kept = best_of_restarts(scorer, prepared[best], T, rep, guard)[0]
                    T = rep.ends[kept - 1] if kept else T
                extra = {"spread": [*rep.rot_deg.tolist(), *(100.0 * rep.trans_m).tolist()],  # deg, cm
                         "loose_axes": rep.loose_axes, "kept_restart": kept}  # loose: calibrate prints its note
            dt = time.perf_counter() - t0
            row = {"frame": name, "k": k, "offsets": d.tolist(),
                   "rot_before_deg": float(rre_geodesic_deg(T0, T_gt)), "trans_before_cm": 100 * float(rte_m(T0, T_gt)),
                   "rot_after_deg": float(rre_geodesic_deg(T, T_gt)), "trans_after_cm": 100 * float(rte_m(T, T_gt)),
                   "axes_after": camera_axis_errors(T, T_gt).tolist(), "seconds": dt, "ego_speed_mps": speeds[best],
                   "grid_reverted": bool(res.trace.guard.get("reverted", False)),
                   "refine_kept": None if res.refine is None else bool(res.refine.guard.get("kept"))}
            row["worse"] = bool(row["rot_after_deg"] > row["rot_before_deg"]
                                or row["trans_after_cm"] > row["trans_before_cm"])
            row.update(extra)
            rows.append(row)
            done += 1
            if progress is not None:
                progress(done, total)
        runs.extend(rows)
        per_frame.append({"frame": name, "prepare_s": t_prepare, **_summary(rows)})
    return {"n_perturbations": n_perturbations, "seed": seed, "rot_deg": rot_deg, "trans_m": trans_m,
            "schedule": "edge-fine" if sched is None else sched.name, "refine": refine, "speeds": list(speeds),
            "search": search, "joint": joint, "restarts": restarts,
            "frames": per_frame, "all": _summary(runs), "runs": runs, "seconds": time.perf_counter() - t_all}


def _summary(rows: list[dict]) -> dict:
    a = np.array([[r["rot_before_deg"], r["trans_before_cm"], r["rot_after_deg"], r["trans_after_cm"]] for r in rows])
    axes = np.array([r["axes_after"] for r in rows])
    return {"n": len(rows),
            "rot_before_med": float(np.median(a[:, 0])), "rot_before_max": float(a[:, 0].max()),
            "trans_before_med": float(np.median(a[:, 1])), "trans_before_max": float(a[:, 1].max()),
            "rot_after_med": float(np.median(a[:, 2])), "rot_after_max": float(a[:, 2].max()),
            "trans_after_med": float(np.median(a[:, 3])), "trans_after_max": float(a[:, 3].max()),
            "worse_rot": int(np.sum(a[:, 2] > a[:, 0])), "worse_trans": int(np.sum(a[:, 3] > a[:, 1])),
            "worse": int(sum(r["worse"] for r in rows)),
            "axes_after_med": np.median(axes, axis=0).tolist(),
            "seconds_med": float(np.median([r["seconds"] for r in rows]))}


def format_table(report: dict) -> str:
    """The per-frame table (markdown) of an ``evaluate`` report."""
    head = ("| frame | runs | before: median / max (deg, cm) | after: median / max (deg, cm) | worse (rot, trans, "
            "either) | after, median per camera axis: rx ry rz (deg) / tx ty tz (cm) | s/run |")
    lines = [head, "|" + "---|" * 7]
    for name, s in [(f["frame"], f) for f in report["frames"]] + [("all", report["all"])]:
        ax = s["axes_after_med"]
        lines.append(f"| {name} | {s['n']} | {s['rot_before_med']:.2f} / {s['rot_before_max']:.2f}, "
                     f"{s['trans_before_med']:.1f} / {s['trans_before_max']:.1f} | "
                     f"{s['rot_after_med']:.2f} / {s['rot_after_max']:.2f}, "
                     f"{s['trans_after_med']:.1f} / {s['trans_after_max']:.1f} | "
                     f"{s['worse_rot']}, {s['worse_trans']}, {s['worse']} | "
                     f"{ax[0]:.2f} {ax[1]:.2f} {ax[2]:.2f} / {ax[3]:.1f} {ax[4]:.1f} {ax[5]:.1f} | "
                     f"{s['seconds_med']:.2f} |")
    return "\n".join(lines)


def format_spread(report: dict, rot_deg: float = 0.5, trans_cm: float = 5.0) -> str:
    """With ``restarts``: per frame, the median restart spread per camera axis against the median |error|, how
    often an axis's |error| is within 2x its spread, and the spread as a detector (markdown): in how many runs it
    flags a loose axis (``calibrate`` then prints its note), split by whether the run ended off (rotation error
    > rot_deg or translation error > trans_cm) or within."""
    head = ("| frame | runs | median spread: rx ry rz (deg) / tx ty tz (cm) | median abs error: rx ry rz (deg) / "
            f"tx ty tz (cm) | abs error <= 2x spread (rot, trans axes) | runs off (> {rot_deg:g} deg or "
            f"> {trans_cm:g} cm): flagged | runs within: flagged |")
    lines = [head, "|" + "---|" * 7]
    names = [f["frame"] for f in report["frames"]] + ["all"]
    for name in names:
        rows = [r for r in report["runs"] if name == "all" or r["frame"] == name]
        S = np.array([r["spread"] for r in rows])
        E = np.array([r["axes_after"] for r in rows])
        s, e = np.median(S, axis=0), np.median(E, axis=0)
        within = E <= 2.0 * S
        off = np.array([r["rot_after_deg"] > rot_deg or r["trans_after_cm"] > trans_cm for r in rows])
        flagged = np.array([bool(r["loose_axes"]) for r in rows])
        lines.append(f"| {name} | {len(rows)} | {s[0]:.2f} {s[1]:.2f} {s[2]:.2f} / {s[3]:.1f} {s[4]:.1f} {s[5]:.1f} | "
                     f"{e[0]:.2f} {e[1]:.2f} {e[2]:.2f} / {e[3]:.1f} {e[4]:.1f} {e[5]:.1f} | "
                     f"{100 * within[:, :3].mean():.0f}%, {100 * within[:, 3:].mean():.0f}% | "
                     f"{int(off.sum())}: {int((off & flagged).sum())} | {int((~off).sum())}: "
                     f"{int((~off & flagged).sum())} |")
    return "\n".join(lines)


# ------------------------------------------------------------------------------------------------------- entry
def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m calib_app.targetless_eval",
                                description=__doc__.split("\n\n")[0])
    src = p.add_mutually_exclusive_group(required=True)
    src.add_argument("--frames", help="KITTI object-layout folder (or a folder of them)")
    src.add_argument("--synth", type=int, help="use N synthetic demo frames (seeds 0..N-1)")
    p.add_argument("--perturbations", type=int, default=10, help="perturbations per frame (default 10)")
    p.add_argument("--seed", type=int, default=0, help="seed of the perturbations (default 0)")
    p.add_argument("--rot-deg", type=float, default=2.0, help="rotation perturbation per axis, +- deg (default 2)")
    p.add_argument("--trans-m", type=float, default=0.10, help="translation perturbation per axis, +- m (0.10)")
    p.add_argument("--schedule", default="edge-fine",
                   help="edge-fine (the edge scorer's rotation-first plan, default), fine (the engine's 6-DoF grid) "
                        "or a schedule YAML")
    p.add_argument("--no-refine", action="store_true", help="skip the point-to-line LM stage")
    p.add_argument("--search", choices=["fine", "wide"], default="fine",
                   help="wide: the wide-basin search first (for --rot-deg 10 --trans-m 0.5 starts; ~20x slower)")
    p.add_argument("--ego-speed", default="0", metavar="auto|M_PER_S",
                   help="de-skew the cloud for this forward speed (m/s), or auto: try 0, 3, 6, 9, 12 and keep the "
                        "best-scoring result per run (as calibrate --ego-speed auto; default 0)")
    p.add_argument("--sweep-hz", type=float, default=10.0, help="LiDAR sweep rate for --ego-speed (default 10)")
    p.add_argument("--spin", choices=["cw", "ccw"], default="cw", help="LiDAR spin seen from above (default cw)")
    p.add_argument("--joint", action="store_true",
                   help="calibrate frames with the same true extrinsic together (as calibrate with several "
                        "--cloud/--image); one row per group")
    p.add_argument("--order", choices=["file", "firing", "firing-no-ring"], default="file",
                   help="store each scan as read (default), or as ROS drivers do: column by column with a ring field "
                        "(firing) or without one (firing-no-ring; the rings then come from elevation bins)")
    p.add_argument("--lidar", default="hdl64",
                   help="with --synth: the simulated LiDAR (hdl64, the default; vlp32; os128)")
    p.add_argument("--rings-every", type=int, default=1, metavar="K",
                   help="keep every K-th laser ring of each scan (a sparser LiDAR on the same scene; default 1 = all)")
    p.add_argument("--restarts", type=int, default=0, metavar="N",
                   help="also restart the refinement N times near each result and tabulate the per-axis spread "
                        "against the error (calib_app.edges.repeatability; default 0 = off)")
    p.add_argument("--json", help="write the report (per-frame table and every run) as JSON here")
    return p


def main(argv: list[str] | None = None) -> int:
    from calib_app.cli import _log_notes

    args = build_parser().parse_args(argv)
    _log_notes("", prog="targetless_eval")
    try:
        if args.perturbations < 1:
            raise InputError(None, f"--perturbations must be >= 1, got {args.perturbations}")
        if args.restarts < 0 or args.restarts == 1:
            raise InputError(None, f"--restarts must be 0 (off) or >= 2, got {args.restarts}")
        from calib_app.io.deskew import parse_speeds

        try:
            speeds = parse_speeds(args.ego_speed)
        except ValueError as e:
            raise InputError(None, f"--ego-speed: {e}") from None
        if args.rings_every < 1:
            raise InputError(None, f"--rings-every must be >= 1, got {args.rings_every}")
        from calib_app.synth import LIDARS

        if args.lidar not in LIDARS:
            raise InputError(None, f"--lidar must be one of {', '.join(sorted(LIDARS))}, got {args.lidar!r}")
        if args.frames and args.lidar != "hdl64":
            raise InputError(None, "--lidar applies to --synth frames only (real frames come with their scans)")
        frames = kitti_object_frames(args.frames) if args.frames else synthetic_frames(args.synth, args.lidar)
        if args.rings_every > 1:
            frames = [every_kth_ring(f, args.rings_every) for f in frames]
        if args.order != "file":
            frames = [firing_order(f, keep_ring=args.order == "firing") for f in frames]

        def progress(done: int, total: int) -> None:
            print(f"\r{done}/{total} runs", end="" if done < total else "\n", file=sys.stderr, flush=True)

        report = evaluate(frames, args.perturbations, args.seed, args.rot_deg, args.trans_m, args.schedule,
                          not args.no_refine, progress=progress, speeds=speeds, sweep_hz=args.sweep_hz,
                          clockwise=args.spin == "cw", search=args.search, joint=args.joint,
                          restarts=args.restarts)
    except InputError as e:
        print(f"targetless_eval: error: {e}", file=sys.stderr)
        return 2
    report["command"] = "python -m calib_app.targetless_eval " + " ".join(sys.argv[1:] if argv is None else argv)
    print(format_table(report))
    if args.restarts:
        print(format_spread(report))
    print(f"{report['all']['n']} runs in {report['seconds']:.0f} s; schedule {report['schedule']}, "
          f"refine {'on' if report['refine'] else 'off'}, search {args.search}, "
          f"ego speeds {', '.join(f'{v:g}' for v in speeds)} m/s, order {args.order}"
          + (f", lidar {args.lidar}" if args.synth else "")
          + (f", rings every {args.rings_every}" if args.rings_every > 1 else ""))
    if args.json:
        from calib_app.io.atomic import atomic_write_text

        atomic_write_text(args.json, json.dumps(report, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
