"""Point-cloud files: KITTI ``.bin``, ``.pcd``/``.ply`` (open3d, intensity kept), ``.npy``/``.npz``.

Every reader returns a ``Cloud`` of finite float32 points in the LiDAR frame, or raises ``InputError`` naming the file
(missing, truncated, empty, unknown format, non-finite intensity, a bad ring field). The laser ring of each point is
kept when the file says it: a ``ring`` field (Velodyne, Ouster, Hesai and Robosense ROS drivers), an ``.npz``
``ring`` array, or the row of an organised ``.pcd`` (HEIGHT > 1: one row per beam). A per-point time field
(``time``, ``timestamp``, ``t``, ``offset_time``: ROS drivers' names) is kept as the file stores it (float64, in the
driver's unit: seconds for Velodyne/OpenCalib, nanoseconds for Ouster's ``t``). PCDs of every DATA kind (ascii,
binary, binary_compressed) are read with open3d's tensor reader, which keeps these extra fields. ROS drivers store
points in firing order, column by column, so the rings cannot be read from the scan order as they can for KITTI's
``.bin``.
Points that mark a missing return are dropped with a logged note: NaN/inf coordinates (ROS REP 117; organised PCL
clouds with ``is_dense`` false) and points exactly at the sensor origin (the no-return value of Ouster, Hesai and
Livox drivers); left in, they would break the scan rings and the range jumps the edge scorer reads. Writers are
atomic.
"""

from __future__ import annotations

import io
import logging
import zipfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from calib_app.errors import InputError
from calib_app.io.atomic import atomic_path, atomic_write_bytes
from calib_app.io.paths import require_file

CLOUD_SUFFIXES = (".bin", ".pcd", ".ply", ".npy", ".npz")
log = logging.getLogger(__name__)


@dataclass(frozen=True, eq=False)
class Cloud:
    """A LiDAR scan.

    points: (N, 3) float32 x, y, z in the LiDAR frame (metres).
    intensity: (N,) float32 reflectance as the file stores it (KITTI: 0..1, many drivers: 0..255), or None.
    path: the file it came from ("" when built in memory).
    dropped: how many no-return points (NaN/inf, or at the origin) the reader removed.
    ring: (N,) int64 laser ring of each point as the file gives it (see the module docstring), or None.
    time: (N,) float64 per-point time as the file stores it (see the module docstring), or None.
    """

    points: np.ndarray
    intensity: np.ndarray | None = None
    path: str = ""
    dropped: int = 0
    ring: np.ndarray | None = None
    time: np.ndarray | None = None

    def __post_init__(self) -> None:
        points = np.ascontiguousarray(self.points, dtype=np.float32)
        if points.ndim != 2 or points.shape[1] != 3:
            raise ValueError(f"points must be (N, 3), got {points.shape}")
        intensity = self.intensity
        if intensity is not None:
            intensity = np.ascontiguousarray(intensity, dtype=np.float32).reshape(-1)
            if intensity.shape[0] != points.shape[0]:
                raise ValueError(f"intensity must be ({points.shape[0]},), got {intensity.shape}")
        ring = self.ring
        if ring is not None:
            ring = np.ascontiguousarray(ring, dtype=np.int64).reshape(-1)
            if ring.shape[0] != points.shape[0]:
                raise ValueError(f"ring must be ({points.shape[0]},), got {ring.shape}")
            object.__setattr__(self, "ring", ring)
        if self.time is not None:
            t = np.ascontiguousarray(self.time, dtype=np.float64).reshape(-1)
            if t.shape[0] != points.shape[0]:
                raise ValueError(f"time must be ({points.shape[0]},), got {t.shape}")
            object.__setattr__(self, "time", t)
        object.__setattr__(self, "points", points)
        object.__setattr__(self, "intensity", intensity)
        object.__setattr__(self, "path", str(self.path))

    def __len__(self) -> int:
        return int(self.points.shape[0])


# ------------------------------------------------------------------------------------------------------------ reading
def read_cloud(path: str | Path) -> Cloud:
    """Read a point cloud by extension (.bin, .pcd, .ply, .npy, .npz) and validate it (finite, non-empty)."""
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix not in CLOUD_SUFFIXES:
        raise InputError(path, f"unknown point-cloud extension {path.suffix or '(none)'!r}; "
                               f"expected one of {', '.join(CLOUD_SUFFIXES)}")
    require_file(path)
    ring = time = None
    if suffix == ".bin":
        points, intensity = _read_kitti_bin(path)
    elif suffix in (".pcd", ".ply"):
        points, intensity, ring, time = _read_open3d(path)
    elif suffix == ".npy":
        points, intensity = _split_array(path, _load_npy(path, path.read_bytes()))
    else:
        points, intensity, ring = _read_npz(path)
    return _validated(path, points, intensity, ring, time)


