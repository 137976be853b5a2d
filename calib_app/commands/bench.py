"""calib-app bench: Benchmark retrieval latency, throughput and memory against a GEMM bound."""

from __future__ import annotations

import argparse
import importlib
import json
import sys
from pathlib import Path

from calib_app.errors import InputError

HELP = 'Benchmark retrieval latency, throughput and memory against a GEMM bound.'
DESCRIPTION = '''Per-iteration latency (projection + scatter, scoring), candidates/s, peak memory, scaling with points
and candidates, and a same-run GEMM for the FLOP/s bound.

The paper-size case: 40960 points of a synthetic 64-beam scan, a 512x160 image (features 128x40, f=32), the paper
schedule (9 iterations x 729 candidates), and a random-weight 10-conv similarity net (or --model MODULE:FACTORY,
called as FACTORY(in_channels) -> nn.Module). Takes about a minute; --quick skips the scaling runs.

--app times the app instead: nudge -> redrawn overlay (server time) on a demo session, the same while a Run is going,
nudge -> the redrawn full-size Overlay view at 1920x1200 (the demo frame and a real rig: --rig, default
../shared/data/real/opencalib_64beam), and the first render of `calib-app demo` in headless Chromium (when playwright
and Chromium are installed). --app --overlay-view times only the Overlay view.

--calibrate PLANS also times calibrate without an initial guess (method auto) on the simulator's demo frames or, with
--calibrate-data, on the test frames of rig folders (their time split): plans default (calibrate's defaults),
fast (the global stage, then the edge fine stage alone) and global (the learned global stage alone).
  calib-app bench --quick --threads 2 --calibrate fast,default --calibrate-data ../shared/data/real'''


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument('--app', action='store_true', help='time the app (nudge -> overlay, first render) instead')
    p.add_argument('--small', action='store_true', help='with --app: the small demo scene')
    p.add_argument('--nudges', type=int, default=30, help='with --app: nudges to time (default 30)')
    p.add_argument('--no-browser', action='store_true', help='with --app: skip the headless-Chromium first render')
    p.add_argument('--overlay-view', action='store_true',
                   help='with --app: only nudge -> redrawn full-size Overlay view (the demo frame and a real rig)')
    p.add_argument('--rig', metavar='DIR', help='with --app: the real rig whose first frame the Overlay view is timed '
                                                'on (default ../shared/data/real/opencalib_64beam when there)')
    p.add_argument('--json', metavar='OUT', help='write the results as JSON here')
    p.add_argument('--quick', action='store_true', help='skip the scaling runs')
    p.add_argument('--threads', type=int, help='torch threads (default: all cores)')
    p.add_argument('--workers', type=int, help='chunk worker threads (default: the torch thread count)')
    p.add_argument('--points', type=int, default=40960, help='points in the paper-size case (default 40960)')
    p.add_argument('--f', type=int, default=32, help='feature dimension f (default 32)')
    p.add_argument('--model', metavar='MODULE:FACTORY', help='similarity net to time instead of the bench one')
    p.add_argument('--correlation', action='store_true',
                   help='units with the F2d . F~3d channel (as F_s built with fs_correlation)')
    p.add_argument('--calibrate', metavar='PLANS',
                   help='also time no-guess calibrate with these plans (comma-separated: default, fast, global)')
    p.add_argument('--calibrate-data', metavar='DIR', help='rig folders whose test frames --calibrate runs on '
                                                           '(default: the simulator\'s demo frames)')
    p.add_argument('--calibrate-frames', type=int, default=1, metavar='N',
                   help='demo seeds 0..N-1, or N test frames per rig camera (default 1)')
    p.add_argument('--calibrate-cameras', nargs='+', metavar='CAMERA', help='only these rig cameras (folder names)')
    p.add_argument('--checkpoint', help='--calibrate: the network checkpoint (default: the shipped one)')
    p.add_argument('--repeats', type=int, default=3,
                   help='paper-size retrievals to run; the fastest is reported with the median (default 3)')


