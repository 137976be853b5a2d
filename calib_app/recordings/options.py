"""The command-line options that name a recording (shared by ``calibrate``, ``frames`` and ``serve``), and reading it.

``--bag REC`` (ROS 1 .bag, ROS 2 bag folder / .mcap / .db3), ``--kitti-raw DIR`` or ``--nuscenes DIR --scene NAME``;
topics, the number of frames, the pairing tolerance and the turn limit.
"""

from __future__ import annotations

import argparse
import sys
from typing import TYPE_CHECKING

from calib_app.errors import InputError
from calib_app.recordings.pairing import PickConfig

if TYPE_CHECKING:
    from calib_app.recordings.frames import Recording


def add_recording_arguments(p: argparse.ArgumentParser, frames_default: int, intrinsics: bool = True,
                            title: str = "recordings (instead of --cloud/--image)", rig: bool = False) -> None:
    """The recording options; ``rig``: also ``--rig DIR`` (a rig folder), and ``--camera`` takes several names."""
    g = p.add_argument_group(title)
    if rig:
        g.add_argument("--rig", metavar="DIR", help="a rig folder (docs/inputs.md: FRAME/cloud.*, "
                                                    "FRAME/CAMERA/image.*, camera_info.yaml, T_cam_lidar.txt, "
                                                    "meta.yaml): every camera, or those of --camera, calibrated on "
                                                    "--frames of its frames, each moved to its image's time")
    g.add_argument("--bag", metavar="REC", help="a ROS 1 .bag, or a ROS 2 bag (folder with metadata.yaml, .mcap or "
                                                ".db3): topics found automatically when there is one of each kind")
    g.add_argument("--kitti-raw", metavar="DIR", help="a KITTI raw drive folder (image_02/data, "
                                                      "velodyne_points/data; calib_*.txt in it or beside it)")
    g.add_argument("--nuscenes", metavar="DIR", help="a nuScenes-style folder (samples/ and v1.0-*/ JSON tables); "
                                                     "with --scene")
    g.add_argument("--scene", help="the nuScenes scene name (e.g. scene-0061)")
    camera_help = "nuScenes camera channel (default CAM_FRONT); KITTI raw camera 0..3 (default 2)"
    if rig:
        g.add_argument("--camera", nargs="+", metavar="NAME",
                       help=f"with --rig: the cameras to calibrate (default all); {camera_help}")
    else:
        g.add_argument("--camera", help=camera_help)
    g.add_argument("--lidar-topic", metavar="T", help="the PointCloud2 topic (needed when the bag has several)")
    g.add_argument("--image-topic", metavar="T", help="the Image or CompressedImage topic")
    g.add_argument("--camera-info-topic", metavar="T", help="the CameraInfo topic")
    g.add_argument("--frames", type=int, default=frames_default, metavar="N",
                   help=f"frames to pick, spread over the recording (default {frames_default})")
    g.add_argument("--tolerance-ms", type=float, default=50.0, metavar="MS",
                   help="largest time between an image and its scan (default 50 ms)")
    g.add_argument("--max-turn-deg-s", type=float, default=30.0, metavar="DEG_S",
                   help="skip frames while the rig turns faster than this (from /tf odometry; default 30)")
    if intrinsics:
        g.add_argument("--intrinsics", help="camera_info YAML, OpenCV YAML or KITTI calib file, for a bag without "
                                            "CameraInfo (or to override it)")


def has_recording(args: argparse.Namespace) -> bool:
    return any(getattr(args, k, None) for k in ("bag", "kitti_raw", "nuscenes"))


def pick_config(args: argparse.Namespace) -> PickConfig:
    try:
        return PickConfig(frames=args.frames, tolerance_s=args.tolerance_ms * 1e-3, max_turn_deg_s=args.max_turn_deg_s)
    except ValueError as e:
        raise InputError(None, f"--frames / --tolerance-ms: {e}") from None


def read_recording(args: argparse.Namespace) -> "Recording":
    """The recording the arguments name, read and its frames picked (the pick table printed on stderr).

    The readers are imported here, not at the top: the command modules import this one, and ``--help`` stays fast."""
    sources = [k for k in ("bag", "kitti_raw", "nuscenes") if getattr(args, k, None)]
    if len(sources) != 1:
        raise InputError(None, "give one of --bag, --kitti-raw, --nuscenes")
    cfg = pick_config(args)
    channel = args.camera
    if isinstance(channel, list):  # --camera NAME ... (calibrate): one for a recording
        if len(channel) != 1:
            raise InputError(None, f"--camera: a recording has one camera; give one name, got {len(channel)} "
                                   "(several cameras: a rig folder, --rig)")
        channel = channel[0]
    if args.bag:
        from calib_app.io.intrinsics import read_intrinsics
        from calib_app.recordings.bag_frames import BagOptions, read_bag

        camera = read_intrinsics(args.intrinsics) if getattr(args, "intrinsics", None) else None
        rec = read_bag(args.bag, BagOptions(args.lidar_topic, args.image_topic, args.camera_info_topic, cfg, camera))
    elif args.kitti_raw:
        from calib_app.recordings.kitti_raw import read_kitti_raw_drive

        cam = 2 if channel is None else channel
        if str(cam) not in ("0", "1", "2", "3"):
            raise InputError(None, f"--camera for a KITTI raw drive is 0..3, got {cam!r}")
        rec = read_kitti_raw_drive(args.kitti_raw, cfg, int(cam))
    else:
        from calib_app.recordings.nuscenes import read_nuscenes

        if not args.scene:
            raise InputError(args.nuscenes, "--nuscenes needs --scene NAME")
        rec = read_nuscenes(args.nuscenes, args.scene, channel or "CAM_FRONT", cfg)
    print(rec.table, file=sys.stderr)
    for note in rec.notes:
        print(f"note: {note}", file=sys.stderr)
    return rec
