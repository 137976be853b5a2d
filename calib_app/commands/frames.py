"""calib-app frames: Pick frames from a recording and write them as a rig folder."""

from __future__ import annotations

import argparse
from pathlib import Path

from calib_app.errors import InputError
from calib_app.recordings.options import add_recording_arguments

HELP = 'Pick frames from a recording (ROS bag, KITTI raw drive, nuScenes folder) and write them as a rig folder.'
DESCRIPTION = '''Reads a ROS 1 bag, a ROS 2 bag (sqlite3 or MCAP), a KITTI raw drive or one nuScenes scene, pairs each
image with the scan nearest in time (within --tolerance-ms), picks --frames frames spread over the recording
(skipping fast turns, dark and blurred images; the table of what was picked and why the rest was skipped goes to
stderr) and writes them in the rig-folder layout (RIG/FRAME/cloud.pcd, RIG/FRAME/CAMERA/{image, camera_info.yaml,
T_cam_lidar.txt, meta.yaml}, RIG/rig.yaml: the layout of the shared real rigs, docs/recordings.md), for
inspection or later runs. The folder appears whole or not at all; on bad input the exit code is 2 and nothing is
written.

examples:
  calib-app frames --bag drive.bag --out rig/
  calib-app frames --bag drive_ros2/ --lidar-topic /ouster/points --image-topic /cam_front/image_raw --out rig/
  calib-app frames --kitti-raw $DATA/2011_09_26/2011_09_26_drive_0001_sync --frames 10 --out rig/
  calib-app frames --nuscenes $DATA/nuscenes --scene scene-0061 --camera CAM_FRONT --out rig/'''


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument('--out', required=True, metavar='DIR', help='the rig folder to write (new, or an empty folder)')
    add_recording_arguments(p, frames_default=10, title="the recording (one of --bag, --kitti-raw, --nuscenes)")


def run(args: argparse.Namespace) -> int:
    from calib_app.recordings.options import has_recording, read_recording
    from calib_app.recordings.rig_writer import write_rig

    if not has_recording(args):
        raise InputError(None, "give a recording: --bag REC, --kitti-raw DIR or --nuscenes DIR --scene NAME")
    out = Path(args.out)
    if out.exists() and (not out.is_dir() or any(out.iterdir())):
        raise InputError(out, "exists and is not an empty folder; choose a new --out folder")
    rec = read_recording(args)
    write_rig(out, rec)
    init = "with T_cam_lidar.txt from the recording" if rec.T_init is not None else "no extrinsic in the recording"
    print(f'wrote {out}: {len(rec.frames)} frames of {rec.camera_name} ({rec.camera.width}x{rec.camera.height}), '
          f'{init}')
    return 0
