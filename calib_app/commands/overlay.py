"""calib-app overlay: Draw the projected LiDAR points on the image (visual QA of an extrinsic)."""

from __future__ import annotations

import argparse

from calib_app.commands import not_built

HELP = 'Draw the projected LiDAR points on the image (visual QA of an extrinsic).'
DESCRIPTION = 'Projects the cloud with the intrinsics (distortion included) and T_cam_lidar and draws the points\ncoloured by depth or intensity.'


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument('--cloud', required=True, help='point cloud: KITTI .bin, .pcd, .ply, .npy or .npz')
    p.add_argument('--image', required=True, help='camera image (PNG or JPEG)')
    p.add_argument('--intrinsics', required=True, help='camera_info YAML, OpenCV YAML or KITTI calib file')
    p.add_argument('--extrinsic', required=True, help='T_cam_lidar: calibration YAML, 3x4/4x4 text matrix or KITTI calib')
    p.add_argument('--out', required=True, help='PNG to write')
    p.add_argument('--color', choices=['depth', 'intensity'], default='depth', help='colour points by depth (default) or intensity')


def run(args: argparse.Namespace) -> int:
    return not_built('overlay', 2)
