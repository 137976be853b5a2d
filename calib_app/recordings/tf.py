"""/tf_static and /tf as a small transform buffer: the LiDAR -> camera chain and the rig's motion over time.

ROS has no Python tf2 without a ROS install, so this is the part of tf2 a calibration needs: edges parent -> child
(``T_parent_child``, as ``geometry_msgs/TransformStamped`` gives them), static ones from /tf_static and timed ones
from /tf (kept per edge in flat buffers: 3 floats + 4 for the quaternion per sample, so a long recording's odometry
stays small). A lookup walks the tree between two frames; a timed edge is interpolated at the asked time (translation
linearly, rotation by slerp) and held at its first/last sample outside its span (``max_extrapolation_s``).

The rig's motion between a scan at ``t_scan`` and an image at ``t_image`` is, with ``root`` the tree's top frame
(``odom``/``map``), ``motion_T_lidar = T_root_lidar(t_image)^-1 @ T_root_lidar(t_scan)``.
"""

from __future__ import annotations

from array import array
from collections import defaultdict
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from calib_app.geometry.se3 import invert, make_T, matrix_to_axis_angle, quat_to_matrix

MAX_EXTRAPOLATION_S = 0.2  # a timed edge is held this long past its first/last sample, then the lookup fails


@dataclass
class _TimedEdge:
    """One timed edge's samples in flat float64 buffers (64 bytes a sample: an hour of 100 Hz odometry is 23 MB)."""

    t: array = field(default_factory=lambda: array("d"))  # seconds
    xyzq: array = field(default_factory=lambda: array("d"))  # 7 per sample: x y z qx qy qz qw
    _arrays: tuple | None = None

    def add(self, t: float, xyzq: np.ndarray) -> None:
        self.t.append(t)
        self.xyzq.extend(xyzq.tolist())
        self._arrays = None

    def arrays(self) -> tuple[np.ndarray, np.ndarray]:
        if self._arrays is None:
            t = np.array(self.t, dtype=np.float64)  # a copy: the buffer keeps growing
            order = np.argsort(t, kind="stable")
            self._arrays = (t[order], np.array(self.xyzq, dtype=np.float64).reshape(-1, 7)[order])
        return self._arrays


def _slerp(q0: np.ndarray, q1: np.ndarray, a: float) -> np.ndarray:
    d = float(np.dot(q0, q1))
    if d < 0:
        q1, d = -q1, -d
    if d > 0.9995:
        q = q0 + a * (q1 - q0)
        return q / np.linalg.norm(q)
    th = np.arccos(d)
    return (np.sin((1 - a) * th) * q0 + np.sin(a * th) * q1) / np.sin(th)


def transform_xyzq(tf: Any) -> np.ndarray:
    """geometry_msgs/Transform -> (7,) x y z qx qy qz qw."""
    t, r = tf.translation, tf.rotation
    return np.array([t.x, t.y, t.z, r.x, r.y, r.z, r.w], dtype=np.float64)


def xyzq_to_T(v: np.ndarray) -> np.ndarray:
    return make_T(quat_to_matrix(v[3:]), v[:3])


class TfBuffer:
    """Static and timed transforms; ``lookup(target, source, t)`` gives T_target_source (p_target = T @ p_source)."""

    def __init__(self, max_extrapolation_s: float = MAX_EXTRAPOLATION_S):
        self.static: dict[tuple[str, str], np.ndarray] = {}
        self.timed: dict[tuple[str, str], _TimedEdge] = defaultdict(_TimedEdge)
        self.parent: dict[str, str] = {}
        self.max_extrapolation_s = max_extrapolation_s

    @staticmethod
    def _name(frame: str) -> str:
        return str(frame).lstrip("/")

    def add_message(self, msg: Any, static: bool) -> None:
        """A tf2_msgs/TFMessage from /tf (static False) or /tf_static (static True)."""
        for ts in msg.transforms:
            parent, child = self._name(ts.header.frame_id), self._name(ts.child_frame_id)
            self.parent[child] = parent
            v = transform_xyzq(ts.transform)
            if static:
                self.static[(parent, child)] = xyzq_to_T(v)
            else:
                stamp = float(ts.header.stamp.sec) + 1e-9 * float(ts.header.stamp.nanosec)
                self.timed[(parent, child)].add(stamp, v)

    @property
    def frames(self) -> set[str]:
        return set(self.parent) | set(self.parent.values())

    @property
    def has_motion(self) -> bool:
        return bool(self.timed)

    def _chain(self, frame: str) -> list[str]:
        out = [frame]
        while out[-1] in self.parent and len(out) <= len(self.parent) + 1:
            out.append(self.parent[out[-1]])
        return out

    def _edge(self, parent: str, child: str, t: float | None) -> np.ndarray | None:
        if (parent, child) in self.static:
            return self.static[(parent, child)]
        edge = self.timed.get((parent, child))
        if edge is None or t is None:
            return None
        ts, v = edge.arrays()
        if t < ts[0] - self.max_extrapolation_s or t > ts[-1] + self.max_extrapolation_s:
            return None
        i = int(np.searchsorted(ts, t))
        if i <= 0 or i >= len(ts):
            return xyzq_to_T(v[0 if i <= 0 else -1])
        a = (t - ts[i - 1]) / max(ts[i] - ts[i - 1], 1e-12)
        xyz = (1 - a) * v[i - 1, :3] + a * v[i, :3]
        return xyzq_to_T(np.concatenate([xyz, _slerp(v[i - 1, 3:], v[i, 3:], a)]))

    def _to_ancestor(self, frame: str, ancestor: str, t: float | None) -> np.ndarray | None:
        """T_ancestor_frame along the parent chain, or None when an edge is unknown at ``t``."""
        T = np.eye(4)
        f = frame
        while f != ancestor:
            p = self.parent[f]
            E = self._edge(p, f, t)
            if E is None:
                return None
            T = E @ T
            f = p
        return T

    def lookup(self, target: str, source: str, t: float | None = None) -> np.ndarray | None:
        """T_target_source at time t (None: static edges only), or None when the frames are not connected."""
        target, source = self._name(target), self._name(source)
        a, b = self._chain(target), self._chain(source)
        common = next((f for f in a if f in b), None)
        if common is None:
            return None
        T_c_target = self._to_ancestor(target, common, t)
        T_c_source = self._to_ancestor(source, common, t)
        if T_c_target is None or T_c_source is None:
            return None
        return invert(T_c_target) @ T_c_source

    def root(self, frame: str) -> str:
        return self._chain(self._name(frame))[-1]

    def motion(self, frame: str, t_from: float, t_to: float) -> np.ndarray | None:
        """(4, 4) taking points of ``frame`` at ``t_from`` to ``frame`` at ``t_to`` through the tree's root;
        identity when no timed edge lies above ``frame``; None when the odometry does not cover both times."""
        root = self.root(frame)
        A = self.lookup(root, frame, t_from)
        B = self.lookup(root, frame, t_to)
        if A is None or B is None:
            return None
        return invert(B) @ A

    def turn_rate_deg_s(self, frame: str, t: float, half_window_s: float = 0.05) -> float | None:
        """How fast ``frame`` turns in the root frame around time t (deg/s), or None without odometry there."""
        M = self.motion(frame, t - half_window_s, t + half_window_s)
        if M is None or not self.has_motion:
            return None
        return float(np.degrees(np.linalg.norm(matrix_to_axis_angle(M[:3, :3])))) / (2 * half_window_s)
