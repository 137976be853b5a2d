import numpy as np
import pytest
import torch
from torch import nn

from calib_app.geometry.camera import PinholeCamera
from calib_app.geometry.se3 import T_from_xyz_rpy
from calib_app.mafree.cost_volume import CostVolumeConfig, PoseCostVolume, project_hits, reference_cost_volume
from calib_app.retrieval.sampling import sample_candidates
from calib_app.retrieval.schedule import Level

F64 = CostVolumeConfig(dtype="float64")


def tiny_case(seed=0, n=80, f=3, distorted=False):
    rng = np.random.default_rng(seed)
    K = np.array([[7.0, 0.0, 4.3], [0.0, 7.0, 2.6], [0.0, 0.0, 1.0]])
    cam = (PinholeCamera(9, 6, K, "plumb_bob", [-0.2, 0.05, 0.01, -0.01, 0.0]) if distorted
           else PinholeCamera(9, 6, K))
    pts = rng.uniform([-4, -3, -1], [4, 3, 8], (n, 3))
    pts[:4] = pts[4:8]  # duplicates: several points on one pixel
    F2d = rng.normal(size=(f, 6, 9))
    F3d = rng.normal(size=(n, f))
    y2d = rng.uniform(size=(6, 9))
    y3d = rng.uniform(size=n)
    lv = Level(rot_range_deg=(4.0, 10.0, 0.0), rot_counts=(3, 3, 1), trans_range_m=(0.4, 0.2, 0.5),
               trans_counts=(3, 3, 1))
    T_center = T_from_xyz_rpy([0.1, 0.0, 0.2], [0.02, -0.05, 0.03])
    T_grid = sample_candidates(T_center, lv).T
    T_rand = np.stack([T_from_xyz_rpy(rng.normal(scale=0.3, size=3), rng.normal(scale=0.1, size=3))
                       for _ in range(5)])
    return cam, pts, F2d, F3d, y2d, y3d, np.concatenate([T_grid, T_rand])


@pytest.mark.parametrize("distorted", [False, True])
@pytest.mark.parametrize("zoif,w2,w3", [(True, True, True), (False, False, False), (True, False, True)])
def test_matches_slow_reference(distorted, zoif, w2, w3):
    cam, pts, F2d, F3d, y2d, y3d, T = tiny_case(distorted=distorted)
    cfg = CostVolumeConfig(dtype="float64", zoif=zoif, use_w2d=w2, use_w3d=w3)
    fast = PoseCostVolume(pts, cam, F2d, F3d, y2d, y3d, cfg).volume(T).numpy()
    ref = reference_cost_volume(pts, cam, F2d, F3d, y2d, y3d, T, cfg)
    assert fast.shape == (len(T), 2 * 3 + 2, 6, 9)
    assert (ref[:, 3:6] != 0).any(axis=1).sum() > 50  # the case is not trivially empty
    np.testing.assert_allclose(fast, ref, rtol=0, atol=1e-12)
    if not w2:
        assert np.all(fast[:, 6] == 0)


def test_float32_close_to_reference():
    cam, pts, F2d, F3d, y2d, y3d, T = tiny_case(seed=3)
    fast = PoseCostVolume(pts, cam, F2d, F3d, y2d, y3d).volume(T).numpy()
    ref = reference_cost_volume(pts, cam, F2d, F3d, y2d, y3d, T)
    np.testing.assert_allclose(fast, ref, atol=1e-5)


