"""Losses against hand-computed tiny cases (numpy loops written straight from the paper's equations)."""

import math

import numpy as np
import pytest
import torch

from calib_app.mafree.model.losses import (
    circle_loss,
    circle_loss_from_distances,
    expected_distance,
    feature_distances,
    focal_loss,
    focal_losses,
    similarity_ce,
)

GAMMA, DP, DN = 10.0, 0.1, 1.4


def eq2_numpy(d: np.ndarray, pos: np.ndarray) -> float:
    """Eq. 2 literally: 1/A sum_i log[1 + sum_pos exp(θp (d - Δp)) * sum_neg exp(θn (Δn - d))]."""
    total = 0.0
    for i in range(d.shape[0]):
        sp = sum(math.exp(max(0.0, GAMMA * (d[i, j] - DP)) * (d[i, j] - DP)) for j in range(d.shape[1]) if pos[i, j])
        sn = sum(math.exp(max(0.0, GAMMA * (DN - d[i, k])) * (DN - d[i, k])) for k in range(d.shape[1])
                 if not pos[i, k])
        total += math.log(1.0 + sp * sn)
    return total / d.shape[0]


def test_circle_loss_two_pixels_three_points_by_hand():
    d = np.array([[0.3, 1.1, 0.9], [1.2, 0.5, 0.2]])
    pos = np.array([[True, False, False], [False, True, True]])
    # pixel 0: sp = exp(10*0.2*0.2) = exp(0.4); sn = exp(10*.3*.3) + exp(10*.5*.5) = exp(0.9) + exp(2.5)
    by_hand_0 = math.log(1 + math.exp(0.4) * (math.exp(0.9) + math.exp(2.5)))
    # pixel 1: sp = exp(10*.4*.4) + exp(10*.1*.1) = exp(1.6) + exp(0.1); sn = exp(10*.2*.2) = exp(0.4)
    by_hand_1 = math.log(1 + (math.exp(1.6) + math.exp(0.1)) * math.exp(0.4))
    expected = (by_hand_0 + by_hand_1) / 2
    assert eq2_numpy(d, pos) == pytest.approx(expected, rel=1e-12)
    got = circle_loss_from_distances(torch.tensor(d), torch.tensor(pos), GAMMA, DP, DN)
    assert float(got) == pytest.approx(expected, rel=1e-9)


def test_circle_loss_weights_clamp_at_zero_and_empty_sets():
    # a positive already closer than Δp and a negative farther than Δn weigh exp(0) = 1 (θ clamped at 0)
    d = torch.tensor([[0.05, 1.5]], dtype=torch.float64)
    pos = torch.tensor([[True, False]])
    assert float(circle_loss_from_distances(d, pos)) == pytest.approx(math.log(2.0), rel=1e-9)
    # an anchor without negatives contributes 0
    assert float(circle_loss_from_distances(d[:, :1], pos[:, :1])) == 0.0


def test_circle_loss_from_features_and_projections():
    rng = np.random.default_rng(0)
    f2d = rng.normal(size=(3, 4))
    f3d = rng.normal(size=(3, 4))
    f2d /= np.linalg.norm(f2d, axis=1, keepdims=True)
    f3d /= np.linalg.norm(f3d, axis=1, keepdims=True)
    uv = np.array([[0.0, 0.0], [0.5, 0.0], [5.0, 5.0]])  # points 0 and 1 within r = 1 of each other
    d = np.linalg.norm(f2d[:, None] - f3d[None], axis=-1)
    pos = np.linalg.norm(uv[:, None] - uv[None], axis=-1) <= 1.0
    out = circle_loss(torch.tensor(f2d), torch.tensor(f3d), torch.tensor(uv), radius=1.0)
    assert float(out["circle_2d"]) == pytest.approx(eq2_numpy(d, pos), rel=1e-9)
    assert float(out["circle_3d"]) == pytest.approx(eq2_numpy(d.T, pos.T), rel=1e-9)
    assert float(out["circle"]) == pytest.approx(float(out["circle_2d"] + out["circle_3d"]))
    assert np.allclose(feature_distances(torch.tensor(f2d), torch.tensor(f3d)).numpy(), d, atol=1e-6)


