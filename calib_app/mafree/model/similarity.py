"""F_s, the similarity network: one cost-volume unit [F2d, F̃3d, W2d, W̃3d] (C = 2f + 2, H, W) -> one score.

With ``correlation=True`` the unit has one more channel, F2d . F̃3d per pixel (C = 2f + 3; see
``calib_app.mafree.cost_volume``): the 1x1 first layer is linear, so without it F_s cannot form the product
of the two feature halves that matching rests on.

Ten conv layers, built to be cheap because the engine scores thousands of candidates per iteration:
    1     1x1 conv C -> c1 (linear in its input, so the engine may apply it to F2d once and to the 3D features
          *before* the scatter-mean: a linear map commutes with a mean; see ``first_layer`` / ``forward_after_first``)
    2..9  3x3 convs, strided where ``strides`` says, shrinking the map quickly
    10    1x1 conv on the globally average-pooled map -> the score.
``flops(H, W)`` counts multiply-adds per candidate.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

# Narrow layers (8..16 channels) on the large maps, wide ones (64) only after three stride-2 steps: the engine runs F_s
# on thousands of candidates, and convs this small are memory-bound below ~32 channels, so widening the late, small
# maps costs little time and buys capacity (measured: 69% of the GEMM bound vs 25% for a 16-8-16-24-32 net,
# `calib-app bench`).
FS_CHANNELS = (8, 16, 16, 32, 32, 64, 64, 64, 64)
FS_STRIDES = (2, 1, 2, 1, 2, 1, 1, 1)


class SimilarityNet(nn.Module):
    """F_s: units (M, 2f + 2 [+ 1], H, W) -> scores (M,). Higher is more similar."""

    def __init__(self, feat_dim: int, channels: tuple[int, ...] = FS_CHANNELS, strides: tuple[int, ...] = FS_STRIDES,
                 correlation: bool = False):
        super().__init__()
        if len(channels) != 9 or len(strides) != 8:
            raise ValueError(f"F_s needs 9 channel widths and 8 strides (10 conv layers), got {len(channels)} "
                             f"and {len(strides)}")
        self.feat_dim = feat_dim
        self.correlation = bool(correlation)
        self.in_channels = 2 * feat_dim + 2 + int(self.correlation)
        self.first = nn.Conv2d(self.in_channels, channels[0], 1)
        convs = []
        for i, s in enumerate(strides):
            convs.append(nn.Conv2d(channels[i], channels[i + 1], 3, s, 1))
        self.convs = nn.ModuleList(convs)
        self.last = nn.Conv2d(channels[-1], 1, 1)
        self.channels, self.strides = tuple(channels), tuple(strides)
        for m in [self.first, *self.convs]:  # He init keeps the signal alive through 9 ReLU layers
            nn.init.kaiming_normal_(m.weight, nonlinearity="relu")
            nn.init.zeros_(m.bias)

    def first_layer(self) -> tuple[torch.Tensor, torch.Tensor]:
        """Weights (c1, C) and bias (c1,) of the 1x1 first layer, in the unit's channel order
        [F2d (f), F̃3d (f), W2d (1), W̃3d (1), F2d . F̃3d (1, with ``correlation``)]."""
        return self.first.weight[:, :, 0, 0], self.first.bias

    def first_layer_linear(self) -> tuple[torch.Tensor, torch.Tensor]:
        """The retrieval engine's name for ``first_layer`` (enables its factored path)."""
        return self.first_layer()

    def forward_after_first(self, h: torch.Tensor) -> torch.Tensor:
        """h: (M, c1, H, W), the first layer's output before its ReLU -> scores (M,)."""
        x = F.relu(h)
        for conv in self.convs:
            x = F.relu(conv(x))
        x = x.mean(dim=(2, 3), keepdim=True)  # (M, c, 1, 1)
        return self.last(x)[:, 0, 0, 0]

    def forward(self, units: torch.Tensor) -> torch.Tensor:
        if units.dim() != 4 or units.shape[1] != self.in_channels:
            raise ValueError(f"units must be (M, {self.in_channels}, H, W), got {tuple(units.shape)}")
        return self.forward_after_first(self.first(units))

    def flops(self, height: int, width: int, factored: bool = True) -> int:
        """Multiply-adds per candidate at an (height, width) map; ``factored`` leaves out the first layer's
        share that the engine computes once (F2d) or before the scatter (F̃3d)."""
        h, w = height, width
        total = 0 if factored else h * w * self.in_channels * self.channels[0]
        for i, conv in enumerate(self.convs):
            s = self.strides[i]
            h, w = (h + s - 1) // s, (w + s - 1) // s
            total += h * w * conv.in_channels * conv.out_channels * 9
        return total + self.channels[-1]
