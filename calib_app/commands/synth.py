"""calib-app synth: Generate a synthetic camera-LiDAR dataset in the KITTI Odometry layout, with exact ground truth."""

from __future__ import annotations

import argparse

from calib_app.commands import not_built

HELP = 'Generate a synthetic camera-LiDAR dataset in the KITTI Odometry layout, with exact ground truth.'
DESCRIPTION = 'Procedural street scenes, ray-cast LiDAR and camera; writes sequences/XX/{velodyne,image_2,calib.txt,times.txt}\nand poses/XX.txt.'


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument('--out', required=True, help='output dataset folder')
    p.add_argument('--sequences', type=int, default=1, help='number of sequences (default 1)')
    p.add_argument('--frames-per-sequence', type=int, default=10, help='frames per sequence (default 10)')
    p.add_argument('--seed', type=int, default=0, help='random seed (default 0)')
    p.add_argument('--lidar', choices=['hdl64', 'vlp32', 'os128'], default='hdl64', help='LiDAR model (default hdl64)')
    p.add_argument('--camera', choices=['kitti', 'wide'], default='kitti', help='camera model (default kitti)')
    p.add_argument('--workers', type=int, default=1, help='worker processes (default 1)')


def run(args: argparse.Namespace) -> int:
    return not_built('synth', 3)
