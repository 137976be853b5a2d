import numpy as np
import pytest
import torch
from torch import nn

from calib_app.bench import T_CAM_LIDAR_BENCH, BenchSimilarity, bench_camera, synthetic_scan
from calib_app.geometry.metrics import rre_geodesic_deg, rte_m
from calib_app.geometry.se3 import T_from_xyz_rpy, apply
from calib_app.mafree.cost_volume import CostVolumeConfig, PoseCostVolume
from calib_app.mafree.scorers import CostVolumeScorer, DistanceScorer, FixedFeatures
from calib_app.retrieval.frames import Frame
from calib_app.retrieval.sampling import sample_candidates
from calib_app.retrieval.schedule import Schedule, fine_schedule
from calib_app.retrieval.scorers import available_scorers, build_scorer, register_scorer
from calib_app.retrieval.solver import retrieve

CAM = bench_camera(128, 40)  # features 32 x 10


def frame_and_features(n=1500, f=6, seed=0):
    rng = np.random.default_rng(seed)
    pts = synthetic_scan(n, seed)
    fcam = CAM.scaled(0.25)
    F2d = rng.normal(size=(f, fcam.height, fcam.width)).astype(np.float32)
    F3d = rng.normal(size=(n, f)).astype(np.float32)
    y2d = rng.uniform(size=(fcam.height, fcam.width)).astype(np.float32)
    y3d = rng.uniform(size=n).astype(np.float32)
    frame = Frame(points=pts, image=np.zeros((CAM.height, CAM.width, 3), np.uint8), camera=CAM)
    return frame, FixedFeatures(F2d, F3d, y2d, y3d)


def candidates(T=T_CAM_LIDAR_BENCH):
    return sample_candidates(T, fine_schedule().levels[3]).T[::7]


def test_frame_validates():
    pts = np.zeros((3, 3), np.float32)
    img = np.zeros((40, 128, 3), np.uint8)
    with pytest.raises(ValueError, match=r"image must be \(H, W, 3\) uint8"):
        Frame(pts, img.astype(np.float32), CAM)
    with pytest.raises(ValueError, match="camera is 128x40 but the image is 64x40"):
        Frame(pts, img[:, :64], CAM)
    with pytest.raises(ValueError, match="points must be"):
        Frame(np.zeros((3, 2)), img, CAM)
    with pytest.raises(ValueError, match="intensity"):
        Frame(pts, img, CAM, intensity=np.zeros(4))
    assert Frame(pts, img, CAM).image_tensor().shape == (1, 3, 40, 128)


def test_registry():
    frame, feats = frame_and_features()
    assert {"distance", "learned"} <= set(available_scorers())
    assert isinstance(build_scorer("distance", backbone=feats), DistanceScorer)
    with pytest.raises(ValueError, match="unknown scoring method 'nope'"):
        build_scorer("nope")

    class Const:
        def prepare(self, frame):
            return None

        def score(self, prepared, T_cand, level=None):
            return np.zeros(len(T_cand))

    register_scorer("const_test", Const, overwrite=True)
    assert isinstance(build_scorer("const_test"), Const)
    with pytest.raises(ValueError, match="already registered"):
        register_scorer("const_test", lambda: None)


def test_distance_scorer_is_minus_the_sum_of_pixel_distances():
    frame, feats = frame_and_features()
    T = candidates()
    cfg = CostVolumeConfig(dtype="float64")
    f = feats.out["F2d"].shape[0]
    vol = PoseCostVolume(frame.points, CAM.scaled(0.25), feats.out["F2d"], feats.out["F3d"], feats.out["y2d"],
                         feats.out["y3d"], cfg).volume(T).numpy()
    dist = np.linalg.norm(vol[:, :f] - vol[:, f:2 * f], axis=1)  # (M, H, W)
    covered = vol[:, 2 * f + 1] > 0  # W~3d > 0 where a point lands (y3d > 0 here)
    s_all = DistanceScorer(feats, cfg).score(DistanceScorer(feats, cfg).prepare(frame), T)
    np.testing.assert_allclose(s_all, -dist.sum(axis=(1, 2)), rtol=1e-10)
    sc = DistanceScorer(feats, cfg, reduction="covered", workers=2)
    s_cov = sc.score(sc.prepare(frame), T)
    np.testing.assert_allclose(s_cov, -(dist * covered).sum(axis=(1, 2)) / covered.sum(axis=(1, 2)), rtol=1e-10)
    assert sc.last_timings["hits"] > 0 and sc.last_timings["workers"] == 2


