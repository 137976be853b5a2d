"""calib-app overlay: Draw the projected LiDAR points on the image (visual QA of an extrinsic)."""

from __future__ import annotations

import argparse
import sys

from calib_app.errors import InputError
from calib_app.io.paths import check_output

HELP = 'Draw the projected LiDAR points on the image (visual QA of an extrinsic).'
DESCRIPTION = '''Projects the cloud with the intrinsics (distortion included) and T_cam_lidar and draws the points
coloured by depth (near red, far blue) or intensity. The output image is written atomically; on any bad
input nothing is written and the exit code is 2.

example (a KITTI object frame; its calib file serves as intrinsics and extrinsic, camera 2):
  calib-app overlay --cloud velodyne/000000.bin --image image_2/000000.png \\
      --intrinsics calib/000000.txt --extrinsic calib/000000.txt --out overlay.png'''


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument('--cloud', required=True, help='point cloud: KITTI .bin, .pcd, .ply, .npy or .npz')
    p.add_argument('--image', required=True, help='camera image (PNG or JPEG)')
    p.add_argument('--intrinsics', required=True,
                   help='camera_info YAML, OpenCV YAML, calibration YAML or KITTI calib file (camera 2; the image '
                        'size comes from --image)')
    p.add_argument('--extrinsic', required=True,
                   help='T_cam_lidar: calibration YAML, 3x4/4x4 text matrix or KITTI calib file (camera 2)')
    p.add_argument('--out', required=True, help='image to write (.png, or .jpg)')
    p.add_argument('--color', choices=['depth', 'intensity'], default='depth',
                   help='colour points by depth (default) or intensity')
    p.add_argument('--radius', type=int, default=2, help='dot radius in pixels (default 2)')
    p.add_argument('--min-depth', type=float, default=0.5, help='ignore points nearer than this, metres (default 0.5)')


def run(args: argparse.Namespace) -> int:
    from calib_app.io.clouds import read_cloud
    from calib_app.io.extrinsics import read_extrinsic
    from calib_app.io.images import read_image, write_image
    from calib_app.io.intrinsics import check_image_matches, read_intrinsics
    from calib_app.overlay import draw_overlay, project_cloud

    out = check_output(args.out, ('.png', '.jpg', '.jpeg'), '--out')
    if args.radius < 0 or args.radius > 50:
        raise InputError(None, f'--radius must be 0..50, got {args.radius}')
    # Read and check every input before writing anything.
    cloud = read_cloud(args.cloud)
    image = read_image(args.image)
    h, w = image.shape[:2]
    camera = read_intrinsics(args.intrinsics, image_size=(w, h))
    check_image_matches(camera, image, args.image, args.intrinsics)
    T_cam_lidar = read_extrinsic(args.extrinsic)
    if args.color == 'intensity' and cloud.intensity is None:
        raise InputError(args.cloud, 'the cloud has no intensity; use --color depth')
    overlay = draw_overlay(image, cloud.points, camera, T_cam_lidar, color=args.color, intensity=cloud.intensity,
                           radius=args.radius, min_depth=args.min_depth)
    n_seen = len(project_cloud(cloud.points, camera, T_cam_lidar, args.min_depth)[2])
    write_image(out, overlay)
    print(f'wrote {out}: {n_seen} of {len(cloud)} points in view ({w}x{h}, colour by {args.color})')
    if n_seen == 0:
        print('calib-app overlay: warning: no point falls in the image; check T_cam_lidar (p_cam = T_cam_lidar @ '
              'p_lidar) and the intrinsics', file=sys.stderr)
    return 0
