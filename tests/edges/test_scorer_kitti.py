"""The edge method on a real KITTI frame (read in place from ../shared/data; skipped when absent)."""

import numpy as np

from calib_app.edges.refine import retrieve_and_refine
from calib_app.edges.scorer import EdgeScorer
from calib_app.eval_calib import kitti_object_sources
from calib_app.geometry.metrics import rre_geodesic_deg, rte_m
from calib_app.retrieval.frames import Frame
from calib_app.retrieval.sampling import offsets_to_T


def kitti_object_frames(folder):
    """The frames of a KITTI object-layout folder with their truth, as (frame, T_cam_lidar)."""
    (src,) = kitti_object_sources(folder)
    return [(it.load(), it.T_true) for it in src.items]


def test_fixed_perturbation_is_reduced_on_kitti_000002(kitti_object):
    ((f, T_true),) = kitti_object_frames(kitti_object / "000002")
    scorer = EdgeScorer()
    prepared = scorer.prepare(Frame(points=f.points, image=f.image, camera=f.camera, intensity=f.intensity))
    # 1 deg about every camera axis and 5 cm along every one: 1.7 deg, 8.7 cm
    d = np.array([1, -1, 1, 1, -1, 1], float) * np.array([np.radians(1.0)] * 3 + [0.05] * 3)
    T0 = offsets_to_T(d[None])[0] @ T_true
    out = retrieve_and_refine(scorer, None, T0, prepared=prepared)
    rot0, rot1 = rre_geodesic_deg(T0, T_true), rre_geodesic_deg(out.T_cam_lidar, T_true)
    tr0, tr1 = rte_m(T0, T_true), rte_m(out.T_cam_lidar, T_true)
    assert rot1 < 0.3 * rot0  # measured: 1.74 -> 0.20 deg
    assert tr1 < 0.6 * tr0  # measured: 8.7 -> 3.2 cm


def test_firing_order_pcd_with_a_ring_field_gives_the_bin_outlines(kitti_object, tmp_path):
    """KITTI's scan written as a ROS driver would (column by column, with a ring field) and read back: the same
    outline points as the ring-by-ring .bin; without the field, rings from elevation bins lose some of them."""
    from calib_app.edges.lidar_edges import detect_depth_edges
    from calib_app.io.clouds import Cloud, read_cloud, write_cloud
    from calib_app.io.rings import rings_from_scan_order

    ((f, _),) = kitti_object_frames(kitti_object / "000002")
    rings = rings_from_scan_order(f.points)
    az = np.degrees(np.arctan2(f.points[:, 1], f.points[:, 0]))
    order = np.lexsort((rings, np.round(az / 0.17)))
    c = read_cloud(write_cloud(tmp_path / "firing.pcd", Cloud(f.points[order], f.intensity[order], ring=rings[order])))
    assert rings_from_scan_order(c.points) is None
    scorer = EdgeScorer()
    ref = scorer.prepare(Frame(points=f.points, image=f.image, camera=f.camera, intensity=f.intensity))
    got = scorer.prepare(Frame(points=c.points, image=f.image, camera=f.camera, intensity=c.intensity, ring=c.ring))
    key = lambda e: {tuple(p) for p in np.round(e.points, 4)}  # noqa: E731
    assert key(got.edges) == key(ref.edges)
    depth_ref = {int(i) for i in detect_depth_edges(f.points).index}
    depth_elev = {int(order[i]) for i in detect_depth_edges(c.points).index}
    lost = len(depth_ref - depth_elev) / len(depth_ref)
    assert lost > 0.2  # measured: 41% of them (000000: 45%, 000001: 30%)
