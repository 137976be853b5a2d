"""The network: shapes, normalisation, heads, the symmetry the point branch is built to have, F_s and checkpoints."""

import numpy as np
import pytest
import torch

from calib_app.errors import InputError
from calib_app.geometry.se3 import rot_y
from calib_app.mafree.model import MaFreeI2P, ModelConfig, SimilarityNet, build_model, load_model

TINY = ModelConfig(feat_dim=8, image_channels=(8, 8, 16, 16), point_channels=(8, 16, 16), knn=8, attn_dim=16,
                   attn_heads=2, attn_layers=1)


def _inputs(b=2, n=512, h=32, w=64, seed=0):
    g = torch.Generator().manual_seed(seed)
    return torch.rand(b, 3, h, w, generator=g), torch.randn(b, n, 3, generator=g) * 5


def test_forward_shapes_normalised_and_heads_are_probabilities():
    torch.manual_seed(0)
    model = MaFreeI2P(TINY)
    image, points = _inputs()
    out = model(image, points)
    assert out["F2d"].shape == (2, 8, 8, 16)
    assert out["F3d"].shape == (2, 512, 8)
    assert out["y2d"].shape == (2, 8, 16)
    assert out["y3d"].shape == (2, 512)
    assert torch.allclose(out["F2d"].norm(dim=1), torch.ones(2, 8, 16), atol=1e-5)
    assert torch.allclose(out["F3d"].norm(dim=-1), torch.ones(2, 512), atol=1e-5)
    for k in ("y2d", "y3d"):
        assert float(out[k].detach().min()) > 0.0 and float(out[k].detach().max()) < 1.0


def test_stride_2_network_starts_as_the_upsampled_stride_4_one_and_then_differs():
    """feature_stride 2 adds a 1/2-scale pyramid level; with a stride-4 network's weights and the new level fresh,
    F2d is exactly the bilinear upsampling of the stride-4 F2d (the level is residual, zero-scaled); once the new
    level's weights move, it is not (a real change in the output, not an unused branch)."""
    import torch.nn.functional as F

    torch.manual_seed(0)
    m4 = MaFreeI2P(TINY).eval()
    m2 = MaFreeI2P(TINY.replace(feature_stride=2)).eval()
    missing, unexpected = m2.load_state_dict(m4.state_dict(), strict=False)
    assert not unexpected and missing and all(k.startswith("backbone.fpn.") and ("lat2" in k or "smooth2" in k)
                                              for k in missing)
    image, points = _inputs()
    with torch.no_grad():
        f4, f2 = m4.backbone(image, points)["f2d"], m2.backbone(image, points)["f2d"]
        assert f4.shape == (2, 8, 8, 16) and f2.shape == (2, 8, 16, 32)
        up = F.interpolate(f4, size=(16, 32), mode="bilinear", align_corners=False)
        torch.testing.assert_close(f2, up)
        out = m2(image, points)
        assert out["F2d"].shape == (2, 8, 16, 32) and out["y2d"].shape == (2, 16, 32)
        m2.backbone.fpn.smooth2[-1].weight.fill_(1.0)
        assert (m2.backbone(image, points)["f2d"] - up).abs().max() > 1e-3
    with pytest.raises(ValueError, match="feature_stride must be 2 or 4"):
        TINY.replace(feature_stride=8)


def test_features_is_the_unbatched_engine_interface():
    torch.manual_seed(0)
    model = MaFreeI2P(TINY)
    image, points = _inputs(b=1)
    feats = model.features(image, points[0])
    assert feats["F2d"].shape == (8, 8, 16) and feats["F3d"].shape == (512, 8)
    assert feats["y2d"].shape == (8, 16) and feats["y3d"].shape == (512,)
    assert model.training  # restored
    with pytest.raises(ValueError, match="points must be"):
        model.features(image, points)
    with pytest.raises(ValueError, match="multiples of 16"):
        model(torch.rand(1, 3, 30, 64), points[:1])


