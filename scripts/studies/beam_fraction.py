"""Where the default ten-frame search ends, started at the reference, for one placement of the outline points.

The coupled search and then the edge plan (as `calib-app eval --protocol calib --frames 10 --spread --levels 0,0
--guard-steps 0 --restarts 0 --search coupled` runs them), with the edge scorer's outline points placed
``--beam-fraction`` of the way from the near to the far beam (LidarEdgeConfig.beam_fraction; 0.5 is the default).
Prints the signed per-axis error in the camera frame for every camera of the rigs (docs/objective-study.md).

    python scripts/studies/beam_fraction.py --beam-fraction 0.75 --rigs nuscenes_scene-0523 kitti_raw_2011_09_26
"""

from __future__ import annotations

import argparse

import numpy as np

from calib_app import eval_calib as ec
from calib_app.edges.coupled import coupled_search
from calib_app.edges.lidar_edges import LidarEdgeConfig
from calib_app.edges.multi_frame import edge_scorer_for
from calib_app.edges.refine import retrieve_and_refine
from calib_app.edges.scorer import EdgeScorerConfig
from calib_app.retrieval.frames import MultiFrame


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--data", default="../shared/data/real", help="the folder of the real rigs")
    p.add_argument("--rigs", nargs="+", required=True, help="rig folder names")
    p.add_argument("--beam-fraction", type=float, default=0.5, help="0: the near beam; 1: the far beam")
    p.add_argument("--frames", type=int, default=10, help="frames spread over each camera's frames")
    args = p.parse_args()
    config = EdgeScorerConfig(lidar=LidarEdgeConfig(beam_fraction=args.beam_fraction))
    bench = ec.BenchConfig(rigs=tuple(args.rigs), n_frames=args.frames, spread=True)
    for src in ec.select_sources(ec.bench_sources(args.data), bench.rigs, None):
        window = ec.spread_window(src, args.frames)[0]
        frames = MultiFrame(tuple(ec.changed_scan(src.items[i].load(), bench) for i in window))
        T_true = src.items[window[0]].T_true
        scorer = edge_scorer_for(frames, config)
        prepared = scorer.prepare(frames)
        T = coupled_search(scorer, prepared, T_true).T_cam_lidar
        T = retrieve_and_refine(scorer, None, T, None, prepared=prepared).T_cam_lidar
        err = np.round(ec.camera_axis_errors(T, T_true), 2)
        print(f"{src.rig} {src.camera} beam_fraction {args.beam_fraction}: rx ry rz {err[:3]} deg, "
              f"tx ty tz {err[3:]} cm", flush=True)


if __name__ == "__main__":
    main()
