"""Snippets written beside a calibration YAML from a recording, named with the recording's frame ids.

- ``<out>.urdf``: a URDF ``<joint type="fixed">`` with the LiDAR link as parent and the camera (optical) link as
  child; ``<origin>`` is ``T_lidar_cam`` (URDF: the child's pose in the parent, rpy = fixed-axis roll, pitch, yaw).
- ``<out>.launch.py``: a ROS 2 launch file running tf2_ros' static_transform_publisher with the same transform.

The calibration YAML's own ``ros2_static_transform_publisher`` line publishes ``T_cam_lidar`` (camera parent); these
two use the LiDAR as parent, the usual place of a camera in a robot's tree. Either is the same calibration.
"""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np

from calib_app.geometry.se3 import invert, matrix_to_euler, matrix_to_quat
from calib_app.io.atomic import atomic_write_text


def _safe(name: str) -> str:
    return re.sub(r"[^A-Za-z0-9_]", "_", name) or "frame"


def urdf_joint(T_cam_lidar: np.ndarray, lidar_frame: str, camera_frame: str) -> str:
    """A URDF fixed joint placing ``camera_frame`` in ``lidar_frame``."""
    T = invert(np.asarray(T_cam_lidar, dtype=np.float64))  # T_lidar_cam
    xyz = " ".join(repr(float(v)) for v in T[:3, 3])
    rpy = " ".join(repr(float(v)) for v in matrix_to_euler(T[:3, :3]))
    return (f"<!-- calib-app: {camera_frame} in {lidar_frame} (T_lidar_cam); paste into your robot's URDF -->\n"
            f'<joint name="{_safe(lidar_frame)}_to_{_safe(camera_frame)}" type="fixed">\n'
            f'  <parent link="{lidar_frame}"/>\n'
            f'  <child link="{camera_frame}"/>\n'
            f'  <origin xyz="{xyz}" rpy="{rpy}"/>\n'
            f"</joint>\n")


def ros2_launch(T_cam_lidar: np.ndarray, lidar_frame: str, camera_frame: str) -> str:
    """A ROS 2 Python launch file publishing ``T_lidar_cam`` (parent ``lidar_frame``) as a static transform."""
    T = invert(np.asarray(T_cam_lidar, dtype=np.float64))
    t = [repr(float(v)) for v in T[:3, 3]]
    q = [repr(float(v)) for v in matrix_to_quat(T[:3, :3])]
    args = ", ".join(f'"{a}"' for a in ("--x", t[0], "--y", t[1], "--z", t[2], "--qx", q[0], "--qy", q[1],
                                          "--qz", q[2], "--qw", q[3], "--frame-id", lidar_frame,
                                          "--child-frame-id", camera_frame))
    return ('"""calib-app: the static transform ' f"{lidar_frame} -> {camera_frame} (T_lidar_cam)." '"""\n\n'
            "from launch import LaunchDescription\n"
            "from launch_ros.actions import Node\n\n\n"
            "def generate_launch_description():\n"
            "    return LaunchDescription([\n"
            '        Node(package="tf2_ros", executable="static_transform_publisher",\n'
            f'             name="{_safe(lidar_frame)}_to_{_safe(camera_frame)}",\n'
            f"             arguments=[{args}]),\n"
            "    ])\n")


def export_paths(out: str | Path) -> tuple[Path, Path]:
    """(``calib.urdf``, ``calib.launch.py``) beside ``calib.yaml``."""
    out = Path(out)
    return out.with_suffix(".urdf"), out.with_suffix(".launch.py")


def write_exports(out: str | Path, T_cam_lidar: np.ndarray, lidar_frame: str, camera_frame: str) -> tuple[Path, Path]:
    """Write both snippets beside the calibration YAML ``out`` (atomically). Returns their paths."""
    urdf, launch = export_paths(out)
    atomic_write_text(urdf, urdf_joint(T_cam_lidar, lidar_frame, camera_frame))
    atomic_write_text(launch, ros2_launch(T_cam_lidar, lidar_frame, camera_frame))
    return urdf, launch
