"""calib-app eval: Evaluate registration or calibration accuracy on a dataset."""

from __future__ import annotations

import argparse

from calib_app.commands import not_built

HELP = 'Evaluate registration or calibration accuracy on a dataset.'
DESCRIPTION = 'RR, RTE, RRE (mean +- std over successes), geodesic RRE, per-iteration errors and the ablation rows.'


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument('--data', required=True, help='dataset folder in the KITTI Odometry layout')
    p.add_argument('--checkpoint', help='model checkpoint')
    p.add_argument('--method', default='learned', help='scorer')
    p.add_argument('--protocol', choices=['paper', 'calib'], default='paper', help='paper (global registration) or calib (6-DoF perturbation)')
    p.add_argument('--split', default='test', help='split (default test)')
    p.add_argument('--limit', type=int, help='evaluate at most N pairs')
    p.add_argument('--iterations', type=int, help='number of retrieval iterations')
    p.add_argument('--ablation', action='store_true', help='also report baseline, +ZOIF, +W2d, +W3d')
    p.add_argument('--json', help='write the metrics as JSON here')


def run(args: argparse.Namespace) -> int:
    return not_built('eval', 4)
