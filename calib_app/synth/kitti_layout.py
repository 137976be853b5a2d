"""Writers for the KITTI Odometry layout (atomic, byte-deterministic).

    DIR/sequences/XX/calib.txt        P0: 12 floats ... P3: ..., Tr: 12 floats (velodyne -> rectified camera 0)
    DIR/sequences/XX/times.txt        one timestamp (s) per frame
    DIR/sequences/XX/velodyne/NNNNNN.bin   float32 x, y, z, intensity per point
    DIR/sequences/XX/image_2/NNNNNN.png    RGB image of camera 2 (left colour camera)
    DIR/poses/XX.txt                  per frame, 12 floats: the 3x4 pose of camera 0 in camera 0's frame at frame 0
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from calib_app.io.atomic import atomic_write_bytes, atomic_write_text


def sequence_name(index: int) -> str:
    return f"{index:02d}"


def sequence_dir(root: str | Path, index: int) -> Path:
    return Path(root) / "sequences" / sequence_name(index)


def frame_name(index: int) -> str:
    return f"{index:06d}"


def _floats(M: np.ndarray) -> str:
    return " ".join(f"{x:.12e}" for x in np.asarray(M, dtype=np.float64).reshape(-1))


def calib_text(P: dict[int, np.ndarray], Tr: np.ndarray) -> str:
    """KITTI odometry calib.txt: P: {0..3: (3, 4)}, Tr: (3, 4) or (4, 4) velodyne -> rectified camera 0."""
    for i in range(4):
        if np.asarray(P[i]).shape != (3, 4):
            raise ValueError(f"P{i} must be (3, 4), got {np.asarray(P[i]).shape}")
    Tr = np.asarray(Tr, dtype=np.float64)
    if Tr.shape not in ((3, 4), (4, 4)):
        raise ValueError(f"Tr must be (3, 4) or (4, 4), got {Tr.shape}")
    lines = [f"P{i}: {_floats(P[i])}" for i in range(4)] + [f"Tr: {_floats(Tr[:3])}"]
    return "\n".join(lines) + "\n"


def write_calib(seq_dir: Path, P: dict[int, np.ndarray], Tr: np.ndarray) -> Path:
    return atomic_write_text(Path(seq_dir) / "calib.txt", calib_text(P, Tr))


def write_times(seq_dir: Path, times: np.ndarray) -> Path:
    return atomic_write_text(Path(seq_dir) / "times.txt", "".join(f"{t:e}\n" for t in np.asarray(times).reshape(-1)))


def poses_text(T_cam0first_cam0: np.ndarray) -> str:
    """(M, 4, 4) camera-0 poses -> KITTI poses text (M lines of the top 3x4, row-major)."""
    T = np.asarray(T_cam0first_cam0, dtype=np.float64)
    if T.ndim != 3 or T.shape[1:] != (4, 4):
        raise ValueError(f"poses must be (M, 4, 4), got {T.shape}")
    return "".join(_floats(Tk[:3]) + "\n" for Tk in T)


def write_poses(root: Path, index: int, T_cam0first_cam0: np.ndarray) -> Path:
    return atomic_write_text(Path(root) / "poses" / f"{sequence_name(index)}.txt", poses_text(T_cam0first_cam0))


def write_velodyne(seq_dir: Path, frame: int, scan_bytes: bytes) -> Path:
    return atomic_write_bytes(Path(seq_dir) / "velodyne" / f"{frame_name(frame)}.bin", scan_bytes)


def encode_png(rgb: np.ndarray) -> bytes:
    """RGB uint8 (H, W, 3) -> PNG bytes (cv2's encoder: deterministic)."""
    if rgb.dtype != np.uint8 or rgb.ndim != 3 or rgb.shape[2] != 3:
        raise ValueError(f"image must be (H, W, 3) uint8, got {rgb.shape} {rgb.dtype}")
    ok, buf = cv2.imencode(".png", np.ascontiguousarray(rgb[..., ::-1]), [cv2.IMWRITE_PNG_COMPRESSION, 3])
    if not ok:
        raise RuntimeError("PNG encoding failed")
    return buf.tobytes()


def write_image(seq_dir: Path, frame: int, rgb: np.ndarray, camera: int = 2) -> Path:
    return atomic_write_bytes(Path(seq_dir) / f"image_{camera}" / f"{frame_name(frame)}.png", encode_png(rgb))
