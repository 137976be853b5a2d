"""calib-app calibrate: Estimate T_cam_lidar from one scan and one image with MaFreeI2P pose retrieval."""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys

import numpy as np

from calib_app.errors import InputError
from calib_app.recordings.options import add_recording_arguments

HELP = 'Estimate T_cam_lidar from a scan and an image (or several of one rig) with MaFreeI2P pose retrieval.'
DESCRIPTION = '''Global retrieval (paper schedule) without --init; 6-DoF fine retrieval (fine schedule) around --init.
--method auto: without --init, learned global retrieval (edge when no checkpoint is found) then the wide edge
search and edge fine retrieval, and beside it the same edge search from the default start (camera looking along
LiDAR +x, LiDAR z up) as if it were a rough guess; the result the edge scorer rates best is kept (the shipped
network is trained on synthetic scenes only). With --init, edge fine retrieval only, then a held-out guard: the
same plan fit on half the image regions (or frames) must improve the other half, or the start (or the start's
translation) is kept and the run says so. Writes the calibration YAML (parent folders
are created); on bad input nothing is written and the exit code is 2; exit 1 when the scores carry no signal
(nothing written). Several --cloud/--image pairs of one rig (same camera and extrinsic) are calibrated together:
one extrinsic scored on all frames, which pins translation far better than one frame.

example (a KITTI object frame; its calib file serves as intrinsics):
  calib-app calibrate --cloud velodyne/000000.bin --image image_2/000000.png --intrinsics calib/000000.txt \\
      --init guess.yaml --method edge --out calib.yaml --trace trace.npz --json
  two frames of one rig:
  calib-app calibrate --cloud a.bin b.bin --image a.png b.png --intrinsics calib.txt --init guess.yaml \\
      --method edge --ego-speed auto --out calib.yaml
  a recording (ROS 1 / ROS 2 bag, KITTI raw drive, nuScenes scene; docs/recordings.md): frames picked and paired,
  clouds moved to their image's time with the bag's /tf odometry; calib.urdf and calib.launch.py written beside:
  calib-app calibrate --bag drive.mcap --init-from-tf --frames 4 --out calib.yaml'''


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument('--cloud', nargs='+', metavar='CLOUD',
                   help='point cloud: KITTI .bin, .pcd, .ply, .npy or .npz; several (with as many --image, in the '
                        'same order): frames of one rig calibrated together by the edge scorer (--method edge, or '
                        'auto with --init)')
    p.add_argument('--image', nargs='+', metavar='IMAGE', help='camera image (PNG or JPEG), one per '
                                                                              '--cloud')
    p.add_argument('--intrinsics', help='camera_info YAML, OpenCV YAML or KITTI calib file (with a recording: '
                                        'instead of its CameraInfo)')
    init = p.add_mutually_exclusive_group()
    init.add_argument('--init', help='initial T_cam_lidar (calibration YAML, 3x4/4x4 text, KITTI calib)')
    init.add_argument('--init-from-tf', action='store_true',
                      help='with a recording: start from its LiDAR -> camera transform (/tf_static of a bag, the '
                           'calibration files of a KITTI raw drive or nuScenes folder)')
    p.add_argument('--method', default='auto', help='scorer: learned, edge, distance or auto (default auto)')
    p.add_argument('--checkpoint', help='model checkpoint for the learned/distance scorers (default: the shipped '
                                        'static/checkpoints/mafree_small_synth.pt when present)')
    p.add_argument('--schedule', help='paper, fine or a schedule YAML file (default: paper without --init, fine '
                                      'with it; with --method auto it sets the fine stage)')
    p.add_argument('--out', required=True, help='calibration YAML to write (.yaml or .yml)')
    p.add_argument('--trace', help='also write the trace (.npz plus a .json summary beside it; with two stages both '
                                   'are in one trace, iterations chained)')
    p.add_argument('--json', action='store_true', help='print the result as JSON on stdout')
    p.add_argument('--hypotheses', type=int, default=3, metavar='K',
                   help='global search (no --init): follow the K best distinct first-iteration candidates to the end '
                        'and keep the best-scoring path (default 3, about 3x the time; 1 = the seed\'s single path)')
    p.add_argument('--tail-restarts', type=int, default=6, metavar='N',
                   help='global search (no --init): rerun its last levels from N seeded starts near its result and '
                        'average the ends with it (default 6, about 2x the global stage\'s time; 0 = off)')
    p.add_argument('--tail-from-level', type=int, default=None, metavar='K',
                   help='the first level those reruns repeat (an index; default 4: the paper schedule\'s last five '
                        'levels, from +-1.41 m / +-8 deg)')
    p.add_argument('--tail-views', type=int, default=None, metavar='V',
                   help='spread those reruns over V views of the network\'s image shifted by half a feature pixel '
                        '(1, 2 or 4; one more backbone pass per view; default 2; 1 = the image alone)')
    p.add_argument('--search', choices=['fine', 'wide'], default=None,
                   help='fine (the stages alone) or wide (the edge scorer\'s wide-basin search, about 20x slower, '
                        'just before the edge fine stage: with --init for a rough guess, up to ~10 deg and ~0.5 m '
                        'per axis; with --method auto and no --init, around the global stage\'s result). Default: '
                        'wide for auto without --init, else fine')
    p.add_argument('--ego-speed', default='0', metavar='auto|M_PER_S[,M_PER_S...]',
                   help='forward speed of the rig while the LiDAR swept, to de-skew the cloud: 0 = static (default), '
                        'a speed in m/s, one per frame comma-separated (9,7.5 for two --cloud/--image pairs), or auto '
                        '(try 0, 3, 6, 9, 12 m/s for every frame and keep the best-scoring result; 5x slower)')
    p.add_argument('--restarts', type=int, default=8, metavar='N',
                   help='after an edge stage, restart the edge plan N times near the result, keep the best-rated of '
                        'the result and the restarts (if it passes the guard against the start), and report how far '
                        'the restarts scatter per camera axis (JSON and YAML "repeatability"; a note when an axis is '
                        'loose, i.e. the frames do not pin it); 0 = off (default 8: 2-5 s on a KITTI frame)')
    p.add_argument('--guard-steps', type=int, default=1, metavar='N',
                   help='with --init: the held-out guard (the edge plan fit on half the image regions or frames must '
                        'improve the other half, or the start is kept; JSON/YAML "evidence", with per-axis '
                        'uncertainty); N > 1 runs the plan again from each supported move, up to N moves (a guess '
                        'beyond the plan\'s reach, e.g. 5 deg with 10 frames); 0 = off (default 1)')
    p.add_argument('--sweep-hz', type=float, default=10.0, help='LiDAR sweep rate for --ego-speed (default 10)')
    p.add_argument('--spin', choices=['cw', 'ccw'], default='cw',
                   help='LiDAR spin seen from above for --ego-speed (default cw: Velodyne)')
    add_recording_arguments(p, frames_default=4, intrinsics=False)


