"""Fixtures of the study tests: the ray-cast toy frame (tests/edges/edge_toy.py) and a toy rig folder of it."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "edges"))
from edge_toy import toy_frame, write_toy_rig

from calib_app.geometry.se3 import T_from_xyz_rpy

# frame 1 of the toy rig: the rig moved 0.4 m forward and turned 0.7 deg between the scan and the image
MOTIONS = (np.eye(4), T_from_xyz_rpy(np.array([0.4, 0.05, 0.0]), np.radians([0.0, 0.0, 0.7])))


@pytest.fixture(scope="module")
def toy():
    """(Frame, T_cam_lidar truth) of the ray-cast toy."""
    return toy_frame()


@pytest.fixture(scope="module")
def toy_rigs(tmp_path_factory) -> Path:
    """A --data folder holding the toy rig folder ``toyrig``."""
    data = tmp_path_factory.mktemp("rigs")
    write_toy_rig(data / "toyrig", MOTIONS)
    return data
