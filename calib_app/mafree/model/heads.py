"""The two classification heads: ỹ2d (a pixel is hit by at least one point) and ỹ3d (a point lies in the frustum)."""

from __future__ import annotations

import torch
from torch import nn


class PixelHead(nn.Module):
    """Pixel features (B, C, H, W) -> ỹ2d (B, H, W) in (0, 1)."""

    def __init__(self, c_in: int, hidden: int = 16):
        super().__init__()
        self.net = nn.Sequential(nn.Conv2d(c_in, hidden, 3, 1, 1), nn.ReLU(inplace=True), nn.Conv2d(hidden, 1, 1))

    def forward(self, f2d: torch.Tensor) -> torch.Tensor:
        return torch.sigmoid(self.net(f2d))[:, 0]


class PointHead(nn.Module):
    """Point features (B, N, C) -> ỹ3d (B, N) in (0, 1)."""

    def __init__(self, c_in: int, hidden: int = 16):
        super().__init__()
        self.net = nn.Sequential(nn.Linear(c_in, hidden), nn.ReLU(inplace=True), nn.Linear(hidden, 1))

    def forward(self, f3d: torch.Tensor) -> torch.Tensor:
        return torch.sigmoid(self.net(f3d))[..., 0]
