"""Decode the sensor messages of a recording (as rosbags deserialises them) into the project's types.

- ``sensor_msgs/PointCloud2`` -> ``Cloud`` (+ per-point times): any field layout (``point_step``/``offset`` per field,
  padding rows, big or little endian), organised (``height`` > 1) or not. x, y, z; intensity under ``intensity``,
  ``reflectivity`` or ``i``; the ring under ``ring``, ``laser_id`` or ``channel``; the per-point time under ``t``,
  ``time``, ``timestamp`` or ``offset_time``. Integer times are nanoseconds (Ouster ``t``, Livox ``offset_time``),
  floats seconds (Velodyne ``time``); times that look absolute (a median above 1 s: no sweep lasts that long;
  e.g. Hesai/Robosense ``timestamp``) are made relative to the header stamp. NaN/inf points (no return) are
  dropped with a logged note.
- ``sensor_msgs/Image`` -> (H, W, 3) uint8 RGB: rgb8, bgr8, rgba8, bgra8, mono8, mono16 (stretched to 8 bits with a
  note, as calib_app.io.images does for 16-bit files), bayer_{rggb,bggr,gbrg,grbg}8 (demosaiced with cv2).
- ``sensor_msgs/CompressedImage`` (JPEG/PNG) -> RGB with cv2.imdecode; the bytes are kept unchanged.
- ``sensor_msgs/CameraInfo`` -> ``PinholeCamera`` (plumb_bob, rational_polynomial, equidistant).

Field names follow the bag (ROS 1 CameraInfo has ``D``/``K``, ROS 2 ``d``/``k``); both are read.
"""

from __future__ import annotations

import logging
from typing import Any

import cv2
import numpy as np

from calib_app.errors import InputError
from calib_app.geometry.camera import PinholeCamera
from calib_app.io.clouds import RING_FIELDS, Cloud
from calib_app.io.intrinsics import camera_info_from_mapping

log = logging.getLogger(__name__)

# sensor_msgs/PointField datatypes -> numpy (little endian; byte order set per message)
POINT_FIELD_TYPES = {1: "i1", 2: "u1", 3: "i2", 4: "u2", 5: "i4", 6: "u4", 7: "f4", 8: "f8"}
INTENSITY_FIELDS = ("intensity", "reflectivity", "i")
TIME_FIELDS = ("t", "time", "timestamp", "offset_time")
ABSOLUTE_TIME_S = 1.0  # per-point times with a median above this are absolute (no sweep lasts a second)
IMAGE_ENCODINGS = ("rgb8", "bgr8", "rgba8", "bgra8", "mono8", "mono16", "8uc1", "8uc3", "16uc1",
                   "bayer_rggb8", "bayer_bggr8", "bayer_gbrg8", "bayer_grbg8")
_BAYER = {"bayer_rggb8": "COLOR_BayerRG2RGB", "bayer_bggr8": "COLOR_BayerBG2RGB",
          "bayer_gbrg8": "COLOR_BayerGB2RGB", "bayer_grbg8": "COLOR_BayerGR2RGB"}


def stamp_s(msg: Any) -> float:
    """The header stamp of a message in seconds."""
    st = msg.header.stamp
    return float(st.sec) + 1e-9 * float(st.nanosec)


def frame_id(msg: Any) -> str:
    return str(msg.header.frame_id).lstrip("/")


# -------------------------------------------------------------------------------------------------------- clouds
def _field_dtype(where: str, msg: Any) -> np.dtype:
    """A structured dtype (itemsize = point_step) holding every field of the message that numpy can read."""
    order = ">" if msg.is_bigendian else "<"
    names, formats, offsets = [], [], []
    for f in msg.fields:
        if f.datatype not in POINT_FIELD_TYPES:
            raise InputError(where, f"PointCloud2 field {f.name!r} has unknown datatype {f.datatype}")
        if f.name in names or not f.name:
            continue
        shape = "" if int(f.count) <= 1 else f"({int(f.count)},)"
        names.append(f.name)
        formats.append(f"{shape}{order}{POINT_FIELD_TYPES[f.datatype]}")
        offsets.append(int(f.offset))
    return np.dtype({"names": names, "formats": formats, "offsets": offsets, "itemsize": int(msg.point_step)})


