"""The edge method on a real KITTI frame (read in place from ../shared/data; skipped when absent)."""

import numpy as np

from calib_app.geometry.metrics import rre_geodesic_deg, rte_m
from calib_app.retrieval.edge_scorer import EdgeScorer
from calib_app.retrieval.refine import retrieve_and_refine
from calib_app.retrieval.sampling import offsets_to_T
from calib_app.retrieval.scorers import Frame
from calib_app.targetless_eval import kitti_object_frames


def test_fixed_perturbation_is_reduced_on_kitti_000002(kitti_object):
    (f,) = kitti_object_frames(kitti_object / "000002")
    scorer = EdgeScorer()
    prepared = scorer.prepare(Frame(points=f.points, image=f.image, camera=f.camera, intensity=f.intensity))
    # 1 deg about every camera axis and 5 cm along every one: 1.7 deg, 8.7 cm
    d = np.array([1, -1, 1, 1, -1, 1], float) * np.array([np.radians(1.0)] * 3 + [0.05] * 3)
    T0 = offsets_to_T(d[None])[0] @ f.T_cam_lidar
    out = retrieve_and_refine(scorer, None, T0, prepared=prepared)
    rot0, rot1 = rre_geodesic_deg(T0, f.T_cam_lidar), rre_geodesic_deg(out.T_cam_lidar, f.T_cam_lidar)
    tr0, tr1 = rte_m(T0, f.T_cam_lidar), rte_m(out.T_cam_lidar, f.T_cam_lidar)
    assert rot1 < 0.3 * rot0  # measured: 1.74 -> 0.20 deg
    assert tr1 < 0.6 * tr0  # measured: 8.7 -> 3.2 cm