def evidence_config(steps: int):
    """The EvidenceConfig of --guard-steps (None for 0); InputError for a negative count."""
    from calib_app.edges.evidence import EvidenceConfig

    if steps < 0:
        raise InputError(None, f"--guard-steps must be >= 0, got {steps}")
    return None if steps == 0 else EvidenceConfig(steps=steps)


def run(args: argparse.Namespace) -> int:
    from calib_app.calibrate import CalibrationFailed, run_calibrate
    from calib_app.geometry.se3 import invert, rotation_angle
    from calib_app.recordings import to_calibrate

    files = recording_files(args)
    cloud, image, intrinsics, init, out = ((args.cloud, args.image, args.intrinsics, args.init, args.out)
                                           if files is None else
                                           (files.clouds, files.images, files.intrinsics, files.init, files.out))

    bar = None
    if sys.stderr.isatty():
        from tqdm import tqdm

        bar = tqdm(total=0, desc='retrieve', unit='it', file=sys.stderr, leave=False)

    def progress(done: int, total: int) -> None:
        if bar is not None:
            bar.total = total
            bar.n = done
            bar.refresh()

    try:
        job = dataclasses.replace(job_from_args(args), init=init)
        result, paths = run_calibrate(cloud, image, intrinsics, out, job, progress=progress)
        if files is not None:
            paths = to_calibrate.finish(files, args.out, paths, args.init_from_tf)
    except CalibrationFailed as e:
        print(f'calib-app calibrate: failed: {e}; nothing was written', file=sys.stderr)
        return 1
    finally:
        if bar is not None:
            bar.close()
        if files is not None:
            files.cleanup()
    if files is not None and files.note:
        print(f'calib-app calibrate: note: {files.note}', file=sys.stderr)
    if result.reverted and result.guard_note:
        print(f'calib-app calibrate: warning: {result.guard_note}', file=sys.stderr)
    elif result.reverted:
        ref = "the global stage's result" if result.T_guard is not None else "the start"
        kept = ref if result.T_guard is not None else "the starting T_cam_lidar"
        print(f'calib-app calibrate: warning: the result scored below {ref} ({result.found_score:.6g} vs '
              f'{result.start_score:.6g} by its own scorer); kept {kept}', file=sys.stderr)
    if result.start_choice:
        c, sc = result.start_choice, result.start_choice["edge_self_scores"]
        kept = "the global stage's" if c["kept"] == "global" else "the default start's (camera along LiDAR +x)"
        print(f'calib-app calibrate: note: without --init, kept {kept} path (edge self-scores: global stage '
              f'{sc["global"]:.3f}, default start {sc["start"]:.3f})', file=sys.stderr)
    if result.heading_choice and result.heading_choice["kept"] == "turned":
        sc = result.heading_choice["edge_self_scores"]
        print(f'calib-app calibrate: note: the global stage ended with the camera looking the wrong way; kept the '
              f'camera turned round (edge self-scores {sc["turned"]:.3f} against {sc["found"]:.3f})', file=sys.stderr)
    if result.note:
        print(f'calib-app calibrate: note: {result.note}', file=sys.stderr)
    spread = uncertainty_text((result.evidence or {}).get('uncertainty'))
    if spread:
        print(f'calib-app calibrate: note: {spread}', file=sys.stderr)
    if args.json:
        print(json.dumps(result.to_json(paths), indent=1, allow_nan=True))
        return 0
    D = invert(result.T_start) @ result.T_cam_lidar
    moved_deg = float(np.degrees(rotation_angle(D[:3, :3])))
    moved_m = float(np.linalg.norm(D[:3, 3]))
    stages = ', '.join(f"{s['scorer']} {s['schedule']} ({s['iterations'][1] - s['iterations'][0]} it)"
                       for s in result.stage_summary())
    print(f'wrote {paths["out"]}: {result.method}, score {result.score:.6g} (start {result.start_score:.6g}), '
          f'{stages}, {result.timings["total_s"]:.1f} s; moved {moved_deg:.3f} deg, {moved_m:.4f} m from the start'
          + (' (reverted to the start)' if result.reverted else '')
          + deskew_text(result.ego_speed_mps))
    if paths['trace']:
        print(f'wrote {paths["trace"]} and {paths["trace_json"]}')
    if files is not None:
        print(f'wrote {paths["urdf"]} and {paths["launch"]} ({files.recording.lidar_frame} -> '
              f'{files.recording.camera_frame})')
    return 0


