"""calib-app eval: Evaluate registration or calibration accuracy on a dataset."""

from __future__ import annotations

import argparse

HELP = 'Evaluate registration or calibration accuracy on a dataset.'
DESCRIPTION = '''RR, RTE, RRE (mean +- std over the successes, 5 m / 10 deg), geodesic RRE, medians over all pairs,
the errors after iterations 1, 3, 5, 7, 9 (the seed's Table 3) and, with --ablation, the rows baseline, +ZOIF, +W2d,
+W3d. The paper protocol runs global retrieval from the protocol's start; calib runs fine retrieval around the
perturbed extrinsic. A per-pair CSV goes to --csv, or beside --json (same name, .csv). Beside them a state file
(same name, .state.npz: the per-pair poses) is rewritten after every pair; --resume continues an interrupted run
from it, or extends a finished one to a larger --limit. Bad input: exit 2.

example (a synthetic set from `calib-app synth`, training-free scorer, calibration protocol):
  calib-app eval --data synth_set --split all --protocol calib --method edge --json eval.json'''


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument('--data', required=True, help='dataset folder in the KITTI Odometry layout')
    p.add_argument('--checkpoint', help='model checkpoint (default: the shipped one when the method needs it)')
    p.add_argument('--method', default='auto', help='learned, edge, distance or auto (as in calibrate; default auto)')
    p.add_argument('--protocol', default='paper', help='paper (global registration) or calib (6-DoF perturbation)')
    p.add_argument('--split', default='test', help='train (sequences 0-8), test (9-10, default) or all')
    p.add_argument('--limit', type=int, help='evaluate at most N pairs')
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
    p.add_argument('--search', choices=['fine', 'wide'], default=None,
                   help='fine or wide: the edge scorer\'s wide-basin search before the edge fine stage (calib '
                        'protocol with edge/auto, or paper protocol with auto; ~20x slower). Default: as calibrate '
                        '(wide for auto under the paper protocol, else fine)')
    p.add_argument('--tail-restarts', type=int, default=None, metavar='N',
                   help='global search (paper protocol): rerun its last levels from N seeded starts near the result '
                        'and average the ends with it (default 6, as calibrate; 0 = off)')
    p.add_argument('--tail-from-level', type=int, default=None, metavar='K',
                   help='the first level those reruns repeat (an index; default 4, as calibrate)')
    p.add_argument('--tail-views', type=int, default=None, metavar='V',
                   help='spread those reruns over V half-feature-pixel views of the image (1, 2 or 4; default as '
                        'calibrate)')
    p.add_argument('--restarts', type=int, default=0, metavar='N',
                   help='after an edge stage, restart the edge plan N times near the result and keep the best-rated '
                        'end, as calibrate --restarts does (default 0 here: the plan alone)')
    p.add_argument('--ablation', action='store_true', help='also report baseline, +ZOIF, +W2d, +W3d')
    p.add_argument('--json', help='write the metrics as JSON here')
    p.add_argument('--csv', help='write the per-pair CSV here (default: beside --json)')
    p.add_argument('--resume', action='store_true',
                   help='continue from the .state.npz beside --json/--csv (same settings; a larger --limit extends it)')
    p.add_argument('--no-progress', action='store_true', help='no progress bar')


def run(args: argparse.Namespace) -> int:
    import sys
    from pathlib import Path

    from calib_app.calibrate import check_output
    from calib_app.errors import InputError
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
                      restarts=args.restarts, tail_restarts=args.tail_restarts,
                      tail_from_level=args.tail_from_level, tail_views=args.tail_views)
    print(format_report(report))
    for p in write_outputs(report, json_path, csv_path):
        print(f'wrote {p}')
    if report.summaries and all(r['failed'] for r in report.rows):
        print('calib-app eval: every pair failed (flat scores)', file=sys.stderr)
        return 1
    return 0
