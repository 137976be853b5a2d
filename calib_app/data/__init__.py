"""Datasets: the KITTI-Odometry-layout index and the ``paper`` / ``calib`` protocols as torch Datasets."""

from calib_app.data.kitti import FramePair, KittiOdometryIndex
from calib_app.data.protocol import PROTOCOL_SIZES, PairDataset, ProtocolConfig, make_dataset, protocol_config

__all__ = ["FramePair", "KittiOdometryIndex", "PROTOCOL_SIZES", "PairDataset", "ProtocolConfig", "make_dataset",
           "protocol_config"]
