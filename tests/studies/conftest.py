"""Fixtures of the study tests: the ray-cast toy frame (tests/edges/edge_toy.py) and a toy rig folder of it."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest
import yaml

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "edges"))
from edge_toy import toy_frame

from calib_app.geometry.se3 import T_from_xyz_rpy, invert
from calib_app.io.clouds import Cloud, write_cloud
from calib_app.io.images import write_image

# frame 1 of the toy rig: the rig moved 0.4 m forward and turned 0.7 deg between the scan and the image
MOTIONS = (np.eye(4), T_from_xyz_rpy(np.array([0.4, 0.05, 0.0]), np.radians([0.0, 0.0, 0.7])))


@pytest.fixture(scope="module")
def toy():
    """(Frame, T_cam_lidar truth) of the ray-cast toy."""
    return toy_frame()


def write_toy_rig(root: Path, motions=MOTIONS) -> Path:
    """The toy scene as a rig folder "toyrig" with camera "cam", one frame per motion: frame k's scan stored at scan
    time (the toy points moved by inv(motion_k)), meta.yaml with the motion, T_cam_lidar.txt = static @ motion."""
    frame, T = toy_frame()
    names = [f"{k:03d}" for k in range(len(motions))]
    for name, M in zip(names, motions):
        p_scan = frame.points.astype(np.float64) @ invert(M)[:3, :3].T + invert(M)[:3, 3]
        write_cloud(root / name / "cloud.bin", Cloud(p_scan, frame.intensity))
        d = root / name / "cam"
        write_image(d / "image.png", frame.image)
        (d / "camera_info.yaml").write_text(yaml.safe_dump({
            "image_width": frame.camera.width, "image_height": frame.camera.height,
            "camera_matrix": {"rows": 3, "cols": 3, "data": frame.camera.K.ravel().tolist()},
            "distortion_model": "plumb_bob", "distortion_coefficients": {"rows": 1, "cols": 5, "data": [0.0] * 5}}))
        (d / "T_cam_lidar.txt").write_text("\n".join(" ".join(repr(float(x)) for x in row) for row in T @ M) + "\n")
        (d / "meta.yaml").write_text(yaml.safe_dump({"static_T_cam_lidar": T.tolist(), "motion_T_lidar": M.tolist()}))
    (root / "rig.yaml").write_text(yaml.safe_dump({"rig": "toyrig", "frames": names, "consecutive": True}))
    return root


@pytest.fixture(scope="module")
def toy_rigs(tmp_path_factory) -> Path:
    """A --data folder holding the toy rig folder ``toyrig``."""
    data = tmp_path_factory.mktemp("rigs")
    write_toy_rig(data / "toyrig")
    return data
