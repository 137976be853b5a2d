"""MaFreeI2P: backbone + heads + F_s in one module, its config, and loading from a checkpoint.

``MaFreeI2P.forward(image (B, 3, H, W) in [0, 1], points (B, N, 3))`` returns
    {"F2d": (B, f, H/s, W/s) L2-normalised, "F3d": (B, N, f) L2-normalised,
     "y2d": (B, H/s, W/s) in (0, 1), "y3d": (B, N) in (0, 1)}     (s = ModelConfig.feature_stride, 4 or 2)
``MaFreeI2P.features(image (1, 3, H, W), points (N, 3))`` is the unbatched callable the retrieval engine takes,
and ``MaFreeI2P.similarity`` is F_s (``calib_app.mafree.model.similarity.SimilarityNet``).

Points are given in a camera-like frame (x right, y down, z forward) — the cloud the retrieval searches in.
Checkpoints are plain dicts loadable with ``torch.load(path, weights_only=True)``: {"format", "model_config"
(a plain dict), "model" (a state_dict), ...training state}.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import torch
import torch.nn.functional as F
from torch import nn

from calib_app.config import Config
from calib_app.errors import InputError
from calib_app.mafree.model.backbone import FEATURE_STRIDES, Backbone
from calib_app.mafree.model.heads import PixelHead, PointHead
from calib_app.mafree.model.similarity import FS_CHANNELS, FS_STRIDES, SimilarityNet

CHECKPOINT_FORMAT = "calib_app.mafree/1"
FEATURE_STRIDE = 4  # F2d is at 1/4 of the input image unless ModelConfig.feature_stride says 2


@dataclass(frozen=True)
class ModelConfig(Config):
    """Network sizes. ``feat_dim`` is f; the image is (H, W) with H, W multiples of 16."""

    feat_dim: int = 32
    image_channels: tuple[int, int, int, int] = (16, 32, 64, 96)
    point_channels: tuple[int, int, int] = (32, 64, 96)
    point_ratios: tuple[int, int, int] = (4, 4, 4)
    knn: int = 16
    attn_dim: int = 64
    attn_heads: int = 4
    attn_layers: int = 2
    height_scale: float = 2.0
    fs_channels: tuple[int, ...] = FS_CHANNELS
    fs_strides: tuple[int, ...] = FS_STRIDES
    fs_correlation: bool = False  # F_s also sees F2d . F~3d (the seed's unit has no such channel)
    # F2d at 1/4 of the image (the seed) or 1/2 (one more pyramid level): finer cost-volume cells for small images
    feature_stride: int = FEATURE_STRIDE

    def __post_init__(self) -> None:
        if self.feature_stride not in FEATURE_STRIDES:
            raise ValueError(f"feature_stride must be 2 or 4, got {self.feature_stride}")


MODEL_PRESETS = {
    "small": ModelConfig(),
    "paper": ModelConfig(feat_dim=64, image_channels=(32, 64, 128, 256), point_channels=(64, 128, 256),
                         attn_dim=128, attn_heads=4, attn_layers=2),
}


class MaFreeI2P(nn.Module):
    """The whole network. See the module docstring for the outputs."""

    def __init__(self, cfg: ModelConfig = ModelConfig()):
        super().__init__()
        self.cfg = cfg
        width = cfg.feat_dim
        self.backbone = Backbone(cfg.image_channels, cfg.point_channels, cfg.point_ratios, cfg.knn, cfg.attn_dim,
                                 cfg.attn_heads, cfg.attn_layers, width, cfg.height_scale,
                                 cfg.feature_stride)
        self.head2d = PixelHead(width)
        self.head3d = PointHead(width)
        self.proj2d = nn.Conv2d(width, cfg.feat_dim, 1)
        self.proj3d = nn.Linear(width, cfg.feat_dim)
        self.similarity = SimilarityNet(cfg.feat_dim, cfg.fs_channels, cfg.fs_strides, cfg.fs_correlation)

    @property
    def feat_dim(self) -> int:
        return self.cfg.feat_dim

    def forward(self, image: torch.Tensor, points: torch.Tensor) -> dict[str, torch.Tensor]:
        h, w = image.shape[-2:]
        if h % 16 or w % 16:
            raise ValueError(f"image height and width must be multiples of 16, got {h}x{w}")
        out = self.backbone(image, points)
        f2d, f3d = out["f2d"], out["f3d"]
        return {"F2d": F.normalize(self.proj2d(f2d), dim=1), "F3d": F.normalize(self.proj3d(f3d), dim=-1),
                "y2d": self.head2d(f2d), "y3d": self.head3d(f3d)}

    @torch.no_grad()
    def features(self, image: torch.Tensor, points: torch.Tensor) -> dict[str, torch.Tensor]:
        """The engine's backbone callable: image (1, 3, H, W) float [0, 1], points (N, 3) ->
        {"F2d": (f, H/s, W/s), "F3d": (N, f), "y2d": (H/s, W/s), "y3d": (N,)} (eval mode, no gradients)."""
        if image.dim() == 3:
            image = image[None]
        if image.dim() != 4 or image.shape[:2] != (1, 3):
            raise ValueError(f"image must be (1, 3, H, W), got {tuple(image.shape)}")
        if points.dim() != 2 or points.shape[1] != 3:
            raise ValueError(f"points must be (N, 3), got {tuple(points.shape)}")
        was_training = self.training
        self.eval()
        dev = next(self.parameters()).device
        out = self(image.to(dev, torch.float32), points.to(dev, torch.float32)[None])
        self.train(was_training)
        return {k: v[0] for k, v in out.items()}


def build_model(cfg: ModelConfig | str = "small") -> MaFreeI2P:
    """A randomly initialised network from a ModelConfig or a preset name ("small", "paper")."""
    if isinstance(cfg, str):
        if cfg not in MODEL_PRESETS:
            raise ValueError(f"unknown model preset {cfg!r}; expected one of {sorted(MODEL_PRESETS)}")
        cfg = MODEL_PRESETS[cfg]
    return MaFreeI2P(cfg)


def read_checkpoint(path: str | Path, map_location: str | torch.device = "cpu") -> dict:
    """torch.load(weights_only=True) with clean errors for a missing or foreign file."""
    path = Path(path)
    if not path.is_file():
        raise InputError(path, "no such checkpoint file")
    try:
        ckpt = torch.load(path, map_location=map_location, weights_only=True)
    except Exception as e:  # noqa: BLE001 - torch raises many types for a bad file
        raise InputError(path, f"not a loadable torch checkpoint ({type(e).__name__}: {str(e).splitlines()[0][:80]})")
    if not isinstance(ckpt, dict) or ckpt.get("format") != CHECKPOINT_FORMAT:
        raise InputError(path, f"not a MaFreeI2P checkpoint (expected format {CHECKPOINT_FORMAT!r})")
    return ckpt


def load_model(path: str | Path, device: str | torch.device = "cpu") -> MaFreeI2P:
    """A trained MaFreeI2P (eval mode) from a checkpoint written by ``calib-app train``."""
    ckpt = read_checkpoint(path, map_location=device)
    cfg = ModelConfig.from_dict(ckpt["model_config"], f"{path}:model_config")
    model = MaFreeI2P(cfg)
    try:
        model.load_state_dict(ckpt["model"])
    except RuntimeError as e:
        raise InputError(path, f"weights do not fit the stored model config ({str(e).splitlines()[0][:100]})")
    return model.to(device).eval()
