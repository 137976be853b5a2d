"""calib-app eval: Evaluate registration or calibration accuracy on a dataset."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from calib_app.errors import InputError

HELP = 'Evaluate registration or calibration accuracy on a dataset.'
DESCRIPTION = '''RR, RTE, RRE (mean +- std over the successes, 5 m / 10 deg), geodesic RRE, medians over all pairs,
the errors after iterations 1, 3, 5, 7, 9 (the seed's Table 3) and, with --ablation, the rows baseline, +ZOIF, +W2d,
+W3d. The paper protocol runs global retrieval from the protocol's start; calib runs fine retrieval around the
perturbed extrinsic. A per-pair CSV goes to --csv, or beside --json (same name, .csv). Beside them a state file
(same name, .state.npz: the per-pair poses) is rewritten after every pair; --resume continues an interrupted run
from it, or extends a finished one to a larger --limit. Bad input: exit 2.

example (a synthetic set from `calib-app synth`, training-free scorer, calibration protocol):
  calib-app eval --data synth_set --split all --protocol calib --method edge --json eval.json

The calibration benchmark: --protocol calib on rig folders (FRAME/cloud.*, FRAME/CAMERA/{image.*,
camera_info.yaml,T_cam_lidar.txt,meta.yaml}; docs/inputs.md), KITTI object-layout folders or --synth N demo
frames runs calibrate's own function (as calibrate --init) per rig and camera from seeded starts at each --levels
DEG,CM (uniform per axis in the camera frame), on windows of --frames N consecutive frames calibrated together (the
cloud moved by meta.yaml's motion_T_lidar first), and tabulates median / p90 / worst errors, per-axis errors, runs
that ended worse than their start and seconds per calibration; --out DIR gets calib_bench.{json,csv,md}.
  calib-app eval --protocol calib --data ../shared/data/real --frames 1 --limit 3 --seeds 3 --levels 2,10 \\
      --out bench_single'''


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument('--data', help='dataset folder: KITTI Odometry layout (paper/calib protocols), or for the calib '
                                  'benchmark a rig folder, a folder of rigs or KITTI object-layout folders')
    p.add_argument('--checkpoint', help='model checkpoint (default: the shipped one when the method needs it)')
    p.add_argument('--method', default='auto', help='learned, edge, distance or auto (as in calibrate; default auto)')
    p.add_argument('--protocol', default='paper', help='paper (global registration) or calib (6-DoF perturbation)')
    p.add_argument('--split', default='test', help='train (sequences 0-8), test (9-10, default) or all')
    p.add_argument('--limit', type=int, help='evaluate at most N pairs (calibration benchmark: at most N windows '
                                                'per camera, spread evenly over its frames)')
    p.add_argument('--iterations', type=int, help='run only the first K iterations of every stage')
    p.add_argument('--schedule', help='replace the schedule (paper, fine or a YAML file; auto: its fine stage)')
    p.add_argument('--size', help='protocol size: paper or small (default: the checkpoint\'s, else paper)')
    p.add_argument('--rotation-deg', type=float, help='calib protocol: per-axis rotation bound (default 10)')
    p.add_argument('--translation-m', type=float, help='calib protocol: per-axis translation bound (default 0.5)')
    p.add_argument('--seed', type=int, default=0, help='seed of the protocol\'s test transforms (default 0)')
    p.add_argument('--hypotheses', type=int, default=3, metavar='K',
                   help='global search (paper protocol): follow the K best distinct first-iteration candidates to the '
                        'end and keep the best-scoring path (default 3, about 3x the time; 1 = the seed\'s single '
                        'path)')
    p.add_argument('--search', choices=['fine', 'wide', 'coupled'], default=None,
                   help='fine or wide: the edge scorer\'s wide-basin search before the edge fine stage (calib '
                        'protocol with edge/auto, or paper protocol with auto; ~20x slower), or coupled (calib '
                        'protocol: the coupled search before the edge fine stage; calibrate\'s default for auto '
                        'with several frames). Default: as calibrate '
                        '(wide for auto under the paper protocol, else fine)')
    p.add_argument('--tail-restarts', type=int, default=None, metavar='N',
                   help='global search (paper protocol): rerun its last levels from N seeded starts near the result '
                        'and average the ends with it (default 6, as calibrate; 0 = off)')
    p.add_argument('--tail-from-level', type=int, default=None, metavar='K',
                   help='the first level those reruns repeat (an index; default 4, as calibrate)')
    p.add_argument('--tail-views', type=int, default=None, metavar='V',
                   help='spread those reruns over V half-feature-pixel views of the image (1, 2 or 4; default as '
                        'calibrate)')
    p.add_argument('--restarts', type=int, default=None, metavar='N',
                   help='after an edge stage, restart the edge plan N times near the result and keep the best-rated '
                        'end, as calibrate --restarts does (default 0 for KITTI Odometry-layout data: the plan alone; '
                        'calibrate\'s 8 for the calibration benchmark)')
    p.add_argument('--ablation', action='store_true', help='also report baseline, +ZOIF, +W2d, +W3d')
    p.add_argument('--json', help='write the metrics as JSON here')
    p.add_argument('--csv', help='write the per-pair CSV here (default: beside --json)')
    p.add_argument('--resume', action='store_true',
                   help='continue from the .state.npz beside --json/--csv (same settings; a larger --limit extends it)')
    p.add_argument('--no-progress', action='store_true', help='no progress bar')
    b = p.add_argument_group('calibration benchmark (--protocol calib on rig folders, KITTI object folders, --synth)')
    b.add_argument('--synth', type=int, metavar='N', help='use the simulator\'s demo frames with seeds 0..N-1 '
                                                          '(instead of --data)')
    b.add_argument('--lidar', default='hdl64', help='with --synth: the simulated LiDAR (hdl64, vlp32, os128)')
    b.add_argument('--rigs', nargs='+', metavar='RIG',
                   help='only these rigs (rig.yaml\'s rig: name, else the folder name)')
    b.add_argument('--cameras', nargs='+', metavar='CAMERA', help='only these cameras (folder names)')
    b.add_argument('--frames', type=int, default=1, metavar='N',
                   help='frames calibrated together per run: N consecutive frames of one camera (default 1)')
    b.add_argument('--spread', action='store_true',
                   help='instead of consecutive windows: one window per camera of --frames N frames spread evenly '
                        'over its frames that share one calibration, as calibrate --rig --frames N picks them')
    b.add_argument('--no-guess', action='store_true',
                   help='calibrate without --init instead (one run per window; --levels and --seeds do not apply; '
                        'several frames: the start found on the first frame, then all of them)')
    b.add_argument('--levels', nargs='+', metavar='DEG,CM',
                   help='start errors, uniform per axis (default: 2,10 5,25)')
    b.add_argument('--seeds', type=int, default=3, metavar='K', help='starts per window and level (default 3; '
                                                                     'seeds --seed .. --seed+K-1)')
    b.add_argument('--ego-speed', default='0', help='as calibrate --ego-speed (default 0)')
    b.add_argument('--sweep-hz', type=float, default=10.0, help='as calibrate --sweep-hz (default 10)')
    b.add_argument('--spin', choices=['cw', 'ccw'], default='cw', help='as calibrate --spin (default cw)')
    b.add_argument('--no-refine', action='store_true', help='skip the point-to-line refinement after the edge stage')
    b.add_argument('--guard-steps', type=int, default=1, metavar='N',
                   help='as calibrate --guard-steps: the held-out guard (default 1; 0 = off, the plan alone)')
    b.add_argument('--order', choices=['file', 'firing', 'firing-no-ring'], default='file',
                   help='store each scan as read (default), or as ROS drivers do: column by column with a ring field '
                        '(firing) or without (firing-no-ring)')
    b.add_argument('--rings-every', type=int, default=1, metavar='K',
                   help='keep every K-th laser ring (a sparser LiDAR on the same scene; default 1 = all)')
    b.add_argument('--out', help='folder for calib_bench.json, .csv and .md (rewritten after every run)')


def run(args: argparse.Namespace) -> int:
    from calib_app.eval_calib import is_bench_data

    if args.synth is not None and args.data is not None:
        raise InputError(None, 'give --data or --synth, not both')
    if args.protocol == 'calib' and (args.synth is not None or is_bench_data(args.data)):
        return run_bench(args)
    if args.data is None:
        raise InputError(None, '--data is required (or --synth N with --protocol calib)')
    return run_pairs(args)


def run_bench(args: argparse.Namespace) -> int:
    """The calibration benchmark on rig folders, KITTI object folders or --synth frames."""
    from calib_app.eval_calib import (
        BenchConfig,
        bench_sources,
        format_spread,
        format_tables,
        parse_levels,
        select_sources,
        write_report,
    )
    from calib_app.eval_calib import run_bench as bench

    config = BenchConfig(levels=parse_levels(args.levels), seeds=args.seeds, first_seed=args.seed,
                         n_frames=args.frames, windows=args.limit, spread=args.spread,
                         rigs=tuple(args.rigs) if args.rigs else None,
                         cameras=tuple(args.cameras) if args.cameras else None, method=args.method,
                         checkpoint=args.checkpoint, schedule=args.schedule, search=args.search,
                         restarts=8 if args.restarts is None else args.restarts, ego_speed=args.ego_speed,
                         sweep_hz=args.sweep_hz, clockwise=args.spin == 'cw', refine=not args.no_refine,
                         order=args.order, rings_every=args.rings_every, guard_steps=args.guard_steps,
                         no_guess=args.no_guess)
    sources = select_sources(bench_sources(args.data, args.synth, args.lidar), config.rigs, config.cameras)
    save = None if args.out is None else (lambda rep: write_report(rep, args.out))
    report = bench(sources, config, progress=not args.no_progress, on_run=save)
    print(format_tables(report))
    if any('spread' in r for r in report.runs):
        print(format_spread(report))
    print(f"{len(report.runs)} runs in {report.settings['seconds']:.0f} s")
    if args.out is not None:
        for p in write_report(report, args.out):
            print(f'wrote {p}')
    crashed = [r for r in report.runs if r.get('crashed')]
    for r in crashed:
        print(f"calib-app eval: error: {r['rig']}/{r['camera']} frames {r['frames']} seed {r['seed']}: {r['error']}",
              file=sys.stderr)
    return 1 if crashed else 0


def run_pairs(args: argparse.Namespace) -> int:
    """The paper / calib protocols on a KITTI Odometry-layout dataset."""
    from calib_app.calibrate import check_output
    from calib_app.evaluate import evaluate, format_report, write_outputs

    json_path = None if args.json is None else check_output(args.json, ('.json',), '--json')
    csv_path = None if args.csv is None else check_output(args.csv, ('.csv',), '--csv')
    if csv_path is None and json_path is not None:
        csv_path = json_path.with_suffix('.csv')
    if json_path is not None and csv_path is not None and Path(json_path).resolve() == Path(csv_path).resolve():
        raise InputError(csv_path, '--csv and --json must differ')
    state = None if csv_path is None else Path(csv_path).with_suffix('.state.npz')
    if args.resume and state is None:
        raise InputError(None, '--resume needs --json or --csv: the run state is kept beside them')
    if state is not None and state.is_file() and not args.resume:
        print(f'calib-app eval: note: starting afresh; {state} (an earlier run) will be replaced (--resume '
              'continues it)', file=sys.stderr)
    report = evaluate(args.data, method=args.method, checkpoint=args.checkpoint, protocol=args.protocol,
                      split=args.split, limit=args.limit, iterations=args.iterations, ablation=args.ablation,
                      size=args.size, schedule=args.schedule, rotation_deg=args.rotation_deg,
                      translation_m=args.translation_m, seed=args.seed, progress=not args.no_progress,
                      search=args.search, hypotheses=args.hypotheses, state=state, resume=args.resume,
                      restarts=0 if args.restarts is None else args.restarts, tail_restarts=args.tail_restarts,
                      tail_from_level=args.tail_from_level, tail_views=args.tail_views)
    print(format_report(report))
    for p in write_outputs(report, json_path, csv_path):
        print(f'wrote {p}')
    if report.summaries and all(r['failed'] for r in report.rows):
        print('calib-app eval: every pair failed (flat scores)', file=sys.stderr)
        return 1
    return 0
