"""The fused C kernel (retrieval/native.py, project_scatter.c) against the torch path it replaces."""

import numpy as np
import pytest
import torch

from calib_app.bench import T_CAM_LIDAR_BENCH, bench_camera, synthetic_scan
from calib_app.geometry.camera import PinholeCamera
from calib_app.mafree import cost_volume as cv
from calib_app.mafree import native
from calib_app.mafree.cost_volume import CostVolumeConfig, PoseCostVolume
from calib_app.retrieval.sampling import sample_candidates
from calib_app.retrieval.schedule import paper_schedule

pytestmark = pytest.mark.skipif(native.library() is None, reason="no C compiler here: the torch path is the engine")


def bench_case(n=6000, f=8, seed=0):
    """A bench-like frame (64-beam scan, 128 x 40 feature camera) with random features."""
    cam = bench_camera().scaled(0.25)
    rng = np.random.default_rng(seed)
    pts = synthetic_scan(n, seed=seed)[:, :3]
    F2d = rng.normal(size=(f, cam.height, cam.width)).astype(np.float32)
    F3d = rng.normal(size=(n, f)).astype(np.float32)
    y2d = rng.uniform(size=(cam.height, cam.width)).astype(np.float32)
    y3d = rng.uniform(size=n).astype(np.float32)
    return cam, pts, F2d, F3d, y2d, y3d


def run_both(monkeypatch, make, fn):
    """fn(volume) with the kernel on, then with CALIB_APP_NATIVE=0 (the torch path)."""
    on = make()
    assert on.native
    a = fn(on), on.timings
    monkeypatch.setenv("CALIB_APP_NATIVE", "0")
    off = make()
    assert not off.native
    b = fn(off), off.timings
    monkeypatch.delenv("CALIB_APP_NATIVE")
    return a, b


def by_candidate(chunks):
    cand = torch.cat([c for c, *_ in chunks])
    order = torch.argsort(cand)
    return [None if chunks[0][i] is None else torch.cat([c[i] for c in chunks])[order] for i in range(1, 4)]


@pytest.mark.parametrize("level", [0, 4, 8])  # a wide first level (two-stage cull) to the last
@pytest.mark.parametrize("correlation", [False, True])
def test_same_hits_and_means_as_the_torch_path(monkeypatch, level, correlation):
    cam, pts, F2d, F3d, y2d, y3d = bench_case()
    T = sample_candidates(T_CAM_LIDAR_BENCH, paper_schedule().levels[level]).T[::3]  # (243, 4, 4)
    make = lambda: PoseCostVolume(pts, cam, F2d, F3d, y2d, y3d, correlation=correlation)  # noqa: E731
    W = torch.randn(8, 2 * 8 + 2 + int(correlation), generator=torch.Generator().manual_seed(1))

    def factored(v):
        ff = v.factored_first_layer(W, torch.ones(8))
        return ff.map(T, lambda c, z, tim: (c, z.contiguous(), None, None), workers=2)

    def sums(v):  # the plain scatter-mean (no base), with the per-point weights
        values, hook = v.unit_values()
        return v.map_mean_sum(T, values, v.y3d, lambda c, m, n, w, tim: (c, m, n, w), hit_values=hook)

    def unweighted(v):  # the distance scorer's call: no weights column, no base
        return v.map_mean_sum(T, v.F3d_used, None, lambda c, m, n, w, tim: (c, m, n, w))

    for fn in (factored, sums, unweighted):
        (a, ta), (b, tb) = run_both(monkeypatch, make, fn)
        assert ta.hits == tb.hits > 30_000  # the same (candidate, point) pairs land
        for x, y in zip(by_candidate(a), by_candidate(b)):
            if x is not None:
                torch.testing.assert_close(x, y, rtol=1e-5, atol=2e-5)
        if fn is not factored:
            assert torch.equal(by_candidate(a)[1], by_candidate(b)[1])  # counts: exactly the same pixels


