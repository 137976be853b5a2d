"""Multi-frame faithfulness: the mean of an objective over N frames of one camera, one static extrinsic, frame i
scored at D @ static_T_cam_lidar @ motion_T_lidar_i; the local optimum found from the static reference.

usage: python scripts/objective_study/study_multi.py OUT.jsonl N objective ...   (SETS=rig:camera,... to choose)
"""

import json
import os
import sys
import time

import numpy as np
from objectives import Multi, pinhole
from rigdata import views
from search import compass, err
from study_single import OBJ

from calib_app.edges.repeatability import camera_axis_offsets

SEL = [("kitti", "image_02", 30), ("nusc", "CAM_FRONT", 40), ("nusc", "CAM_BACK_LEFT", 40), ("tri", "CAMERA_01", 3),
       ("ocalib", "center_camera", 2)]
LEVELS = ((1.0, 0.05), (0.5, 0.025), (0.2, 0.01), (0.08, 0.004), (0.03, 0.0015))


def main(argv: list[str]) -> None:
    out, n_frames, names = open(argv[0], "a"), int(argv[1]), argv[2:]
    only = os.environ.get("SETS")
    motion = os.environ.get("MOTION", "1") == "1"  # 0: score every frame at the static extrinsic (no motion)
    for rig, cam, total in SEL:
        if only and f"{rig}:{cam}" not in only.split(","):
            continue
        idx = [1, 2] if rig == "ocalib" else list(np.linspace(0, total - 1, min(n_frames, total)).round().astype(int))
        loaded = views(rig, cam, idx)  # ocalib: auto_ours_1/2 share one calibration
        static = loaded[0][2]["static"]
        frames = [(pinhole(f), m["motion"] if motion else np.eye(4)) for f, _, m in loaded]
        for name in names:
            obj = Multi(OBJ[name]())
            t0 = time.time()
            P = obj.prepare(frames)
            Topt, _ = compass(obj, P, static, LEVELS)
            S = obj.anchor(P, static)
            s_ref, s_opt = obj.score(S, np.stack([static, Topt]))
            rec = dict(item=f"{rig}/{cam}/N{len(frames)}{'' if motion else '/no-motion'}", obj=name,
                       opt_from_ref=err(Topt, static),
                       axes=[round(float(v), 4) for v in camera_axis_offsets(Topt, static)],
                       gain=float(s_opt - s_ref), seconds=time.time() - t0)
            print(json.dumps(rec), flush=True)
            out.write(json.dumps(rec) + "\n")
            out.flush()


if __name__ == "__main__":
    main(sys.argv[1:])