def test_point_features_invariant_to_yaw_and_ground_translation():
    """The registration problem's symmetry (rotation about camera y, translation in x/z) leaves F3d unchanged."""
    torch.manual_seed(0)
    model = MaFreeI2P(TINY).eval()
    image, points = _inputs(b=1)
    T = torch.from_numpy(rot_y(1.3)).float()
    moved = points @ T.T + torch.tensor([4.0, 0.0, -7.0])
    with torch.no_grad():
        a = model(image, points)["F3d"]
        b = model(image, moved)["F3d"]
        c = model(image, points + torch.tensor([0.0, 0.5, 0.0]))["F3d"]  # a height change is seen
    assert torch.allclose(a, b, atol=2e-4)
    assert not torch.allclose(a, c, atol=1e-3)


def test_similarity_net_has_ten_convs_and_factored_path_matches():
    net = SimilarityNet(8)
    convs = [m for m in net.modules() if isinstance(m, torch.nn.Conv2d)]
    assert len(convs) == 10
    assert net.first.kernel_size == (1, 1)
    units = torch.randn(5, 18, 20, 64)
    w, b = net.first_layer_linear()
    z = torch.einsum("oc,mchw->mohw", w, units) + b[None, :, None, None]
    assert torch.allclose(net(units), net.forward_after_first(z), atol=1e-5)
    assert net(units).shape == (5,)
    # cheap enough for the engine's 9 x 729 candidates at 40 x 128 (multiply-adds per candidate)
    assert SimilarityNet(32).flops(40, 128) < 25e6
    with pytest.raises(ValueError, match="10 conv layers"):
        SimilarityNet(8, channels=(8, 8))


def test_similarity_net_matches_engine_factored_cost_volume():
    from calib_app.geometry.camera import PinholeCamera
    from calib_app.mafree.cost_volume import PoseCostVolume

    rng = np.random.default_rng(0)
    cam = PinholeCamera(16, 8, np.array([[10.0, 0, 7.5], [0, 10.0, 3.5], [0, 0, 1]]))
    pts = np.c_[rng.uniform(-3, 3, (300, 2)), rng.uniform(2, 8, 300)]
    F2d = torch.nn.functional.normalize(torch.randn(8, 8, 16), dim=0)
    F3d = torch.nn.functional.normalize(torch.randn(300, 8), dim=1)
    y2d, y3d = torch.rand(8, 16), torch.rand(300)
    T = np.tile(np.eye(4), (4, 1, 1))
    T[:, 0, 3] = [0.0, 0.2, -0.3, 0.5]
    net = SimilarityNet(8).eval()
    vol = PoseCostVolume(pts, cam, F2d, F3d, y2d, y3d)
    with torch.no_grad():
        full = net(vol.volume(T))
        fac = torch.empty(4)
        w, b = net.first_layer_linear()
        for cand, z in vol.factored_first_layer(w, b)(T):
            fac[cand] = net.forward_after_first(z.contiguous())
    assert torch.allclose(full, fac, atol=1e-4)


def test_presets_and_checkpoint_round_trip(tmp_path):
    from calib_app.train import TrainConfig, save_checkpoint

    assert build_model("small").feat_dim == 32
    with pytest.raises(ValueError, match="unknown model preset"):
        build_model("huge")
    torch.manual_seed(0)
    model = MaFreeI2P(TINY)
    path = save_checkpoint(tmp_path / "m.pt", model, TrainConfig(model=TINY), None, 3, 0, 0, 7, [])
    raw = torch.load(path, weights_only=True)
    assert raw["model_config"]["feat_dim"] == 8 and raw["global_step"] == 7
    loaded = load_model(path)
    assert not loaded.training
    image, points = _inputs(b=1)
    model.eval()
    with torch.no_grad():
        assert torch.allclose(model(image, points)["F3d"], loaded(image, points)["F3d"])
    (tmp_path / "bad.pt").write_bytes(b"not a checkpoint")
    with pytest.raises(InputError, match="not a loadable"):
        load_model(tmp_path / "bad.pt")
    with pytest.raises(InputError, match="no such"):
        load_model(tmp_path / "missing.pt")