def test_candidates_that_see_nothing_get_the_base_alone(monkeypatch):
    cam, pts, F2d, F3d, y2d, y3d = bench_case(n=500)
    T_away = sample_candidates(T_CAM_LIDAR_BENCH, paper_schedule().levels[8]).T[:4].copy()
    T_away[:, :3, 3] += (0.0, 0.0, -500.0)  # every point far behind the camera
    base = torch.randn(cam.width * cam.height, 8)

    def run(v):
        return v.map_mean_sum(T_away, torch.randn(500, 8), v.y3d, lambda c, m, n, w, tim: (c, m, n, w), base=base)

    (a, ta), (b, tb) = run_both(monkeypatch, lambda: PoseCostVolume(pts, cam, F2d, F3d, y2d, y3d), run)
    assert ta.hits == tb.hits == 0
    for x, y in zip(by_candidate(a), by_candidate(b)):
        assert torch.equal(x, y)
    assert torch.equal(by_candidate(a)[0], base.expand(4, -1, -1))


def test_volume_and_reference_agree_with_the_kernel():
    """The whole float32 volume through the kernel against the slow per-candidate reference."""
    cam, pts, F2d, F3d, y2d, y3d = bench_case(n=1500, f=4)
    T = sample_candidates(T_CAM_LIDAR_BENCH, paper_schedule().levels[6]).T[::40]
    v = PoseCostVolume(pts, cam, F2d, F3d, y2d, y3d, correlation=True)
    assert v.native
    ref = cv.reference_cost_volume(pts, cam, F2d, F3d, y2d, y3d, T, correlation=True)
    np.testing.assert_allclose(v.volume(T).numpy(), ref, atol=2e-5)


def test_cull_box_is_cull_points(monkeypatch):
    cam = bench_camera().scaled(0.25)
    rng = np.random.default_rng(0)
    q = torch.as_tensor(rng.normal(0, 10, (20000, 3)), dtype=torch.float32)
    for _ in range(10):
        lo = rng.uniform(-3, 0, 3)
        hi = lo + rng.uniform(0, 3, 3)
        fast = cv.cull_points(q, lo, hi, cam, 0.1)
        monkeypatch.setenv("CALIB_APP_NATIVE", "0")
        slow = cv.cull_points(q, lo, hi, cam, 0.1)
        monkeypatch.delenv("CALIB_APP_NATIVE")
        assert len(slow) > 100 and torch.equal(fast, slow)


def test_only_where_its_arithmetic_is_the_engines():
    """Distorted or skewed cameras, float64 and the differentiable (training) volume stay on the torch path."""
    cam, pts, F2d, F3d, y2d, y3d = bench_case(n=500)
    assert PoseCostVolume(pts, cam, F2d, F3d, y2d, y3d).native
    assert not PoseCostVolume(pts, cam, F2d, F3d, y2d, y3d, CostVolumeConfig(dtype="float64")).native
    assert not PoseCostVolume(pts, cam, F2d, F3d, y2d, y3d, differentiable=True).native
    K = cam.K.copy()
    distorted = PinholeCamera(cam.width, cam.height, K, "plumb_bob", [-0.1, 0.0, 0.0, 0.0, 0.0])
    assert not PoseCostVolume(pts, distorted, F2d, F3d, y2d, y3d).native
    K[0, 1] = 0.5
    assert not PoseCostVolume(pts, PinholeCamera(cam.width, cam.height, K), F2d, F3d, y2d, y3d).native


def test_switched_off_or_without_a_compiler_the_engine_falls_back(monkeypatch, tmp_path, caplog):
    monkeypatch.setenv("CALIB_APP_NATIVE", "0")
    assert native.library() is None
    monkeypatch.delenv("CALIB_APP_NATIVE")
    monkeypatch.setattr(native, "_state", {})  # as in a fresh process
    monkeypatch.setenv("CALIB_APP_CACHE", str(tmp_path / "cache"))
    monkeypatch.setenv("CC", "false")  # a compiler that always fails
    with caplog.at_level("WARNING", logger="calib_app"):
        assert native.library() is None
    assert any("fused projection kernel is unavailable" in r.getMessage() for r in caplog.records)
    assert not list((tmp_path / "cache").glob("*"))  # nothing half-written
    cam, pts, F2d, F3d, y2d, y3d = bench_case(n=500)
    v = PoseCostVolume(pts, cam, F2d, F3d, y2d, y3d)
    T = sample_candidates(T_CAM_LIDAR_BENCH, paper_schedule().levels[8]).T[:3]
    assert not v.native and v.volume(T).shape[0] == 3
    monkeypatch.delenv("CC")
    monkeypatch.setattr(native, "_state", {})
    assert native.library() is not None  # built into the fresh cache
    assert len(list((tmp_path / "cache").glob("project_scatter-*.so"))) == 1
