"""Training losses, each returning a named dict of scalar tensors.

circle_loss   Eq. 2 of the paper, anchored in 2D pixels and in 3D points (γ = 10, Δp = 0.1, Δn = 1.4)
focal_loss    the binary focal loss (Lin et al.) on the ỹ2d and ỹ3d heads (Eq. 5)
similarity_ce the cross-entropy over the candidate scores with the candidate closest to the truth as target (Eq. 8)
expected_distance  the softmax-expected pose distance of the candidates (an addition to Eq. 8, off by default)
"""

from __future__ import annotations

import torch
import torch.nn.functional as F


def feature_distances(f2d: torch.Tensor, f3d: torch.Tensor) -> torch.Tensor:
    """f2d (Ns, f), f3d (Ns, f) -> d (Ns, Ns) with d[i, j] = ||f2d_i - f3d_j||_2."""
    d2 = (f2d * f2d).sum(-1)[:, None] + (f3d * f3d).sum(-1)[None, :] - 2.0 * f2d @ f3d.T  # (Ns, Ns)
    return torch.sqrt(d2.clamp_min(1e-12))


def circle_loss_from_distances(d: torch.Tensor, positive: torch.Tensor, gamma: float = 10.0, delta_p: float = 0.1,
                               delta_n: float = 1.4) -> torch.Tensor:
    """Eq. 2 for anchors along dim 0: d (A, K) distances, positive (A, K) bool -> mean over anchors (scalar).

    L = 1/A sum_i log[1 + sum_{j in pos} exp(θp (d_ij - Δp)) * sum_{k in neg} exp(θn (Δn - d_ik))],
    θp = γ [d_ij - Δp]_+, θn = γ [Δn - d_ik]_+. As in Sun et al.'s circle loss the adaptive weights are
    non-negative and carry no gradient (they only scale each pair's pull). Computed in log space for stability;
    an anchor with no positives or no negatives contributes log(1) = 0.
    """
    if d.shape != positive.shape:
        raise ValueError(f"d and positive must have the same shape, got {tuple(d.shape)} and {tuple(positive.shape)}")
    theta_p = (gamma * (d - delta_p)).clamp_min(0).detach()
    theta_n = (gamma * (delta_n - d)).clamp_min(0).detach()
    neg_inf = torch.finfo(d.dtype).min
    logit_p = torch.where(positive, theta_p * (d - delta_p), torch.full_like(d, neg_inf))
    logit_n = torch.where(~positive, theta_n * (delta_n - d), torch.full_like(d, neg_inf))
    lse_p = torch.logsumexp(logit_p, dim=1)  # (A,)
    lse_n = torch.logsumexp(logit_n, dim=1)  # (A,)
    has_both = positive.any(1) & (~positive).any(1)
    per_anchor = torch.where(has_both, F.softplus(lse_p + lse_n), torch.zeros_like(lse_p))
    return per_anchor.mean()


def circle_loss(f2d: torch.Tensor, f3d: torch.Tensor, uv: torch.Tensor, radius: float, gamma: float = 10.0,
                delta_p: float = 0.1, delta_n: float = 1.4) -> dict[str, torch.Tensor]:
    """Circle loss over Ns sampled in-frustum points and the pixels they truly project to.

    f2d: (Ns, f) 2D features at the pixels u_i; f3d: (Ns, f) features of the points p_i; uv: (Ns, 2) the true
    projections u_i (the same pixel units as ``radius``). Point j is a positive of pixel i when |u_i - u_j| <= radius.
    Returns {"circle_2d", "circle_3d", "circle"} (anchored in pixels, in points, and their sum).
    """
    if f2d.shape != f3d.shape or f2d.dim() != 2 or uv.shape != (f2d.shape[0], 2):
        raise ValueError(f"need f2d, f3d (Ns, f) and uv (Ns, 2); got {tuple(f2d.shape)}, {tuple(f3d.shape)}, "
                         f"{tuple(uv.shape)}")
    d = feature_distances(f2d, f3d)  # (Ns, Ns): pixel i vs point j
    positive = torch.cdist(uv, uv) <= radius  # (Ns, Ns), symmetric
    l2d = circle_loss_from_distances(d, positive, gamma, delta_p, delta_n)
    l3d = circle_loss_from_distances(d.T, positive.T, gamma, delta_p, delta_n)
    return {"circle_2d": l2d, "circle_3d": l3d, "circle": l2d + l3d}


def focal_loss(prob: torch.Tensor, target: torch.Tensor, alpha: float = 0.25, gamma: float = 2.0,
               mask: torch.Tensor | None = None) -> torch.Tensor:
    """Binary focal loss, mean over elements (or over ``mask``): prob and target of the same shape, prob in (0, 1).

    FL = -α_t (1 - p_t)^γ log p_t with p_t = p for target 1 and 1 - p for target 0, α_t = α or 1 - α.
    """
    if prob.shape != target.shape:
        raise ValueError(f"prob and target must have the same shape, got {tuple(prob.shape)}, {tuple(target.shape)}")
    t = target.to(prob.dtype)
    p = prob.clamp(1e-6, 1 - 1e-6)
    p_t = p * t + (1 - p) * (1 - t)
    a_t = alpha * t + (1 - alpha) * (1 - t)
    fl = -a_t * (1 - p_t) ** gamma * torch.log(p_t)
    if mask is not None:
        m = mask.to(prob.dtype)
        return (fl * m).sum() / m.sum().clamp_min(1.0)
    return fl.mean()


def focal_losses(y2d_pred: torch.Tensor, y2d: torch.Tensor, y3d_pred: torch.Tensor, y3d: torch.Tensor,
                 alpha: float = 0.25, gamma: float = 2.0) -> dict[str, torch.Tensor]:
    """Focal loss on both heads: {"focal_2d", "focal_3d", "focal"}."""
    f2 = focal_loss(y2d_pred, y2d, alpha, gamma)
    f3 = focal_loss(y3d_pred, y3d, alpha, gamma)
    return {"focal_2d": f2, "focal_3d": f3, "focal": f2 + f3}


def similarity_ce(scores: torch.Tensor, target: torch.Tensor) -> dict[str, torch.Tensor]:
    """Eq. 8: scores (B, M) over each sample's candidates, target (B,) index of the closest candidate.

    Returns {"similarity_ce", "similarity_top1"} (the second is the fraction ranked first, no gradient).
    """
    if scores.dim() != 2 or target.shape != (scores.shape[0],):
        raise ValueError(f"need scores (B, M) and target (B,), got {tuple(scores.shape)}, {tuple(target.shape)}")
    ce = F.cross_entropy(scores, target)
    top1 = (scores.argmax(1) == target).float().mean().detach()
    return {"similarity_ce": ce, "similarity_top1": top1}


def expected_distance(scores: torch.Tensor, distance: torch.Tensor) -> torch.Tensor:
    """Σ_i softmax(scores)_i · distance_i, mean over the batch: scores (B, M), distance (B, M) >= 0 (no gradient).

    Why: the cross-entropy of Eq. 8 counts every wrong candidate alike, so a net that cannot tell the truth from a
    candidate metres away loses no more than one that confuses it with a neighbour. This term charges probability
    by how far its candidate is, which is what RTE and RRE measure."""
    if scores.dim() != 2 or distance.shape != scores.shape:
        raise ValueError(f"need scores (B, M) and distance of the same shape, got {tuple(scores.shape)}, "
                         f"{tuple(distance.shape)}")
    p = torch.softmax(scores, dim=1)  # (B, M)
    return (p * distance.to(p.dtype).detach()).sum(1).mean()