def _read_kitti_bin(path: Path) -> tuple[np.ndarray, np.ndarray]:
    size = path.stat().st_size
    if size % 16:
        raise InputError(path, f"size {size} bytes is not a multiple of 16 (KITTI .bin holds float32 x, y, z, "
                               f"intensity per point): truncated or not a KITTI scan")
    data = np.fromfile(path, dtype="<f4").reshape(-1, 4)  # (N, 4)
    return data[:, :3], data[:, 3]


RING_FIELDS = ("ring", "laser_id", "channel")  # Velodyne/Ouster/Hesai/Robosense; Ouster SDK; some exporters
TIME_FIELDS = ("time", "timestamp", "t", "offset_time")  # Velodyne/Hesai/OpenCalib; Ouster (ns); Livox


def _read_open3d(path: Path) -> tuple[np.ndarray, np.ndarray | None, np.ndarray | None, np.ndarray | None]:
    import open3d as o3d

    # The tensor API keeps extra per-point attributes (intensity) that the legacy reader drops.
    with o3d.utility.VerbosityContextManager(o3d.utility.VerbosityLevel.Error):  # our error replaces its warning
        try:
            pcd = o3d.t.io.read_point_cloud(str(path))
        except RuntimeError as e:
            raise InputError(path, f"not a readable {path.suffix.lower()[1:].upper()} file ({_reason(e)})") from None
    if "positions" not in pcd.point or pcd.point["positions"].shape[0] == 0:
        raise InputError(path, "no points (empty cloud, or not a readable "
                               f"{path.suffix.lower()[1:].upper()} file)")
    points = pcd.point["positions"].numpy().astype(np.float32).reshape(-1, 3)  # (N, 3)
    intensity = None
    for key in ("intensity", "intensities", "reflectance", "scalar_intensity"):
        if key in pcd.point:
            intensity = pcd.point[key].numpy().astype(np.float32).reshape(-1)  # (N,)
            break
    ring = None
    for key in RING_FIELDS:
        if key in pcd.point:
            ring = pcd.point[key].numpy().reshape(-1)  # (N,)
            break
    if ring is None and path.suffix.lower() == ".pcd":
        width, height = _pcd_shape(path)
        if height > 1 and width * height == points.shape[0]:
            ring = np.repeat(np.arange(height), width)  # an organised scan: row = beam
    time = None
    for key in TIME_FIELDS:
        if key in pcd.point:
            time = pcd.point[key].numpy().astype(np.float64).reshape(-1)  # (N,)
            break
    return points, intensity, ring, time


def _pcd_shape(path: Path) -> tuple[int, int]:
    """(WIDTH, HEIGHT) from a .pcd header; (0, 0) when the header does not say."""
    shape = {"WIDTH": 0, "HEIGHT": 0}
    with open(path, "rb") as f:
        for _ in range(32):  # the header is ~11 lines; DATA ends it
            words = f.readline().decode("ascii", "replace").split()
            if not words or words[0] == "DATA":
                break
            if words[0] in shape and len(words) > 1 and words[1].isdigit():
                shape[words[0]] = int(words[1])
    return shape["WIDTH"], shape["HEIGHT"]


def _reason(e: Exception) -> str:
    """First line of an exception's message (or its type), for a one-line InputError."""
    return str(e).strip().splitlines()[0] if str(e).strip() else type(e).__name__


def _load_npy(path: Path, data: bytes) -> np.ndarray:
    try:
        return np.load(io.BytesIO(data), allow_pickle=False)
    except (ValueError, OSError, EOFError) as e:
        raise InputError(path, f"not a readable .npy array ({_reason(e)})") from None


def _read_npz(path: Path) -> tuple[np.ndarray, np.ndarray | None, np.ndarray | None]:
    try:
        with np.load(path, allow_pickle=False) as z:
            arrays = {k: z[k] for k in z.files}
    except (ValueError, OSError, EOFError, zipfile.BadZipFile) as e:
        raise InputError(path, f"not a readable .npz archive ({_reason(e)})") from None
    if not arrays:
        raise InputError(path, "the .npz archive holds no arrays (empty cloud)")
    if "points" in arrays:
        points, intensity = _split_array(path, arrays["points"])
        extra = {}
        for key in ("intensity", "ring"):
            if key in arrays:
                extra[key] = np.asarray(arrays[key]).reshape(-1)
                if extra[key].shape[0] != points.shape[0]:
                    raise InputError(path, f"{key!r} has {extra[key].shape[0]} values for {points.shape[0]} points")
        return points, extra.get("intensity", intensity), extra.get("ring")
    return (*_split_array(path, next(iter(arrays.values()))), None)