def test_circle_loss_prefers_matching_features():
    f = torch.nn.functional.normalize(torch.randn(6, 8, dtype=torch.float64), dim=1)
    uv = torch.tensor([[float(3 * i), 0.0] for i in range(6)], dtype=torch.float64)
    matched = circle_loss(f, f.clone(), uv, 1.0)["circle"]
    shuffled = circle_loss(f, f[torch.tensor([1, 2, 3, 4, 5, 0])], uv, 1.0)["circle"]
    assert float(matched) < float(shuffled)


def test_focal_loss_known_values():
    p = torch.tensor([0.9, 0.2], dtype=torch.float64)
    t = torch.tensor([1.0, 0.0], dtype=torch.float64)
    a = 0.25 * 0.1 ** 2 * -math.log(0.9)  # target 1: α (1 - p)^2 (-log p)
    b = 0.75 * 0.2 ** 2 * -math.log(0.8)  # target 0: (1 - α) p^2 (-log(1 - p))
    assert float(focal_loss(p, t)) == pytest.approx((a + b) / 2, rel=1e-9)
    # γ = 0 and α = 0.5 is half the binary cross-entropy
    bce = float(torch.nn.functional.binary_cross_entropy(p, t))
    assert float(focal_loss(p, t, alpha=0.5, gamma=0.0)) == pytest.approx(bce / 2, rel=1e-9)
    out = focal_losses(p[None], t[None], p, t)
    assert set(out) == {"focal_2d", "focal_3d", "focal"}
    assert float(out["focal"]) == pytest.approx(a + b, rel=1e-9)


def test_similarity_ce_known_value():
    s = torch.tensor([[1.0, 2.0, 3.0]], dtype=torch.float64)
    out = similarity_ce(s, torch.tensor([2]))
    expected = -math.log(math.exp(3) / (math.exp(1) + math.exp(2) + math.exp(3)))
    assert float(out["similarity_ce"]) == pytest.approx(expected, rel=1e-9)
    assert float(out["similarity_top1"]) == 1.0
    assert float(similarity_ce(s, torch.tensor([0]))["similarity_top1"]) == 0.0


def test_expected_distance_known_value_and_gradient():
    s = torch.tensor([[0.0, math.log(3.0)], [0.0, 0.0]], dtype=torch.float64, requires_grad=True)
    d = torch.tensor([[2.0, 4.0], [1.0, 5.0]], dtype=torch.float64)
    out = expected_distance(s, d)
    assert float(out.detach()) == pytest.approx((0.25 * 2 + 0.75 * 4 + 0.5 * 1 + 0.5 * 5) / 2, rel=1e-12)
    out.backward()
    # d/ds_i = p_i (d_i - E[d]) / B: raising the nearer candidate's score lowers the loss
    assert float(s.grad[0, 0]) == pytest.approx(0.25 * (2 - 3.5) / 2, rel=1e-12)
    assert float(s.grad[1, 0]) < 0 < float(s.grad[1, 1])
    with pytest.raises(ValueError, match="same shape"):
        expected_distance(torch.zeros(2, 3), torch.zeros(2, 2))


def test_losses_reject_bad_shapes():
    with pytest.raises(ValueError, match="same shape"):
        focal_loss(torch.zeros(3), torch.zeros(4))
    with pytest.raises(ValueError, match="scores"):
        similarity_ce(torch.zeros(3), torch.tensor([0]))
    with pytest.raises(ValueError, match="uv"):
        circle_loss(torch.zeros(3, 2), torch.zeros(3, 2), torch.zeros(2, 2), 1.0)
