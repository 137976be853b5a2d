"""calib-app serve: Serve a calibration session in the browser."""

from __future__ import annotations

import argparse

from calib_app.commands import not_built

HELP = 'Serve a calibration session in the browser.'
DESCRIPTION = 'Opens (or creates) a session under sessions/NAME and serves the web app with viser.\nEither --session NAME, or --cloud/--image/--intrinsics [--init] to start a new one.'


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument('--host', default='127.0.0.1', help='address to listen on (default 127.0.0.1: this machine only)')
    p.add_argument('--port', type=int, default=8080, help='port (default 8080)')
    p.add_argument('--session', help='session name under sessions/ to open or create')
    p.add_argument('--cloud', help='point cloud: KITTI .bin, .pcd, .ply, .npy or .npz')
    p.add_argument('--image', help='camera image (PNG or JPEG)')
    p.add_argument('--intrinsics', help='camera_info YAML, OpenCV YAML or KITTI calib file')
    p.add_argument('--init', help='initial T_cam_lidar: calibration YAML, 3x4/4x4 text matrix or KITTI calib')


def run(args: argparse.Namespace) -> int:
    return not_built('serve', 6)