def recording_files(args: argparse.Namespace):
    """With --bag / --kitti-raw / --nuscenes: the recording's picked frames as calibrate's input files
    (recordings.to_calibrate.CalibrateFiles); None for --cloud/--image/--intrinsics."""
    from calib_app.recordings import to_calibrate
    from calib_app.recordings.options import has_recording, read_recording

    if not has_recording(args):
        if args.init_from_tf:
            raise InputError(None, "--init-from-tf needs a recording (--bag, --kitti-raw or --nuscenes)")
        missing = [f"--{k}" for k in ("cloud", "image", "intrinsics") if not getattr(args, k)]
        if missing:
            raise InputError(None, f"give --cloud, --image and --intrinsics, or a recording (--bag, --kitti-raw, "
                                   f"--nuscenes); missing {', '.join(missing)}")
        return None
    if args.cloud or args.image:
        raise InputError(None, "give either a recording or --cloud/--image, not both")
    to_calibrate.check_out(args.out)
    return to_calibrate.prepare(read_recording(args), args.out, args.init_from_tf, args.init, args.method)


def uncertainty_text(unc: dict | None) -> str:
    """One line of the evidence's per-axis standard deviations ('' when there is none)."""
    if not unc or unc.get("rot_deg") is None:
        return ""

    def fmt(v, scale, unit):
        return "not pinned" if v is None else f"{scale * v:.2f} {unit}"

    r = ", ".join(f"r{a} {fmt(v, 1.0, 'deg')}" for a, v in zip("xyz", unc["rot_deg"]))
    t = ", ".join(f"t{a} {fmt(v, 100.0, 'cm')}" for a, v in zip("xyz", unc["trans_m"]))
    return (f"per-axis standard deviation over {unc['units']} image regions/frames (camera axes; the spread of "
            f"the data, not a bound on the objective's bias): {r}; {t}")


def deskew_text(speed) -> str:
    """'; cloud de-skewed for 9 m/s' (per frame: 'clouds de-skewed for 9, 0 m/s'); '' for a static rig."""
    if isinstance(speed, (list, tuple)):
        return f"; clouds de-skewed for {', '.join(f'{v:g}' for v in speed)} m/s" if any(speed) else ""
    return f"; cloud de-skewed for {speed:g} m/s" if speed else ""


def job_from_args(args: argparse.Namespace):
    """The CalibrateJob of calibrate's parsed arguments."""
    from calib_app.calibrate import GLOBAL_TAIL_VIEWS, CalibrateConfig, CalibrateJob, TailSettings

    tail = TailSettings(restarts=args.tail_restarts, from_level=args.tail_from_level,
                        views=GLOBAL_TAIL_VIEWS if args.tail_views is None else args.tail_views)
    config = CalibrateConfig(method=args.method, schedule=args.schedule, search=args.search,
                             hypotheses=args.hypotheses, tail=tail)
    return CalibrateJob(init=args.init, checkpoint=args.checkpoint, trace=args.trace, ego_speed=args.ego_speed,
                        sweep_hz=args.sweep_hz, clockwise=args.spin == 'cw', restarts=args.restarts, config=config,
                        evidence=evidence_config(args.guard_steps))