def _load_model(spec: str, in_channels: int):
    module_name, _, attr = spec.partition(':')
    if not module_name or not attr:
        raise InputError(spec, 'expected --model MODULE:FACTORY')
    try:
        factory = getattr(importlib.import_module(module_name), attr)
    except (ImportError, AttributeError) as e:
        raise InputError(spec, f'cannot load the model factory ({e})') from None
    return factory(in_channels)


def run_app(args: argparse.Namespace) -> int:
    """calib-app bench --app: the app's timings as JSON on stdout (and in --json)."""
    from calib_app.app.bench import benchmark_app, benchmark_overlay_view

    if args.nudges < 1:
        raise InputError('--nudges', f'must be >= 1, got {args.nudges}')
    if args.rig is not None and not Path(args.rig).is_dir():
        raise InputError(args.rig, 'no such rig folder')
    if args.rig is not None and not args.overlay_view:
        raise InputError('--rig', 'applies to --app --overlay-view')
    if args.overlay_view:
        res = benchmark_overlay_view(small=args.small, n_nudges=args.nudges, rig=args.rig)
    else:
        res = benchmark_app(small=args.small, n_nudges=args.nudges, browser=not args.no_browser)
    print(json.dumps(res, indent=1))
    if args.json:
        from calib_app.bench import write_json

        write_json(res, args.json)
        print(f'wrote {args.json}', file=sys.stderr)
    return 0


def run(args: argparse.Namespace) -> int:
    if args.app:
        return run_app(args)
    for name in ('overlay_view', 'rig'):
        if getattr(args, name):
            raise InputError(f'--{name.replace("_", "-")}', 'applies to --app')
    if args.points < 100:
        raise InputError('--points', f'must be >= 100, got {args.points}')
    if args.f < 1:
        raise InputError('--f', f'must be >= 1, got {args.f}')
    for name in ('threads', 'workers', 'repeats'):
        v = getattr(args, name)
        if v is not None and v < 1:
            raise InputError(f'--{name}', f'must be >= 1, got {v}')
    from calib_app.bench import BenchConfig, format_report, run_bench, write_json
    from calib_app.bench_calibrate import CalibrateBenchConfig, format_calibrate_report, run_calibrate_bench

    calib = None
    if args.calibrate is not None:
        if args.calibrate_data is not None and not Path(args.calibrate_data).is_dir():
            raise InputError(args.calibrate_data, 'no such folder (--calibrate-data)')
        calib = CalibrateBenchConfig(plans=tuple(x for x in args.calibrate.split(',') if x), data=args.calibrate_data,
                                     frames=args.calibrate_frames, checkpoint=args.checkpoint,
                                     cameras=tuple(args.calibrate_cameras) if args.calibrate_cameras else None)
        calib.check()

    similarity = _load_model(args.model, 2 * args.f + 2 + int(args.correlation)) if args.model else None
    kwargs = {}
    if args.quick:
        kwargs.update(scaling_points=(), scaling_candidates=())
    config = BenchConfig(n_points=args.points, f=args.f, similarity=similarity, model_name=args.model,
                         threads=args.threads, workers=args.workers, repeats=args.repeats,
                         correlation=args.correlation, **kwargs)
    res = run_bench(config, log=lambda s: print(f'bench: {s}', file=sys.stderr))
    res['arguments'] = {k: getattr(args, k) for k in ('quick', 'threads', 'workers', 'points', 'f', 'model', 'repeats',
                                                    'correlation', 'calibrate', 'calibrate_data', 'calibrate_frames',
                                                    'calibrate_cameras', 'checkpoint')}
    print(format_report(res))
    if calib is not None:
        res['calibrate'] = run_calibrate_bench(calib, log=lambda s: print(f'bench: {s}', file=sys.stderr))
        print(format_calibrate_report(res['calibrate']))
    if args.json:
        write_json(res, args.json)
        print(f'wrote {args.json}', file=sys.stderr)
    return 0
