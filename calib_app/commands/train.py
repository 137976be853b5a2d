"""calib-app train: Train the MaFreeI2P network (backbone, then similarity network)."""

from __future__ import annotations

import argparse

from calib_app.commands import not_built

HELP = 'Train the MaFreeI2P network (backbone, then similarity network).'
DESCRIPTION = 'Stage 1 trains the backbone with circle + focal losses, stage 2 the similarity network F_s.'


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument('--config', default='small', help='small, paper or a config YAML')
    p.add_argument('--data', required=True, help='dataset folder in the KITTI Odometry layout')
    p.add_argument('--out', required=True, help='run folder for checkpoints and logs')
    p.add_argument('--resume', action='store_true', help='continue from the last checkpoint in --out')


def run(args: argparse.Namespace) -> int:
    return not_built('train', 5)
