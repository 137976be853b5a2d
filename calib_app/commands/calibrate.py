"""calib-app calibrate: Estimate T_cam_lidar from one scan and one image with MaFreeI2P pose retrieval."""

from __future__ import annotations

import argparse
import json
import sys

from calib_app.errors import InputError
from calib_app.recordings.options import add_recording_arguments

HELP = 'Estimate T_cam_lidar from a scan and an image (or several of one rig) with MaFreeI2P pose retrieval.'
DESCRIPTION = '''Global retrieval (paper schedule) without --init; 6-DoF fine retrieval (fine schedule) around --init.
--method auto: without --init, learned global retrieval (edge when no checkpoint is found) then the wide edge
search and edge fine retrieval, and beside it the same edge search from the default start (camera looking along
LiDAR +x, LiDAR z up) as if it were a rough guess; the result the edge scorer rates best is kept (the shipped
network registers about a fifth of real test frames). With --init, edge fine retrieval only, then a held-out guard: the
same plan fit on half the image regions (or frames) must improve the other half, or the start (or the start's
translation) is kept and the run says so. Writes the calibration YAML (parent folders
are created); on bad input nothing is written and the exit code is 2; exit 1 when the scores carry no signal
(nothing written). Several --cloud/--image pairs of one rig (same camera and extrinsic) are calibrated together:
one extrinsic scored on all frames, which pins translation far better than one frame; without --init, auto
finds a start on the first frame (the candidate the edge self-score over all frames rates best) and refines it
over all of them.

example (a KITTI object frame; its calib file serves as intrinsics):
  calib-app calibrate --cloud velodyne/000000.bin --image image_2/000000.png --intrinsics calib/000000.txt \\
      --init guess.yaml --method edge --out calib.yaml --trace trace.npz --json
  two frames of one rig:
  calib-app calibrate --cloud a.bin b.bin --image a.png b.png --intrinsics calib.txt --init guess.yaml \\
      --method edge --ego-speed auto --out calib.yaml
  a recording (ROS 1 / ROS 2 bag, KITTI raw drive, nuScenes scene; docs/recordings.md): frames picked and paired,
  clouds moved to their image's time with the bag's /tf odometry; calib.urdf and calib.launch.py written beside:
  calib-app calibrate --bag drive.mcap --init-from-tf --frames 4 --out calib.yaml
  every camera of a rig folder (docs/inputs.md; e.g. one written by calib-app frames), 4 frames each, each cloud
  moved to its image's time by the frame's motion_T_lidar; out/<camera>.yaml (+ .urdf, .launch.py) per camera:
  calib-app calibrate --rig rig/ --init-from-tf --frames 4 --out out/'''


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument('--cloud', nargs='+', metavar='CLOUD',
                   help='point cloud: KITTI .bin, .pcd, .ply, .npy or .npz; several (with as many --image, in the '
                        'same order): frames of one rig calibrated together by the edge scorer (--method edge or '
                        'auto; auto without --init finds the start on the first frame)')
    p.add_argument('--image', nargs='+', metavar='IMAGE', help='camera image (PNG or JPEG), one per '
                                                                              '--cloud')
    p.add_argument('--intrinsics', help='camera_info YAML, OpenCV YAML or KITTI calib file (with a recording: '
                                        'instead of its CameraInfo)')
    init = p.add_mutually_exclusive_group()
    init.add_argument('--init', help='initial T_cam_lidar (calibration YAML, 3x4/4x4 text, KITTI calib)')
    init.add_argument('--init-from-tf', action='store_true',
                      help='with a recording: start from its LiDAR -> camera transform (/tf_static of a bag, the '
                           'calibration files of a KITTI raw drive or nuScenes folder); with --rig: each camera\'s '
                           'stored extrinsic (meta.yaml static_T_cam_lidar, or T_cam_lidar.txt)')
    p.add_argument('--method', default='auto', help='scorer: learned, edge, distance or auto (default auto)')
    p.add_argument('--checkpoint', help='model checkpoint for the learned/distance scorers (default: the shipped '
                                        'static/checkpoints/mafree_small_real.pt when present)')
    p.add_argument('--schedule', help='paper, fine or a schedule YAML file (default: paper without --init, fine '
                                      'with it; with --method auto it sets the fine stage)')
    p.add_argument('--out', required=True, help='calibration YAML to write (.yaml or .yml); with --rig and several '
                                                'cameras a folder, created, with <camera>.yaml (and .urdf, .launch.py) '
                                                'for each')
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
    p.add_argument('--search', choices=['fine', 'wide', 'coupled'], default=None,
                   help='fine (the stages alone) or wide (the edge scorer\'s wide-basin search, about 20x slower, '
                        'just before the edge fine stage: with --init for a rough guess, up to ~10 deg and ~0.5 m '
                        'per axis; with --method auto and no --init, around the global stage\'s result) or coupled '
                        '(with --init: dense grids that bring a guess several degrees and tens of cm off into the '
                        'edge scorer\'s basin; made for several frames, docs/benchmarks-real.md). Default: '
                        'wide for auto without --init, coupled for auto with --init and several frames, else fine')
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
    add_recording_arguments(p, frames_default=4, intrinsics=False, rig=True)


def run(args: argparse.Namespace) -> int:
    from calib_app.calibrate import CalibrationFailed
    from calib_app.commands.calibrate_run import calibrate_inputs, print_notes, print_summary

    if args.rig:
        from calib_app.commands.calibrate_rig import run_rig

        return run_rig(args)
    files = recording_files(args)
    inputs = ((args.cloud, args.image, args.intrinsics, args.init, args.out) if files is None else
              (files.clouds, files.images, files.intrinsics, files.init, files.out))
    try:
        result, paths = calibrate_inputs(args, inputs, files, args.out, args.trace)
    except CalibrationFailed as e:
        print(f'calib-app calibrate: failed: {e}; nothing was written', file=sys.stderr)
        return 1
    print_notes(result, files)
    if args.json:
        print(json.dumps(result.to_json(paths), indent=1, allow_nan=True))
        return 0
    print_summary(result, paths, files)
    return 0


def recording_files(args: argparse.Namespace):
    """With --bag / --kitti-raw / --nuscenes: the recording's picked frames as calibrate's input files
    (recordings.to_calibrate.CalibrateFiles); None for --cloud/--image/--intrinsics."""
    from calib_app.recordings import to_calibrate
    from calib_app.recordings.options import has_recording, read_recording

    if not has_recording(args):
        if args.init_from_tf:
            raise InputError(None, "--init-from-tf needs a recording or a rig folder (--bag, --kitti-raw, --nuscenes "
                                   "or --rig)")
        missing = [f"--{k}" for k in ("cloud", "image", "intrinsics") if not getattr(args, k)]
        if missing:
            raise InputError(None, f"give --cloud, --image and --intrinsics, a recording (--bag, --kitti-raw, "
                                   f"--nuscenes) or a rig folder (--rig); missing {', '.join(missing)}")
        return None
    if args.cloud or args.image:
        raise InputError(None, "give either a recording or --cloud/--image, not both")
    to_calibrate.check_out(args.out)
    return to_calibrate.prepare(read_recording(args), args.out, args.init_from_tf, args.init, args.method)
