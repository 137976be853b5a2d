"""The editable extrinsic: nudges in the camera frame, undo / redo and reset, as plain numpy (no viser).

A nudge rotates or shifts the camera about its own axes (OpenCV camera frame: x right, y down, z forward):
    T_cam_lidar_new = T_delta @ T_cam_lidar
with T_delta a rotation about one camera axis through the camera centre, or a translation along it (the same way
the retrieval applies its grid offsets, calib_app/retrieval/sampling.py). The rotation names are the camera
operator's, which are also the paper's ("yaw" about the vertical axis):
    Yaw   about the camera y axis (down: the camera pans left / right)
    Pitch about the camera x axis (right: it tilts up / down)
    Roll  about the camera z axis (the optical axis)
``Yaw +`` with step s is exactly T_delta = Ry(+s); ``X +`` is T_delta = [I | (s, 0, 0)] (the points shift +s along
the camera x axis, i.e. the camera moves by -s). These names are for nudging only; Euler angles elsewhere keep
se3's convention (rotations about x, y, z).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from calib_app.geometry.se3 import invert, make_T, matrix_to_axis_angle, rot_x, rot_y, rot_z

ROTATION_STEPS_DEG = (0.05, 0.1, 0.2, 0.5, 1.0, 2.0)
TRANSLATION_STEPS_M = (0.005, 0.01, 0.02, 0.05, 0.1, 0.2)
ROTATION_AXES = ("roll", "pitch", "yaw")        # about camera z, x, y
TRANSLATION_AXES = ("x", "y", "z")              # along camera x, y, z
NUDGE_AXES = ROTATION_AXES + TRANSLATION_AXES
_ROT = {"roll": rot_z, "pitch": rot_x, "yaw": rot_y}
CAMERA_AXIS_OF = {"pitch": 0, "yaw": 1, "roll": 2, "x": 0, "y": 1, "z": 2}
UNDO_LIMIT = 1000


def nudge_delta(axis: str, amount: float) -> np.ndarray:
    """T_delta (4, 4) in the camera frame: ``amount`` degrees about a rotation axis or metres along x / y / z."""
    if axis in _ROT:
        return make_T(_ROT[axis](np.radians(float(amount))), np.zeros(3))
    if axis in TRANSLATION_AXES:
        t = np.zeros(3)
        t[TRANSLATION_AXES.index(axis)] = float(amount)
        return make_T(np.eye(3), t)
    raise ValueError(f"unknown nudge axis {axis!r}; expected one of {NUDGE_AXES}")


def apply_nudge(T_cam_lidar: np.ndarray, axis: str, amount: float) -> np.ndarray:
    """T_delta(axis, amount) @ T_cam_lidar: the same LiDAR seen by a camera moved about its own axes."""
    T = np.asarray(T_cam_lidar, dtype=np.float64)
    if T.shape != (4, 4):
        raise ValueError(f"T_cam_lidar must be (4, 4), got {T.shape}")
    return nudge_delta(axis, amount) @ T


def delta_between(T_old: np.ndarray, T_new: np.ndarray) -> dict[str, float]:
    """The camera-frame change T_new @ inv(T_old) as rotation (deg, axis-angle components) and translation (m)."""
    D = np.asarray(T_new) @ invert(np.asarray(T_old))
    rv = np.degrees(matrix_to_axis_angle(D[:3, :3]))
    return {"rx_deg": float(rv[0]), "ry_deg": float(rv[1]), "rz_deg": float(rv[2]),
            "angle_deg": float(np.linalg.norm(rv)), "tx_m": float(D[0, 3]), "ty_m": float(D[1, 3]),
            "tz_m": float(D[2, 3]), "dist_m": float(np.linalg.norm(D[:3, 3]))}


@dataclass
class PoseEditor:
    """The shown T_cam_lidar with undo and redo stacks (each entry a (4, 4) array, oldest first).

    Every change (nudge, gizmo drag, reset, a new run's estimate) goes through ``set`` so it can be undone.
    """

    current: np.ndarray
    undo_stack: list[np.ndarray] = field(default_factory=list)
    redo_stack: list[np.ndarray] = field(default_factory=list)

    def __post_init__(self) -> None:
        self.current = _checked(self.current)
        self.undo_stack = [_checked(T) for T in self.undo_stack]
        self.redo_stack = [_checked(T) for T in self.redo_stack]

    def set(self, T_cam_lidar: np.ndarray) -> np.ndarray:
        """Make T the current one; the old one goes on the undo stack and the redo stack is cleared."""
        T = _checked(T_cam_lidar)
        self.undo_stack.append(self.current)
        del self.undo_stack[:-UNDO_LIMIT]
        self.redo_stack.clear()
        self.current = T
        return T

    def nudge(self, axis: str, amount: float) -> np.ndarray:
        return self.set(apply_nudge(self.current, axis, amount))

    def undo(self) -> bool:
        """Step back; False (and no change) when there is nothing to undo."""
        if not self.undo_stack:
            return False
        self.redo_stack.append(self.current)
        self.current = self.undo_stack.pop()
        return True

    def redo(self) -> bool:
        if not self.redo_stack:
            return False
        self.undo_stack.append(self.current)
        self.current = self.redo_stack.pop()
        return True

    def to_lists(self) -> dict[str, list]:
        """JSON-friendly: {"T_current", "undo", "redo"} as nested lists."""
        return {"T_current": self.current.tolist(), "undo": [T.tolist() for T in self.undo_stack],
                "redo": [T.tolist() for T in self.redo_stack]}


def _checked(T: np.ndarray) -> np.ndarray:
    T = np.array(T, dtype=np.float64)
    if T.shape != (4, 4) or not np.all(np.isfinite(T)):
        raise ValueError(f"T_cam_lidar must be a finite (4, 4), got shape {T.shape}")
    return T