def cloud_points(where: str, msg: Any) -> np.ndarray:
    """The points of a PointCloud2 as a structured array (height * width,), organised rows flattened row by row."""
    missing = [c for c in "xyz" if c not in {f.name for f in msg.fields}]
    if missing:
        raise InputError(where, f"PointCloud2 has no {', '.join(missing)} field (fields: "
                                f"{', '.join(f.name for f in msg.fields) or 'none'})")
    dtype = _field_dtype(where, msg)
    h, w, step, row = int(msg.height), int(msg.width), int(msg.point_step), int(msg.row_step)
    data = np.asarray(msg.data, dtype=np.uint8).reshape(-1)
    if h * w == 0:
        raise InputError(where, "PointCloud2 holds no points (width x height = 0)")
    if row < w * step or data.size < (h - 1) * row + w * step:
        raise InputError(where, f"PointCloud2 data is {data.size} bytes, too short for {h} rows of {w} points of "
                                f"{step} bytes (row_step {row}): truncated message")
    if row == w * step:
        return np.frombuffer(data[: h * w * step].tobytes(), dtype=dtype, count=h * w)
    rows = [np.frombuffer(data[r * row: r * row + w * step].tobytes(), dtype=dtype, count=w) for r in range(h)]
    return np.concatenate(rows)


def _first(names: tuple[str, ...], available: set[str]) -> str | None:
    return next((n for n in names if n in available), None)


def point_times(values: np.ndarray, stamp: float) -> np.ndarray:
    """Per-point times (N,) as the driver stores them -> seconds relative to the header stamp (see module docs)."""
    v = np.asarray(values)
    if np.issubdtype(v.dtype, np.integer):
        t = v.astype(np.float64) * 1e-9
    else:
        t = v.astype(np.float64)
    finite = t[np.isfinite(t)]
    if finite.size and abs(float(np.median(finite))) > ABSOLUTE_TIME_S:
        t = t - stamp
    return t


def decode_cloud(where: str, msg: Any) -> tuple[Cloud, np.ndarray | None]:
    """A PointCloud2 -> (Cloud, per-point times (N,) in s relative to the stamp, or None). InputError when unusable."""
    arr = cloud_points(where, msg)
    names = set(arr.dtype.names)
    pts = np.stack([arr["x"], arr["y"], arr["z"]], axis=1).astype(np.float32)  # (N, 3)
    ikey, rkey, tkey = _first(INTENSITY_FIELDS, names), _first(RING_FIELDS, names), _first(TIME_FIELDS, names)
    inten = None if ikey is None else arr[ikey].astype(np.float32).reshape(len(arr), -1)[:, 0]
    ring = None if rkey is None else arr[rkey].astype(np.int64).reshape(len(arr), -1)[:, 0]
    times = None if tkey is None else point_times(arr[tkey].reshape(len(arr), -1)[:, 0], stamp_s(msg))
    if ring is None and int(msg.height) > 1:
        ring = np.repeat(np.arange(int(msg.height)), int(msg.width))  # an organised scan: one row per beam
    keep = np.isfinite(pts).all(axis=1) & (pts != 0).any(axis=1)  # (N,) NaN/inf and origin points: no return
    if inten is not None:
        keep &= np.isfinite(inten)
    n, kept = len(pts), int(keep.sum())
    if kept == 0:
        raise InputError(where, f"no valid points: all {n} are NaN/inf or at the sensor origin (no returns)")
    if kept < n:
        log.warning("%s: dropped %d of %d points with no return (NaN/inf coordinates or at the sensor origin)",
                    where, n - kept, n)
    if ring is not None and (ring.min() < 0 or ring[keep].min() == ring[keep].max()):
        ring = None  # a driver that leaves the field unset
    cloud = Cloud(pts[keep], None if inten is None else inten[keep], where, n - kept,
                  None if ring is None else ring[keep])
    return cloud, None if times is None else times[keep]


# -------------------------------------------------------------------------------------------------------- images
def _stretch16(where: str, a: np.ndarray) -> np.ndarray:
    top = int(a.max()) if a.size else 0
    log.warning("%s: 16-bit image with brightest value %d, stretched to 8 bits", where, top)
    return np.clip(np.round(a.astype(np.float32) * (255.0 / max(top, 1))), 0, 255).astype(np.uint8)


