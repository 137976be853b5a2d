"""calib-app calibrate: Estimate T_cam_lidar from one scan and one image with MaFreeI2P pose retrieval."""

from __future__ import annotations

import argparse

from calib_app.commands import not_built

HELP = 'Estimate T_cam_lidar from one scan and one image with MaFreeI2P pose retrieval.'
DESCRIPTION = 'Global retrieval (paper schedule) without --init; 6-DoF fine retrieval around --init otherwise;\n--method auto does global then fine. Writes the calibration YAML.'


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument('--cloud', required=True, help='point cloud: KITTI .bin, .pcd, .ply, .npy or .npz')
    p.add_argument('--image', required=True, help='camera image (PNG or JPEG)')
    p.add_argument('--intrinsics', required=True, help='camera_info YAML, OpenCV YAML or KITTI calib file')
    p.add_argument('--init', help='initial T_cam_lidar (calibration YAML, 3x4/4x4 text, KITTI calib)')
    p.add_argument('--method', default='auto', help='scorer: learned, edge, distance or auto')
    p.add_argument('--checkpoint', help='model checkpoint for --method learned')
    p.add_argument('--schedule', help='paper, fine or a schedule YAML file')
    p.add_argument('--out', required=True, help='calibration YAML to write')
    p.add_argument('--trace', help='also write the per-iteration trace (.npz plus .json summary)')
    p.add_argument('--json', action='store_true', help='print the result as JSON on stdout')


def run(args: argparse.Namespace) -> int:
    return not_built('calibrate', 4)
