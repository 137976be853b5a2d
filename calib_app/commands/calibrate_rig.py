"""calib-app calibrate --rig DIR: every camera of a rig folder (or those of --camera), one calibration YAML each.

Each camera's --frames frames (recordings.rig_folder.pick_views: spread over the frames that share one calibration)
become a Recording whose clouds recordings.to_calibrate moves to their image's time; the frames are calibrated
together and the YAML, URDF and launch snippets written as for a bag. Everything that can be checked before the
work is (the rig's small files, camera names, the outputs, a start for every camera): a problem there is exit 2 with
nothing written. A camera whose run then fails (an unreadable cloud or image, a calibration without signal) is
reported and the others are still written; the exit code is then 1, naming it.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from calib_app.calibrate import CalibrationFailed, check_job
from calib_app.commands.calibrate_run import calibrate_inputs, job_for, print_notes, print_summary
from calib_app.errors import InputError
from calib_app.io.paths import check_output
from calib_app.io.rig import read_rig
from calib_app.recordings import to_calibrate
from calib_app.recordings.options import has_recording
from calib_app.recordings.rig_folder import pick_views, read_rig_camera, select_cameras

YAML_SUFFIXES = (".yaml", ".yml")


def check_rig_args(args: argparse.Namespace) -> None:
    """InputError for options that do not go with --rig."""
    if args.cloud or args.image or args.intrinsics:
        raise InputError(None, "--rig reads the clouds, images and camera_info.yaml of the folder; drop "
                               "--cloud/--image/--intrinsics")
    if has_recording(args):
        raise InputError(None, "give either --rig or a recording (--bag, --kitti-raw, --nuscenes), not both")


def output_paths(out: str | Path, cameras: tuple[str, ...]) -> dict[str, Path]:
    """{camera: YAML to write}: ``out`` itself for one camera and a .yaml ``out``, else ``out/<camera>.yaml``;
    each checked writable (io.paths.check_output). InputError for a .yaml ``out`` with several cameras."""
    out = Path(out)
    if out.suffix.lower() in YAML_SUFFIXES and not out.is_dir():
        if len(cameras) > 1:
            raise InputError(out, f"--out with {len(cameras)} cameras is a folder (one <camera>.yaml each); give a "
                                  "folder, or one --camera")
        paths = {cameras[0]: out}
    else:
        if out.exists() and not out.is_dir():
            raise InputError(out, "--out exists and is not a folder (several cameras write <camera>.yaml into it)")
        paths = {c: out / f"{c}.yaml" for c in cameras}
    for p in paths.values():
        check_output(p, YAML_SUFFIXES, "--out")
    return paths


def trace_path(trace: str | None, camera: str, several: bool) -> str | None:
    """--trace as given for one camera; ``trace.<camera>.npz`` beside it for several."""
    if trace is None or not several:
        return trace
    t = Path(trace)
    return str(t.with_name(f"{t.stem}.{camera}{t.suffix}"))


def run_rig(args: argparse.Namespace) -> int:
    """The whole --rig run (module docstring); returns the exit code."""
    check_rig_args(args)
    rig = read_rig(args.rig)
    cameras = select_cameras(rig, args.camera)
    if args.init is not None and len(cameras) > 1:
        raise InputError(args.init, f"--init is one start and the rig has {len(cameras)} cameras to calibrate; give "
                                    "one --camera, or --init-from-tf (each camera's stored extrinsic)")
    outs = output_paths(args.out, cameras)
    picks = {c: pick_views(rig, c, args.frames) for c in cameras}
    if args.init_from_tf:
        for c, pick in picks.items():
            if pick.T_init is None:
                raise InputError(pick.views[0][1].image_path.parent, f"--init-from-tf: camera {c} has no stored "
                                 "extrinsic (no T_cam_lidar.txt or meta.yaml static_T_cam_lidar)")
    several = len(cameras) > 1
    has_init = args.init is not None or args.init_from_tf
    for c, pick in picks.items():  # every option checked for every camera before any work
        n = 1 if not has_init and args.method in to_calibrate.SINGLE_FRAME_METHODS else len(pick.views)
        check_job(outs[c], n, job_for(args, args.init, trace_path(args.trace, c, several)), has_init)
    entries, failed = [], []
    for k, camera in enumerate(cameras):
        who = f"{camera}: " if several else ""
        try:
            entries.append(_one_camera(args, rig, picks[camera], outs[camera], trace_path(args.trace, camera, several),
                                       who, f"[{k + 1}/{len(cameras)}] " if several else ""))
        except (InputError, CalibrationFailed) as e:
            reason = f"error: {e}" if isinstance(e, InputError) else f"failed: {e}"
            print(f"calib-app calibrate: {who}{reason}; nothing was written for it", file=sys.stderr)
            failed.append(camera)
            entries.append({"camera": camera, "error": str(e)})
    if args.json:
        print(json.dumps(entries, indent=1, allow_nan=True))
    if failed:
        done = len(cameras) - len(failed)
        print(f"calib-app calibrate: failed for {', '.join(failed)}"
              + (f" ({done} other camera{'s' if done != 1 else ''} written)" if done else ""), file=sys.stderr)
        return 1
    return 0


def _one_camera(args: argparse.Namespace, rig, pick, out: Path, trace: str | None, who: str, step: str) -> dict:
    """Read, calibrate and write one camera; the JSON entry of its result."""
    print(f"{step}{pick.table()}", file=sys.stderr)
    if pick.note:
        print(f"note: {pick.note}", file=sys.stderr)
    rec = read_rig_camera(rig, pick)
    files = to_calibrate.prepare(rec, out, args.init_from_tf, args.init, args.method)
    result, paths = calibrate_inputs(args, (files.clouds, files.images, files.intrinsics, files.init, files.out),
                                     files, str(out), trace)
    print_notes(result, files, who)
    if not args.json:
        print_summary(result, paths, files, who)
    return {"camera": pick.camera, **result.to_json(paths)}