def test_zoif_and_weights_on_hand_made_points():
    cam = PinholeCamera(4, 3, np.array([[2.0, 0, 1.5], [0, 2.0, 1.0], [0, 0, 1]]))
    # pixel (u=2, v=1): the ray (0.25, 0, 1); points at depths 2 and 4 land there, a third at pixel (0, 0)
    pts = np.array([[0.5, 0.0, 2.0], [1.0, 0.0, 4.0], [-3.0, -2.0, 4.0], [0.0, 0.0, -5.0]])
    F3d = np.array([[1.0, 2.0], [3.0, 4.0], [5.0, 6.0], [7.0, 8.0]])
    y3d = np.array([0.3, 0.9, 0.8, 1.0])
    F2d = np.zeros((2, 3, 4))
    y2d = np.full((3, 4), 0.25)
    vol = PoseCostVolume(pts, cam, F2d, F3d, y2d, y3d, F64).volume(np.eye(4)[None]).numpy()[0]
    np.testing.assert_allclose(vol[2:4, 1, 2], [(0 + 3) / 2, (0 + 4) / 2])  # ZOIF zeroes point 0, it still counts
    assert vol[5, 1, 2] == pytest.approx(0.3 + 0.9)  # W~3d is the sum of y3d
    np.testing.assert_allclose(vol[2:4, 0, 0], [5, 6])
    assert vol[5, 0, 0] == pytest.approx(0.8)
    assert np.all(vol[4] == 0.25)
    empty = np.ones((3, 4), bool)
    empty[1, 2] = empty[0, 0] = False
    assert np.all(vol[2:4][:, empty] == 0) and np.all(vol[5][empty] == 0)  # zero where no point lands
    no_zoif = PoseCostVolume(pts, cam, F2d, F3d, y2d, y3d, F64.replace(zoif=False)).volume(np.eye(4)[None])
    np.testing.assert_allclose(no_zoif[0, 2:4, 1, 2].numpy(), [2, 3])


def test_culling_and_chunking_do_not_change_the_result():
    cam, pts, F2d, F3d, y2d, y3d, T = tiny_case(seed=5, n=300)
    full = PoseCostVolume(pts, cam, F2d, F3d, y2d, y3d, F64.replace(cull=False)).volume(T)
    culled = PoseCostVolume(pts, cam, F2d, F3d, y2d, y3d, F64).volume(T)
    one_by_one = PoseCostVolume(pts, cam, F2d, F3d, y2d, y3d, F64.replace(chunk_elements=7)).volume(T, 1)
    capped = PoseCostVolume(pts, cam, F2d, F3d, y2d, y3d, F64.replace(memory_cap_bytes=2**16)).volume(T)
    for other in (culled, one_by_one, capped):
        assert torch.equal(full, other)


def test_culling_drops_points_that_never_land():
    cam, pts, *_ = tiny_case(seed=2, n=500)
    T = sample_candidates(np.eye(4), Level(trans_range_m=(0.1, 0.1, 0.1), trans_counts=(3, 3, 3))).T
    n_culled = sum(len(h.point) for h in project_hits(torch.as_tensor(pts), cam, T, cull=True))
    n_full = sum(len(h.point) for h in project_hits(torch.as_tensor(pts), cam, T, cull=False))
    assert n_culled == n_full > 0


class TinySimilarity(nn.Module):
    """1x1 conv, ReLU, 3x3 conv, mean: with the factored hooks."""

    def __init__(self, c_in, c1=4):
        super().__init__()
        torch.manual_seed(0)
        self.first = nn.Conv2d(c_in, c1, 1)
        self.rest = nn.Conv2d(c1, 1, 3, padding=1)

    def first_layer_linear(self):
        return self.first.weight[:, :, 0, 0], self.first.bias

    def forward_after_first(self, z):
        return self.rest(torch.relu(z)).mean(dim=(1, 2, 3))

    def forward(self, units):
        return self.forward_after_first(self.first(units))


@pytest.mark.parametrize("w2,w3", [(True, True), (False, False)])
def test_factored_first_layer_equals_naive(w2, w3):
    cam, pts, F2d, F3d, y2d, y3d, T = tiny_case(seed=1)
    cfg = F64.replace(use_w2d=w2, use_w3d=w3)
    vol = PoseCostVolume(pts, cam, F2d, F3d, y2d, y3d, cfg)
    net = TinySimilarity(vol.n_channels).double()
    with torch.no_grad():
        units = vol.volume(T)
        z_naive = net.first(units)
        first = vol.factored_first_layer(*net.first_layer_linear())
        z_fact = torch.empty_like(z_naive)
        for cand, z in first(T, max_candidates=4):
            z_fact[cand] = z
        np.testing.assert_allclose(z_fact.numpy(), z_naive.numpy(), atol=1e-12)
        np.testing.assert_allclose(net.forward_after_first(z_fact).numpy(), net(units).numpy(), atol=1e-12)