def _pixels(where: str, msg: Any, channels: int, itemsize: int) -> np.ndarray:
    h, w, step = int(msg.height), int(msg.width), int(msg.step)
    data = np.asarray(msg.data, dtype=np.uint8).reshape(-1)
    if h * w == 0:
        raise InputError(where, "Image is empty (width x height = 0)")
    if step < w * channels * itemsize or data.size < h * step:
        raise InputError(where, f"Image data is {data.size} bytes, too short for {h} rows of step {step} "
                                f"({w}x{h} {msg.encoding}): truncated message")
    rows = data[: h * step].reshape(h, step)[:, : w * channels * itemsize]
    if itemsize == 1:
        return np.ascontiguousarray(rows).reshape(h, w, channels)
    order = ">" if msg.is_bigendian else "<"
    return np.ascontiguousarray(rows).view(f"{order}u2").reshape(h, w, channels)


def decode_image(where: str, msg: Any) -> np.ndarray:
    """A sensor_msgs/Image -> (H, W, 3) uint8 RGB; InputError for an encoding it does not know (listing those)."""
    enc = str(msg.encoding).strip().lower()
    if enc in ("rgb8", "8uc3"):
        return _pixels(where, msg, 3, 1)
    if enc == "bgr8":
        return np.ascontiguousarray(_pixels(where, msg, 3, 1)[:, :, ::-1])
    if enc in ("rgba8", "bgra8"):
        px = _pixels(where, msg, 4, 1)[:, :, :3]
        return np.ascontiguousarray(px if enc == "rgba8" else px[:, :, ::-1])
    if enc in ("mono8", "8uc1"):
        return np.repeat(_pixels(where, msg, 1, 1), 3, axis=2)
    if enc in ("mono16", "16uc1"):
        return np.repeat(_stretch16(where, _pixels(where, msg, 1, 2)), 3, axis=2)
    if enc in _BAYER:
        raw = _pixels(where, msg, 1, 1)[:, :, 0]
        return cv2.cvtColor(raw, getattr(cv2, _BAYER[enc]))
    raise InputError(where, f"image encoding {msg.encoding!r} is not supported (supported: "
                            f"{', '.join(IMAGE_ENCODINGS)})")


def decode_compressed(where: str, msg: Any) -> tuple[np.ndarray, bytes, str]:
    """A sensor_msgs/CompressedImage -> ((H, W, 3) uint8 RGB, the bytes unchanged, ".jpg" or ".png")."""
    data = np.asarray(msg.data, dtype=np.uint8).reshape(-1)
    fmt = str(msg.format).lower()
    if "compresseddepth" in fmt:
        raise InputError(where, f"CompressedImage format {msg.format!r} is a depth image, not a camera image")
    bgr = cv2.imdecode(data, cv2.IMREAD_COLOR | cv2.IMREAD_ANYDEPTH) if data.size else None
    if bgr is None or bgr.size == 0:
        raise InputError(where, f"CompressedImage ({msg.format!r}, {data.size} bytes) is not a readable JPEG/PNG")
    if bgr.dtype != np.uint8:
        bgr = _stretch16(where, bgr)
    ext = ".png" if data[:4].tobytes() == b"\x89PNG" else ".jpg"
    return np.ascontiguousarray(bgr[:, :, ::-1]), data.tobytes(), ext


# ---------------------------------------------------------------------------------------------------- camera_info
def _field(msg: Any, *names: str) -> Any:
    for n in names:
        if hasattr(msg, n):
            return getattr(msg, n)
    return None


def decode_camera_info(where: str, msg: Any) -> PinholeCamera:
    """A sensor_msgs/CameraInfo -> PinholeCamera (the checks and models of calib_app.io.intrinsics)."""
    K = np.asarray(_field(msg, "k", "K"), dtype=np.float64).reshape(-1)
    if K.size != 9 or not np.any(K):
        raise InputError(where, "CameraInfo has no camera matrix K (all zero: the camera is not calibrated)")
    data = {"width": int(msg.width), "height": int(msg.height), "k": K.tolist(),
            "d": np.asarray(_field(msg, "d", "D"), dtype=np.float64).reshape(-1).tolist(),
            "distortion_model": str(msg.distortion_model)}
    return camera_info_from_mapping(where, data)
