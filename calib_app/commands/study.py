"""calib-app study: the objective study on the real rigs, and its tables."""

from __future__ import annotations

import argparse
import dataclasses
import sys
from pathlib import Path

from calib_app.errors import InputError

HELP = 'Studies on the real rigs: is the reference the best pose nearby for each candidate objective?'
DESCRIPTION = '''Measures where candidate objectives (edge alignment at several widths, NID of intensity, oriented
gradients, their sums) have their optimum near the reference calibration of real frames, and how far compass
searches from seeded starts end (docs/objective-study.md). One JSON line per measurement is appended to --out as it
is made; a rerun with the same --out skips what the file already holds, so an interrupted study resumes.
`study summarise` prints the markdown tables of the docs. Bad input: exit 2, one line.

examples:
  calib-app study objectives --data ../shared/data/real --mode single --out single.jsonl
  calib-app study summarise single single.jsonl
  calib-app study objectives --mode multi --frames 10 --objectives edge4px grad nid edge_rel2 --out multi.jsonl
  calib-app study objectives --mode multi --no-motion --rigs nusc --objectives edge4px nid --out multi.jsonl
  calib-app study summarise multi multi.jsonl'''

DEFAULT_DATA = Path('..') / 'shared' / 'data' / 'real'
MODES = ('single', 'multi')


def add_arguments(p: argparse.ArgumentParser) -> None:
    sub = p.add_subparsers(dest='study', metavar='STUDY')
    o = sub.add_parser('objectives', help='measure the candidate objectives on the real rigs (appends to --out)',
                       description='Measure the candidate objectives near the reference of real frames; one JSON '
                                   'line per measurement appended to --out, resumable.')
    o.add_argument('--data', default=str(DEFAULT_DATA), metavar='DIR',
                   help='the folder of the real rigs (default ../shared/data/real)')
    o.add_argument('--mode', metavar='single|multi',
                   help='single: each frame on its own; multi: the mean over frames of one camera')
    o.add_argument('--objectives', nargs='+', metavar='NAME',
                   help='edge4px edge_rel edge_rel2 nid grad edge+nid edge+grad (default: all for single; '
                        'edge4px grad nid edge_rel2 for multi)')
    o.add_argument('--frames', type=int, metavar='N', help='multi: frames per camera, spread evenly (default 10)')
    o.add_argument('--no-motion', action='store_true',
                   help='multi: score every frame at the static extrinsic, without the scan-to-image motion')
    o.add_argument('--rigs', nargs='+', metavar='RIG', help='only these rigs (kitti, nuscenes or nusc, opencalib or '
                                                            'ocalib, tri; or a rig folder name)')
    o.add_argument('--cameras', nargs='+', metavar='CAMERA', help='only these cameras (folder names)')
    o.add_argument('--out', metavar='FILE.jsonl', help='the JSON-lines file to append to (resumed when it exists)')
    s = sub.add_parser('summarise', help='print the markdown tables of a study file',
                       description='Print the markdown table of the docs from the study\'s JSON-lines files.')
    s.add_argument('mode', metavar='single|multi', help='which study the files hold')
    s.add_argument('files', nargs='+', metavar='FILE.jsonl', help='the files written by study objectives')


def run(args: argparse.Namespace) -> int:
    if args.study == 'objectives':
        return run_objectives(args)
    if args.study == 'summarise':
        return run_summarise(args)
    raise InputError(None, 'give a study: objectives or summarise (calib-app study --help)')


def run_objectives(args: argparse.Namespace) -> int:
    """Check every input, then measure and append, one line per measurement."""
    from calib_app.io.paths import check_output

    mode = _mode(args.mode, '--mode')
    if args.out is None:
        raise InputError(None, '--out FILE.jsonl is required')
    out = check_output(args.out, ('.jsonl',), '--out')
    data = Path(args.data)
    if not data.is_dir():
        raise InputError(data, 'no such folder (give the real rigs with --data, e.g. ../shared/data/real)')
    if mode == 'single' and (args.frames is not None or args.no_motion):
        raise InputError(None, '--frames and --no-motion are for --mode multi')
    if args.frames is not None and args.frames < 1:
        raise InputError(None, f'--frames must be at least 1, got {args.frames}')
    from calib_app.studies.objectives import OBJECTIVES
    from calib_app.studies.records import append_record, completed, read_records

    names = args.objectives or (list(OBJECTIVES) if mode == 'single' else _multi_objectives())
    unknown = [n for n in names if n not in OBJECTIVES]
    if unknown:
        raise InputError(None, f'unknown objective {unknown[0]!r} (known: {" ".join(OBJECTIVES)})')
    objectives = {n: OBJECTIVES[n] for n in dict.fromkeys(names)}
    done = completed(read_records(out, mode))
    rigs = None if args.rigs is None else tuple(args.rigs)
    cameras = None if args.cameras is None else tuple(args.cameras)

    def save(record: dict) -> None:
        append_record(out, record)
        deg, cm = record['opt_from_ref']
        print(f"{record['item']} {record['obj']}: optimum {deg:.2f} deg / {cm:.1f} cm from the reference "
              f"({record['seconds']:.0f} s)", file=sys.stderr, flush=True)

    made = _measure(mode, data, objectives, rigs, cameras, args, done, save)
    print(f'wrote {made} measurements to {out} ({len(done)} were there already)')
    return 0


def _measure(mode: str, data: Path, objectives: dict, rigs, cameras, args: argparse.Namespace, done: set,
             save) -> int:
    if mode == 'single':
        from calib_app.studies.single import SingleStudyConfig, run_single, select_single

        return run_single(data, select_single(SingleStudyConfig(), rigs, cameras), objectives, done, save)
    from calib_app.studies.multi import MultiStudyConfig, run_multi, select_multi

    config = MultiStudyConfig(motion=not args.no_motion)
    if args.frames is not None:
        config = dataclasses.replace(config, frames=args.frames)
    return run_multi(data, select_multi(config, rigs, cameras), objectives, done, save)


def _multi_objectives() -> list[str]:
    from calib_app.studies.multi import MULTI_OBJECTIVES

    return list(MULTI_OBJECTIVES)


def run_summarise(args: argparse.Namespace) -> int:
    """Print the table of the records in the files."""
    from calib_app.io.paths import require_file
    from calib_app.studies.records import read_records
    from calib_app.studies.summarise import multi_table, single_table

    mode = _mode(args.mode, 'the study')
    records = []
    for f in args.files:
        records += read_records(require_file(f), mode)
    if not records:
        raise InputError(args.files[0], f'no {mode} records')
    print(single_table(records) if mode == 'single' else multi_table(records))
    return 0


def _mode(value: str | None, what: str) -> str:
    if value not in MODES:
        raise InputError(None, f'{what} must be single or multi' + ('' if value is None else f', got {value!r}'))
    return value