@pytest.mark.parametrize("cap", [256 * 2**20, 2**16])  # the (N, HW) dot table, and per-hit blocks without it
@pytest.mark.parametrize("zoif", [True, False])
def test_correlation_channel_is_the_dot_of_the_two_halves(cap, zoif):
    cam, pts, F2d, F3d, y2d, y3d, T = tiny_case(seed=2, n=400)
    cfg = F64.replace(zoif=zoif, memory_cap_bytes=cap)
    vol = PoseCostVolume(pts, cam, F2d, F3d, y2d, y3d, cfg, correlation=True)
    assert (vol._dot_table is not None) == (cap > 2**16)
    fast = vol.volume(T).numpy()
    ref = reference_cost_volume(pts, cam, F2d, F3d, y2d, y3d, T, cfg, correlation=True)
    assert fast.shape == (len(T), 2 * 3 + 3, 6, 9)
    np.testing.assert_allclose(fast, ref, rtol=0, atol=1e-12)
    # the last channel is F2d . F~3d pixel by pixel, and the first 2f + 2 channels are the seed's unit unchanged
    np.testing.assert_allclose(fast[:, -1], (fast[:, :3] * fast[:, 3:6]).sum(1), atol=1e-12)
    assert np.abs(fast[:, -1]).max() > 0.1
    plain = PoseCostVolume(pts, cam, F2d, F3d, y2d, y3d, cfg).volume(T).numpy()
    np.testing.assert_array_equal(fast[:, :-1], plain)


def test_factored_first_layer_with_correlation_equals_naive():
    cam, pts, F2d, F3d, y2d, y3d, T = tiny_case(seed=4)
    vol = PoseCostVolume(pts, cam, F2d, F3d, y2d, y3d, F64, correlation=True)
    net = TinySimilarity(vol.n_channels).double()
    with torch.no_grad():
        units = vol.volume(T)
        z_naive = net.first(units)
        first = vol.factored_first_layer(*net.first_layer_linear())
        for workers in (1, 2):
            z_fact = torch.empty_like(z_naive)
            for cand, z in first.map(T, lambda c, z, _t: (c, z.clone()), max_candidates=4, workers=workers):
                z_fact[cand] = z
            np.testing.assert_allclose(z_fact.numpy(), z_naive.numpy(), atol=1e-12)
        with pytest.raises(ValueError, match=r"\(c, 9\)"):
            vol.factored_first_layer(torch.zeros(2, 8, dtype=torch.float64), None)


def test_bad_shapes_name_what_they_got():
    cam, pts, F2d, F3d, y2d, y3d, T = tiny_case()
    with pytest.raises(ValueError, match=r"F2d must be \(f, 6, 9\)"):
        PoseCostVolume(pts, cam, F2d[:, :5], F3d, y2d, y3d)
    with pytest.raises(ValueError, match="F3d must be"):
        PoseCostVolume(pts, cam, F2d, F3d[:-1], y2d, y3d)
    with pytest.raises(ValueError, match="candidates must be"):
        PoseCostVolume(pts, cam, F2d, F3d, y2d, y3d).volume(np.eye(4))


def test_differentiable_volume_passes_gradcheck_and_the_default_detaches():
    cam, pts, F2d, F3d, y2d, y3d, T = tiny_case(seed=5, n=60)
    T = T[:4]
    leaves = [torch.tensor(a, requires_grad=True) for a in (F2d, F3d, y2d, y3d)]

    def volume(*x):
        return PoseCostVolume(pts, cam, *x, F64, correlation=True, differentiable=True).volume(T)

    assert torch.autograd.gradcheck(volume, leaves)  # the analytic gradient of the scatter-mean units
    same = PoseCostVolume(pts, cam, F2d, F3d, y2d, y3d, F64, correlation=True).volume(T)
    np.testing.assert_allclose(volume(*leaves).detach().numpy(), same.numpy(), rtol=0, atol=1e-12)
    assert not PoseCostVolume(pts, cam, *leaves, F64, correlation=True).volume(T).requires_grad
