"""The pseudo-siamese, multi-scale backbone: an image CNN with a feature pyramid, a point encoder, cross-attention.

Image branch: a ResNet-style CNN down to 1/16 scale, then a feature pyramid back up to 1/4 scale.
Point branch: PointNet++-style set abstraction (random sampling + kNN grouping) over three levels, then feature
propagation (3-NN inverse-distance interpolation) back to every input point.
Between them, on the coarsest tokens (1/16 image cells and the last point level), a few cross-attention layers
exchange information in both directions.

The point branch is built to be invariant to the registration problem's symmetry: rotations about the camera's
vertical axis (y) and translations on the ground (x, z). It only sees heights (y), distances and local shape
statistics (eigenvalues, verticality of normals), never absolute x/z or horizontal directions. So features need no
augmentation to learn that symmetry, and the candidate poses of the retrieval change nothing but the projection.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

FEATURE_STRIDES = (2, 4)  # F2d at 1/2 or 1/4 of the image (FeaturePyramid)
IMAGENET_MEAN = (0.485, 0.456, 0.406)
IMAGENET_STD = (0.229, 0.224, 0.225)


# ------------------------------------------------------------------------------------------------------------ image
class BasicBlock(nn.Module):
    """ResNet basic block: two 3x3 convs with a (strided) shortcut."""

    def __init__(self, c_in: int, c_out: int, stride: int = 1):
        super().__init__()
        self.conv1 = nn.Conv2d(c_in, c_out, 3, stride, 1, bias=False)
        self.bn1 = nn.BatchNorm2d(c_out)
        self.conv2 = nn.Conv2d(c_out, c_out, 3, 1, 1, bias=False)
        self.bn2 = nn.BatchNorm2d(c_out)
        self.short = None
        if stride != 1 or c_in != c_out:
            self.short = nn.Sequential(nn.Conv2d(c_in, c_out, 1, stride, bias=False), nn.BatchNorm2d(c_out))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        y = F.relu(self.bn1(self.conv1(x)))
        y = self.bn2(self.conv2(y))
        return F.relu(y + (x if self.short is None else self.short(x)))


class ImageEncoder(nn.Module):
    """Image (B, 3, H, W) in [0, 1] -> pyramid {2: (B, c0, H/2, W/2), 4: ..., 8: ..., 16: (B, c3, H/16, W/16)}."""

    def __init__(self, channels: tuple[int, int, int, int]):
        super().__init__()
        c0, c1, c2, c3 = channels
        self.stem = nn.Sequential(nn.Conv2d(3, c0, 3, 2, 1, bias=False), nn.BatchNorm2d(c0), nn.ReLU(inplace=True))
        self.layer1 = BasicBlock(c0, c1, 2)
        self.layer2 = BasicBlock(c1, c2, 2)
        self.layer3 = BasicBlock(c2, c3, 2)
        self.register_buffer("mean", torch.tensor(IMAGENET_MEAN).view(1, 3, 1, 1), persistent=False)
        self.register_buffer("std", torch.tensor(IMAGENET_STD).view(1, 3, 1, 1), persistent=False)

    def forward(self, image: torch.Tensor) -> dict[int, torch.Tensor]:
        x = (image - self.mean) / self.std
        s2 = self.stem(x)
        s4 = self.layer1(s2)
        s8 = self.layer2(s4)
        s16 = self.layer3(s8)
        return {2: s2, 4: s4, 8: s8, 16: s16}


class FeaturePyramid(nn.Module):
    """Top-down pathway with lateral 1x1 convs: coarse (B, c3, H/16, W/16) + laterals -> (B, width, H/s, W/s),
    s = ``stride`` (4, or 2 for one more level from the stem's features).

    The 1/2 level is residual on the upsampled 1/4 output, its last BatchNorm starting at zero scale: a stride-2
    network made from a stride-4 one starts out computing exactly the upsampled stride-4 features.
    """

    def __init__(self, channels: tuple[int, int, int, int], width: int, stride: int = 4):
        super().__init__()
        if stride not in FEATURE_STRIDES:
            raise ValueError(f"feature_stride must be 2 or 4, got {stride}")
        c0, c1, c2, c3 = channels
        self.stride = stride
        self.lat16 = nn.Conv2d(c3, width, 1)
        self.lat8 = nn.Conv2d(c2, width, 1)
        self.lat4 = nn.Conv2d(c1, width, 1)
        self.smooth8 = nn.Sequential(nn.Conv2d(width, width, 3, 1, 1, bias=False), nn.BatchNorm2d(width), nn.ReLU(True))
        self.smooth4 = nn.Sequential(nn.Conv2d(width, width, 3, 1, 1, bias=False), nn.BatchNorm2d(width), nn.ReLU(True))
        if stride == 2:
            self.lat2 = nn.Conv2d(c0, width, 1)
            self.smooth2 = nn.Sequential(nn.Conv2d(width, width, 3, 1, 1, bias=False), nn.BatchNorm2d(width),
                                         nn.ReLU(True), nn.Conv2d(width, width, 3, 1, 1, bias=False),
                                         nn.BatchNorm2d(width))
            nn.init.zeros_(self.smooth2[-1].weight)

    def forward(self, pyr: dict[int, torch.Tensor], coarse: torch.Tensor) -> torch.Tensor:
        x = self.lat16(coarse)
        x = F.interpolate(x, size=pyr[8].shape[-2:], mode="bilinear", align_corners=False) + self.lat8(pyr[8])
        x = self.smooth8(x)
        x = F.interpolate(x, size=pyr[4].shape[-2:], mode="bilinear", align_corners=False) + self.lat4(pyr[4])
        x = self.smooth4(x)
        if self.stride == 4:
            return x
        up = F.interpolate(x, size=pyr[2].shape[-2:], mode="bilinear", align_corners=False)  # (B, width, H/2, W/2)
        return F.relu(up + self.smooth2(up + self.lat2(pyr[2])))  # up >= 0 (post-ReLU): relu(up + 0) = up at init


# ------------------------------------------------------------------------------------------------------------ points
def knn_indices(query: torch.Tensor, ref: torch.Tensor, k: int, chunk: int = 4096) -> torch.Tensor:
    """Indices (B, M, k) of the k nearest ``ref`` (B, N, 3) points of each ``query`` (B, M, 3), chunked over M."""
    k = min(k, ref.shape[1])
    out = []
    for s in range(0, query.shape[1], chunk):
        d = torch.cdist(query[:, s:s + chunk], ref)  # (B, m, N)
        out.append(d.topk(k, dim=-1, largest=False).indices)  # (B, m, k)
    return torch.cat(out, dim=1)


def gather_points(x: torch.Tensor, idx: torch.Tensor) -> torch.Tensor:
    """x (B, N, C), idx (B, ...) -> (B, ..., C)."""
    B = x.shape[0]
    flat = idx.reshape(B, -1)  # (B, M*k)
    g = torch.gather(x, 1, flat.unsqueeze(-1).expand(-1, -1, x.shape[-1]))  # (B, M*k, C)
    return g.reshape(*idx.shape, x.shape[-1])  # (B, ..., C)


def sample_indices(n: int, m: int, batch: int, device: torch.device, seed: int = 0) -> torch.Tensor:
    """(B, m) random subset indices of range(n); seeded, so a forward pass is deterministic for a given input."""
    g = torch.Generator().manual_seed(seed)
    idx = torch.stack([torch.randperm(n, generator=g)[:m] for _ in range(batch)])  # (B, m)
    return idx.to(device)


def invariant_offsets(rel: torch.Tensor) -> torch.Tensor:
    """Offsets (..., 3) in the camera frame -> features (..., 3) invariant to yaw: (dy, horizontal dist, 3D dist)."""
    dh = torch.sqrt(rel[..., 0] ** 2 + rel[..., 2] ** 2 + 1e-12)
    d = torch.sqrt(dh ** 2 + rel[..., 1] ** 2)
    return torch.stack([rel[..., 1], dh, d], dim=-1)


def local_shape(rel: torch.Tensor) -> torch.Tensor:
    """Neighbourhood offsets (B, M, k, 3) -> yaw-invariant shape features (B, M, 5).

    Normalised covariance eigenvalues (scatter, linearity cue, planarity cue) and |y| of the normal and of the
    principal direction (is the surface horizontal, is the structure vertical).
    """
    c = rel - rel.mean(dim=2, keepdim=True)
    cov = c.transpose(-1, -2) @ c / rel.shape[2]  # (B, M, 3, 3)
    cov = cov + 1e-6 * torch.eye(3, device=rel.device, dtype=rel.dtype)
    evals, evecs = torch.linalg.eigh(cov)  # ascending; (B, M, 3), (B, M, 3, 3)
    s = evals.sum(-1, keepdim=True).clamp_min(1e-9)
    normal_y = evecs[..., 1, 0].abs()  # y-component of the smallest-eigenvalue direction
    principal_y = evecs[..., 1, 2].abs()
    return torch.cat([evals / s, normal_y[..., None], principal_y[..., None]], dim=-1)


def mlp(dims: list[int], last_act: bool = True) -> nn.Sequential:
    layers: list[nn.Module] = []
    for i in range(len(dims) - 1):
        layers.append(nn.Linear(dims[i], dims[i + 1]))
        if i < len(dims) - 2 or last_act:
            layers.append(nn.LayerNorm(dims[i + 1]))
            layers.append(nn.ReLU(inplace=True))
    return nn.Sequential(*layers)


class SetAbstraction(nn.Module):
    """Group k neighbours around sampled centres, run a shared MLP on [invariant offsets, features], max-pool."""

    def __init__(self, c_in: int, c_out: int, k: int, with_shape: bool):
        super().__init__()
        self.k = k
        self.with_shape = with_shape
        self.mlp = mlp([c_in + 3 + (5 if with_shape else 0), c_out, c_out])

    def forward(self, xyz: torch.Tensor, feats: torch.Tensor, centres: torch.Tensor
                ) -> tuple[torch.Tensor, torch.Tensor]:
        """xyz (B, N, 3), feats (B, N, C), centres (B, M) indices -> (xyz (B, M, 3), feats (B, M, c_out))."""
        cxyz = gather_points(xyz, centres)  # (B, M, 3)
        nbr = knn_indices(cxyz, xyz, self.k)  # (B, M, k)
        rel = gather_points(xyz, nbr) - cxyz[:, :, None]  # (B, M, k, 3)
        parts = [invariant_offsets(rel), gather_points(feats, nbr)]
        if self.with_shape:
            parts.append(local_shape(rel)[:, :, None].expand(-1, -1, rel.shape[2], -1))  # (B, M, k, 5)
        x = self.mlp(torch.cat(parts, dim=-1))  # (B, M, k, c_out)
        return cxyz, x.max(dim=2).values


class FeaturePropagation(nn.Module):
    """Interpolate coarse features onto fine points (3-NN, inverse distance), concat the skip, shared MLP."""

    def __init__(self, c_coarse: int, c_skip: int, c_out: int):
        super().__init__()
        self.mlp = mlp([c_coarse + c_skip, c_out, c_out])

    def forward(self, xyz_f: torch.Tensor, xyz_c: torch.Tensor, feat_c: torch.Tensor, skip: torch.Tensor
                ) -> torch.Tensor:
        """xyz_f (B, N, 3), xyz_c (B, M, 3), feat_c (B, M, C), skip (B, N, S) -> (B, N, c_out)."""
        idx = knn_indices(xyz_f, xyz_c, 3)  # (B, N, 3)
        d = (gather_points(xyz_c, idx) - xyz_f[:, :, None]).norm(dim=-1)  # (B, N, 3)
        w = 1.0 / (d + 1e-6)
        w = w / w.sum(-1, keepdim=True)
        interp = (gather_points(feat_c, idx) * w[..., None]).sum(2)  # (B, N, C)
        return self.mlp(torch.cat([interp, skip], dim=-1))


class PointEncoder(nn.Module):
    """Points (B, N, 3) in a camera-like frame (y down) -> coarse tokens and the levels needed to decode them."""

    def __init__(self, channels: tuple[int, int, int], ratios: tuple[int, int, int], k: int, height_scale: float):
        super().__init__()
        self.ratios = ratios
        self.height_scale = height_scale
        c1, c2, c3 = channels
        self.sa1 = SetAbstraction(1, c1, k, with_shape=True)
        self.sa2 = SetAbstraction(c1, c2, k, with_shape=False)
        self.sa3 = SetAbstraction(c2, c3, k, with_shape=False)

    def forward(self, xyz: torch.Tensor) -> list[tuple[torch.Tensor, torch.Tensor]]:
        """Returns [(xyz_l, feat_l)] for levels 0..3; level 0 has the raw height as its only feature."""
        B, N, _ = xyz.shape
        levels = [(xyz, xyz[..., 1:2] / self.height_scale)]  # height is yaw- and ground-translation-invariant
        sa = (self.sa1, self.sa2, self.sa3)
        for i, (layer, r) in enumerate(zip(sa, self.ratios)):
            px, pf = levels[-1]
            m = max(1, px.shape[1] // r)
            centres = sample_indices(px.shape[1], m, B, xyz.device, seed=i)
            levels.append(layer(px, pf, centres))
        return levels


class PointDecoder(nn.Module):
    """Feature propagation from the coarsest level back to every input point: -> (B, N, width)."""

    def __init__(self, channels: tuple[int, int, int], c_coarse: int, width: int):
        super().__init__()
        c1, c2, _ = channels
        self.fp3 = FeaturePropagation(c_coarse, c2, c2)
        self.fp2 = FeaturePropagation(c2, c1, c1)
        self.fp1 = FeaturePropagation(c1, 1, width)

    def forward(self, levels: list[tuple[torch.Tensor, torch.Tensor]], coarse: torch.Tensor) -> torch.Tensor:
        (x0, f0), (x1, f1), (x2, f2), (x3, _) = levels
        h = self.fp3(x2, x3, coarse, f2)
        h = self.fp2(x1, x2, h, f1)
        return self.fp1(x0, x1, h, f0)


# --------------------------------------------------------------------------------------------------------- attention
class CrossAttentionLayer(nn.Module):
    """Image tokens attend to point tokens and point tokens to image tokens, each followed by an FFN (pre-norm)."""

    def __init__(self, dim: int, heads: int):
        super().__init__()
        self.n_img, self.n_pts = nn.LayerNorm(dim), nn.LayerNorm(dim)
        self.img_from_pts = nn.MultiheadAttention(dim, heads, batch_first=True)
        self.pts_from_img = nn.MultiheadAttention(dim, heads, batch_first=True)
        self.ffn_img = nn.Sequential(nn.LayerNorm(dim), nn.Linear(dim, 2 * dim), nn.ReLU(True), nn.Linear(2 * dim, dim))
        self.ffn_pts = nn.Sequential(nn.LayerNorm(dim), nn.Linear(dim, 2 * dim), nn.ReLU(True), nn.Linear(2 * dim, dim))

    def forward(self, img: torch.Tensor, pts: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """img (B, Ti, D), pts (B, Tp, D) -> both updated."""
        a, b = self.n_img(img), self.n_pts(pts)
        img = img + self.img_from_pts(a, b, b, need_weights=False)[0]
        pts = pts + self.pts_from_img(b, a, a, need_weights=False)[0]
        return img + self.ffn_img(img), pts + self.ffn_pts(pts)


def sincos_2d(h: int, w: int, dim: int, device: torch.device) -> torch.Tensor:
    """Fixed 2D sine-cosine position code (h*w, dim) for the image tokens (the image grid is known)."""
    q = dim // 4
    freq = 1.0 / (100.0 ** (torch.arange(q, device=device, dtype=torch.float32) / max(q, 1)))
    ys, xs = torch.meshgrid(torch.arange(h, device=device, dtype=torch.float32),
                            torch.arange(w, device=device, dtype=torch.float32), indexing="ij")
    ay, ax = ys.reshape(-1, 1) * freq, xs.reshape(-1, 1) * freq  # (h*w, q)
    pe = torch.cat([ay.sin(), ay.cos(), ax.sin(), ax.cos()], dim=1)  # (h*w, 4q)
    return F.pad(pe, (0, dim - pe.shape[1]))


# ---------------------------------------------------------------------------------------------------------- backbone
class Backbone(nn.Module):
    """Pseudo-siamese backbone: image (B, 3, H, W), points (B, N, 3) -> unnormalised per-pixel and per-point features.

    forward returns {"f2d": (B, width, H/s, W/s), "f3d": (B, N, width)} (s = ``feature_stride``, 4 or 2); the
    heads and the L2 normalisation are in ``calib_app.mafree.model.heads`` / ``mafree``.
    """

    def __init__(self, image_channels: tuple[int, int, int, int], point_channels: tuple[int, int, int],
                 point_ratios: tuple[int, int, int], knn: int, attn_dim: int, attn_heads: int, attn_layers: int,
                 width: int, height_scale: float = 2.0, feature_stride: int = 4):
        super().__init__()
        self.image = ImageEncoder(image_channels)
        self.points = PointEncoder(point_channels, point_ratios, knn, height_scale)
        self.img_in = nn.Linear(image_channels[3], attn_dim)
        self.pts_in = nn.Linear(point_channels[2], attn_dim)
        self.attn = nn.ModuleList([CrossAttentionLayer(attn_dim, attn_heads) for _ in range(attn_layers)])
        self.img_out = nn.Linear(attn_dim, image_channels[3])
        self.pts_out = nn.Linear(attn_dim, point_channels[2])
        self.fpn = FeaturePyramid(image_channels, width, feature_stride)
        self.decoder = PointDecoder(point_channels, point_channels[2], width)
        self.attn_dim = attn_dim

    def forward(self, image: torch.Tensor, points: torch.Tensor) -> dict[str, torch.Tensor]:
        if image.dim() != 4 or image.shape[1] != 3:
            raise ValueError(f"image must be (B, 3, H, W), got {tuple(image.shape)}")
        if points.dim() != 3 or points.shape[-1] != 3 or points.shape[0] != image.shape[0]:
            raise ValueError(f"points must be (B, N, 3) with the image's batch size, got {tuple(points.shape)}")
        pyr = self.image(image)
        levels = self.points(points)
        c16 = pyr[16]
        B, C, h, w = c16.shape
        img_tok = self.img_in(c16.flatten(2).transpose(1, 2))  # (B, h*w, D)
        img_tok = img_tok + sincos_2d(h, w, self.attn_dim, image.device)[None]
        pts_tok = self.pts_in(levels[3][1])  # (B, Tp, D)
        for layer in self.attn:
            img_tok, pts_tok = layer(img_tok, pts_tok)
        c16 = c16 + self.img_out(img_tok).transpose(1, 2).reshape(B, C, h, w)  # (B, C, h, w)
        p3 = levels[3][1] + self.pts_out(pts_tok)
        return {"f2d": self.fpn(pyr, c16), "f3d": self.decoder(levels, p3)}


def count_parameters(module: nn.Module) -> int:
    return sum(p.numel() for p in module.parameters())


__all__ = ["Backbone", "knn_indices", "count_parameters"]