def _split_array(path: Path, a: np.ndarray) -> tuple[np.ndarray, np.ndarray | None]:
    """(N, 3) or (N, 4) array -> points (N, 3), intensity (N,) or None."""
    if a.ndim != 2 or a.shape[1] not in (3, 4):
        raise InputError(path, f"expected an (N, 3) or (N, 4) array (x, y, z[, intensity]), got shape {a.shape}")
    if not np.issubdtype(a.dtype, np.number) or np.issubdtype(a.dtype, np.complexfloating):
        raise InputError(path, f"expected a real numeric array, got dtype {a.dtype}")
    return a[:, :3], (a[:, 3] if a.shape[1] == 4 else None)


def _ring_ids(path: Path, ring: np.ndarray | None) -> np.ndarray | None:
    """The file's ring field as (N,) int64; None when it holds a single value (a driver that leaves it unset)."""
    if ring is None:
        return None
    ring = np.asarray(ring)
    if not (np.issubdtype(ring.dtype, np.integer) or np.issubdtype(ring.dtype, np.floating)):
        raise InputError(path, f"the ring field must be numeric, got dtype {ring.dtype}")
    as_int = np.rint(ring.astype(np.float64)) if np.issubdtype(ring.dtype, np.floating) else ring
    bad = ~np.isfinite(as_int) | (as_int != ring) | (as_int < 0)
    if bad.any():
        i = int(np.argmax(bad))
        raise InputError(path, "the ring field must hold ring numbers (integers >= 0): "
                               f"point {i} has {ring[i].item()!r}")
    ring = as_int.astype(np.int64)
    return ring if ring.size and ring.min() != ring.max() else None


def _validated(path: Path, points: np.ndarray, intensity: np.ndarray | None,
               ring: np.ndarray | None = None, time: np.ndarray | None = None) -> Cloud:
    points = np.asarray(points, dtype=np.float32)
    n = points.shape[0]
    if n == 0:
        raise InputError(path, "empty cloud (0 points)")
    # no-return markers: non-finite coordinates, or exactly the sensor origin (no real return has range 0)
    returned = np.isfinite(points).all(axis=1) & (points != 0).any(axis=1)  # (N,)
    kept = int(returned.sum())
    if kept == 0:
        raise InputError(path, f"no valid points: all {n} are NaN/inf or at the sensor origin (no returns)")
    if intensity is not None:
        intensity = np.asarray(intensity, dtype=np.float32)
        bad = returned & ~np.isfinite(intensity)
        if bad.any():
            raise InputError(path, f"{int(bad.sum())} of {n} intensity values are NaN/inf "
                                   f"(first at point {int(np.argmax(bad))})")
    ring = _ring_ids(path, ring)
    if time is not None and time.shape[0] != n:
        raise InputError(path, f"the time field has {time.shape[0]} values for {n} points")
    if kept < n:
        log.warning("%s: dropped %d of %d points with no return (NaN/inf coordinates or at the sensor origin)",
                    path, n - kept, n)
        points = points[returned]
        intensity = None if intensity is None else intensity[returned]
        ring = None if ring is None else ring[returned]
        time = None if time is None else time[returned]
    return Cloud(points, intensity, str(path), dropped=n - kept, ring=ring, time=time)


# ------------------------------------------------------------------------------------------------------------ writing
def write_cloud(path: str | Path, cloud: Cloud) -> Path:
    """Write ``cloud`` atomically as .bin (KITTI; intensity 0 when absent), .npy ((N, 3) or (N, 4)), .pcd or .ply."""
    path = Path(path)
    suffix = path.suffix.lower()
    points = cloud.points
    if suffix == ".bin":
        inten = cloud.intensity if cloud.intensity is not None else np.zeros(len(cloud), np.float32)
        data = np.concatenate([points, inten[:, None]], axis=1).astype("<f4")  # (N, 4)
        return atomic_write_bytes(path, data.tobytes())
    if suffix == ".npy":
        arr = points if cloud.intensity is None else np.concatenate([points, cloud.intensity[:, None]], axis=1)
        buf = io.BytesIO()
        np.save(buf, arr.astype(np.float32))
        return atomic_write_bytes(path, buf.getvalue())
    if suffix in (".pcd", ".ply"):
        import open3d as o3d

        pcd = o3d.t.geometry.PointCloud()
        pcd.point["positions"] = o3d.core.Tensor(points)
        if cloud.intensity is not None:
            pcd.point["intensity"] = o3d.core.Tensor(cloud.intensity[:, None].copy())  # (N, 1)
        if cloud.ring is not None:
            pcd.point["ring"] = o3d.core.Tensor(cloud.ring[:, None].astype(np.int32))  # (N, 1)
        if cloud.time is not None:
            pcd.point["time"] = o3d.core.Tensor(cloud.time[:, None].copy())  # (N, 1) float64
        with atomic_path(path) as tmp:
            if not o3d.t.io.write_point_cloud(str(tmp), pcd):
                raise OSError(f"{path}: open3d could not write the point cloud")
        return path
    raise ValueError(f"cannot write point clouds as {path.suffix!r}; use .bin, .npy, .pcd or .ply")
