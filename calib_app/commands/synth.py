"""calib-app synth: Generate a synthetic camera-LiDAR dataset in the KITTI Odometry layout, with exact ground truth."""

from __future__ import annotations

import argparse

HELP = 'Generate a synthetic camera-LiDAR dataset in the KITTI Odometry layout, with exact ground truth.'
DESCRIPTION = ('Procedural street scenes, ray-cast LiDAR and camera; writes sequences/XX/{velodyne,image_2,calib.txt,'
               'times.txt}\nand poses/XX.txt. The same arguments give byte-identical files, whatever --workers is.\n'
               'Example: calib-app synth --out synth_set --sequences 2 --frames-per-sequence 20 --workers 2')


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument('--out', required=True, help='output dataset folder (must be new or empty)')
    p.add_argument('--sequences', type=int, default=1, help='number of sequences, 1..100 (default 1)')
    p.add_argument('--frames-per-sequence', type=int, default=10, help='frames per sequence (default 10)')
    p.add_argument('--seed', type=int, default=0, help='random seed, >= 0 (default 0)')
    p.add_argument('--lidar', choices=['hdl64', 'vlp32', 'os128'], default='hdl64', help='LiDAR model (default hdl64)')
    p.add_argument('--camera', choices=['kitti', 'wide'], default='kitti',
                   help='camera: kitti = 1241x376 f=718.856, wide = 1280x720 f=500 (default kitti)')
    p.add_argument('--layout', choices=['street', 'junction', 'open', 'parking'], default=None,
                   help='force one scene layout (default: drawn per sequence from the seed)')
    p.add_argument('--workers', type=int, default=1, help='worker processes, one core each (default 1)')
    p.add_argument('--no-progress', action='store_true', help='no progress bar on stderr')


def run(args: argparse.Namespace) -> int:
    from calib_app.synth.generate import generate_dataset

    s = generate_dataset(args.out, sequences=args.sequences, frames_per_sequence=args.frames_per_sequence,
                         seed=args.seed, lidar=args.lidar, camera=args.camera, workers=args.workers,
                         layout=args.layout, progress=not args.no_progress)
    print(f"wrote {s.frames} frames ({s.sequences} sequence(s) x {s.frames_per_sequence}) to {s.root}: "
          f"{s.points / max(s.frames, 1):.0f} points/scan, {s.seconds:.1f} s, {s.frames_per_s:.2f} frames/s "
          f"with {s.workers} worker(s); {s.cpu_seconds:.1f} CPU-s = {s.frames_per_cpu_s:.2f} frames per "
          f"CPU-second (per core)")
    return 0
