"""Single-frame faithfulness of each candidate objective: the local optimum found from the reference, and the ends
of compass searches from seeded +-2 deg / +-10 cm starts, on frames of the four real rigs.

usage: python scripts/objective_study/study_single.py OUT.jsonl [objective ...]   (then summarise.py single OUT)
"""

import json
import sys
import time

import numpy as np
from objectives import NID, Combo, Edge, Grad, pinhole
from rigdata import views
from search import compass, err, starts

from calib_app.edges.repeatability import camera_axis_offsets

OBJ = {"edge4px": lambda: Edge(4.0), "edge_rel": lambda: Edge(0.0055, rel=True, scaled=True, name="edge_rel"),
       "edge_rel2": lambda: Edge(0.0028, rel=True, scaled=True, name="edge_rel2"),
       "nid": lambda: NID(), "grad": lambda: Grad(0.002, name="grad"),
       "edge+nid": lambda: Combo([Edge(0.0055, rel=True, scaled=True), NID()], [1.0, 1.0], "edge+nid"),
       "edge+grad": lambda: Combo([Edge(0.0055, rel=True, scaled=True), Grad(0.002)], [1.0, 1.0], "edge+grad")}
SEL = [("kitti", None, [0, 10, 20]), ("nusc", ["CAM_FRONT", "CAM_BACK_LEFT"], [0, 20]),
       ("ocalib", None, [0, 1, 3]), ("tri", ["CAMERA_01", "CAMERA_05"], [0])]


def main(argv: list[str]) -> None:
    out = open(argv[0], "a")
    names = argv[1:] or list(OBJ)
    for rig, cams, frames in SEL:
        for cam in cams or [None]:
            for fr, Tref, meta in views(rig, cam, frames):
                fr = pinhole(fr)
                for name in names:
                    obj = OBJ[name]()
                    t0 = time.time()
                    P = obj.prepare(fr)
                    Topt, n = compass(obj, P, Tref)
                    S = obj.anchor(P, Tref)
                    s_ref, s_opt = obj.score(S, np.stack([Tref, Topt]))
                    ends = []
                    for D in starts(2, 2.0, 0.10, 7):
                        T0 = D @ Tref
                        Te, _ = compass(obj, P, T0)
                        s = obj.score(S, Te[None])[0]
                        ends.append(dict(start=err(T0, Tref), end=err(Te, Tref), above_ref=bool(s > s_ref)))
                    rec = dict(item=meta["name"], obj=name, opt_from_ref=err(Topt, Tref),
                               axes=[round(float(v), 4) for v in camera_axis_offsets(Topt, Tref)],
                               gain=float(s_opt - s_ref), s_ref=float(s_ref), ends=ends, seconds=time.time() - t0,
                               evals=n)
                    print(json.dumps(rec), flush=True)
                    out.write(json.dumps(rec) + "\n")
                    out.flush()


if __name__ == "__main__":
    main(sys.argv[1:])
