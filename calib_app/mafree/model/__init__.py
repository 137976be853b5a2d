"""The MaFreeI2P network: backbone, heads, the similarity network F_s, losses, and checkpoint loading."""

from calib_app.mafree.model.mafree import (
           MODEL_PRESETS,
           MaFreeI2P,
           ModelConfig,
           build_model,
           load_model,
           read_checkpoint,
)
from calib_app.mafree.model.similarity import SimilarityNet

__all__ = ["MODEL_PRESETS", "MaFreeI2P", "ModelConfig", "SimilarityNet", "build_model", "load_model",
           "read_checkpoint"]
