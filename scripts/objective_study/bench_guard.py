"""calibrate's --init path (edge plan, restarts, held-out guard) from seeded start errors on the real rigs.

usage: python scripts/objective_study/bench_guard.py OUT.jsonl --mode single|multi --rot 2 --trans 0.1 --seeds 2
           [--steps 1] [--restarts 0] rig:camera:i,j,k ...
single: one run per listed frame; multi: one run over all listed frames (each cloud moved by its motion_T_lidar
into the LiDAR frame at image time, the reference is static_T_cam_lidar). Then: summarise.py bench OUT.jsonl.
"""

import argparse
import dataclasses
import json
import time

import numpy as np
from rigdata import views
from search import err, starts

from calib_app.calibrate import apply_evidence, apply_restarts, calibrate_frame
from calib_app.edges.evidence import EvidenceConfig
from calib_app.geometry.se3 import apply
from calib_app.retrieval.frames import MultiFrame
from calib_app.edges.repeatability import RepeatabilityConfig


def runs(spec: str, mode: str):
    rig, cam, frames = spec.split(":")
    loaded = views(rig, cam, [int(i) for i in frames.split(",")])
    if mode == "single":
        for f, T, m in loaded:
            yield m["name"], f, T
        return
    moved = [dataclasses.replace(f, points=apply(m["motion"], f.points.astype(np.float64)).astype(np.float32))
             for f, _, m in loaded]
    yield f"{rig}/{cam}/N{len(moved)}", MultiFrame(tuple(moved)), loaded[0][2]["static"]


def main() -> None:
    p = argparse.ArgumentParser()
    p.add_argument("out")
    p.add_argument("specs", nargs="+")
    p.add_argument("--mode", choices=["single", "multi"], default="single")
    p.add_argument("--rot", type=float, default=2.0)
    p.add_argument("--trans", type=float, default=0.1)
    p.add_argument("--seeds", type=int, default=2)
    p.add_argument("--steps", type=int, default=1)
    p.add_argument("--restarts", type=int, default=0)
    a = p.parse_args()
    out = open(a.out, "a")
    for spec in a.specs:
        for name, frame, Tref in runs(spec, a.mode):
            for k, D in enumerate(starts(a.seeds, a.rot, a.trans, 1234)):
                T0 = D @ Tref
                t0 = time.time()
                res = calibrate_frame(frame, T0)
                T_plan = res.T_cam_lidar.copy()
                apply_restarts(res, RepeatabilityConfig(restarts=a.restarts))
                apply_evidence(res, EvidenceConfig(steps=a.steps))
                ev = res.evidence or {}
                test = ev.get("test") or {}
                rec = dict(item=name, seed=k, start=err(T0, Tref), plan=err(T_plan, Tref),
                           final=err(res.T_cam_lidar, Tref), kept=ev.get("kept"),
                           test={key: test.get(key) for key in ("units", "full", "rotation", "translation")},
                           steps=[s["kept"] for s in ev.get("steps", [])], unc=ev.get("uncertainty"),
                           seconds=time.time() - t0, timings={t: round(v, 2) for t, v in res.timings.items()})
                print(json.dumps(rec), flush=True)
                out.write(json.dumps(rec) + "\n")
                out.flush()


if __name__ == "__main__":
    main()