def test_learned_scorer_factored_equals_naive_and_workers_agree():
    frame, feats = frame_and_features()
    T = candidates()
    f = feats.out["F2d"].shape[0]
    net = BenchSimilarity(2 * f + 2, c1=4)
    cfg = CostVolumeConfig()
    naive = CostVolumeScorer(feats, net, cfg, factored=False, workers=1)
    fact = CostVolumeScorer(feats, net, cfg, workers=2, max_candidates=5)
    assert fact.factored and not naive.factored
    s_naive = naive.score(naive.prepare(frame), T)
    s_fact = fact.score(fact.prepare(frame), T)
    np.testing.assert_allclose(s_fact, s_naive, rtol=1e-4, atol=1e-6)
    vol = PoseCostVolume(frame.points, CAM.scaled(0.25), feats.out["F2d"], feats.out["F3d"], feats.out["y2d"],
                         feats.out["y3d"], cfg).volume(T)
    with torch.no_grad():
        np.testing.assert_allclose(s_naive, net(vol).numpy(), rtol=1e-4, atol=1e-6)
    t = fact.last_timings
    assert t["project_s"] + t["scatter_s"] + t["score_s"] == pytest.approx(t["wall_s"])
    with pytest.raises(ValueError, match="factored=True needs"):
        CostVolumeScorer(feats, nn.Conv2d(2 * f + 2, 1, 1), factored=True)


class TinyBackbone(nn.Module):
    """A random backbone with the documented interface: features at 1/4 of the image, per-point MLP."""

    def __init__(self, f=5):
        super().__init__()
        torch.manual_seed(0)
        self.img = nn.Sequential(nn.Conv2d(3, f, 3, stride=2, padding=1), nn.ReLU(), nn.Conv2d(f, f, 3, 2, 1))
        self.pts = nn.Sequential(nn.Linear(3, f), nn.ReLU(), nn.Linear(f, f))
        self.head2d, self.head3d = nn.Conv2d(f, 1, 1), nn.Linear(f, 1)

    def forward(self, image, points):
        F2d = self.img(image)  # (1, f, H/4, W/4)
        F3d = self.pts(points)  # (N, f)
        return {"F2d": F2d[0], "F3d": F3d, "y2d": torch.sigmoid(self.head2d(F2d))[0, 0],
                "y3d": torch.sigmoid(self.head3d(F3d))[:, 0]}


def test_backbone_interface_and_learned_retrieval_runs():
    frame, _ = frame_and_features(n=800)
    bb = TinyBackbone()
    sc = build_scorer("learned", backbone=bb, similarity=BenchSimilarity(12, c1=4))
    prep = sc.prepare(frame)
    assert prep.volume.camera.width == 32 and prep.volume.camera.height == 10
    trace = retrieve(sc, frame, T_CAM_LIDAR_BENCH, "fine", n_iterations=2)
    assert trace.n_iterations == 2 and np.isfinite(trace.iterations[0].scores).all()
    assert trace.iterations[0].t_project_scatter_s > 0


def smooth_field(rng, f, u, v):
    """f smooth features at pixel coordinates u, v (same shapes) -> (f, *u.shape), unit norm."""
    a, b, c = rng.uniform(-0.15, 0.15, f), rng.uniform(-0.25, 0.25, f), rng.uniform(0, 2 * np.pi, f)
    F = np.sin(a[:, None] * u.reshape(-1) + b[:, None] * v.reshape(-1) + c[:, None])
    F /= np.linalg.norm(F, axis=0, keepdims=True)
    return F.reshape((f,) + u.shape)


def test_distance_scorer_with_matching_features_recovers_a_small_perturbation():
    rng = np.random.default_rng(4)
    cam = bench_camera()  # 512 x 160, features 128 x 40
    fcam = cam.scaled(0.25)
    pts = synthetic_scan(8000, seed=2)
    vv, uu = np.mgrid[0:fcam.height, 0:fcam.width].astype(np.float64)
    field_rng = np.random.default_rng(7)
    F2d = smooth_field(field_rng, 8, uu, vv)
    p_cam = apply(T_CAM_LIDAR_BENCH, pts)
    uv, _ = fcam.project(p_cam)
    inside = fcam.in_frustum(p_cam)
    F3d = rng.normal(size=(len(pts), 8))
    F3d[inside] = smooth_field(np.random.default_rng(7), 8, uv[inside, 0], uv[inside, 1]).T
    y3d = inside.astype(np.float64)
    frame = Frame(pts, np.zeros((cam.height, cam.width, 3), np.uint8), cam)
    sc = DistanceScorer(FixedFeatures(F2d, F3d, None, y3d))
    # rotation-only 3^3 grids: with this synthetic field a 6-DoF 3-value grid trades rotation for translation
    rot_only = Schedule.geometric("rot", 8, (3.0,) * 3, (0.05,) * 3, (3, 3, 3), (0.0,) * 3, (0.0,) * 3, (1, 1, 1))
    T_init = T_from_xyz_rpy([0.0, 0.0, 0.0], np.radians([1.0, -1.0, 1.0])) @ T_CAM_LIDAR_BENCH
    trace = retrieve(sc, frame, T_init, rot_only, T_gt=T_CAM_LIDAR_BENCH)
    r0, r1 = rre_geodesic_deg(T_init, T_CAM_LIDAR_BENCH), rre_geodesic_deg(trace.T_final, T_CAM_LIDAR_BENCH)
    assert r1 < 0.3 < 1.5 < r0
    assert trace.iterations[-1].chosen_score >= trace.iterations[0].center_score
    assert rte_m(trace.T_final, T_CAM_LIDAR_BENCH) < 0.005  # the camera centre never moved
