"""Geometry: SO(3)/SE(3) (se3), the pinhole camera (camera), registration metrics (metrics) and a scan's ground
plane (ground).

Frame convention: ``p_cam = T_cam_lidar @ p_lidar``; camera frame is OpenCV's (x right, y down, z forward).
"""

from calib_app.geometry.camera import PinholeCamera
from calib_app.geometry.se3 import apply, compose, invert, make_T

__all__ = ["PinholeCamera", "apply", "compose", "invert", "make_T"]
