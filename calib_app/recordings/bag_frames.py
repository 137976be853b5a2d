"""A ROS 1 / ROS 2 bag -> a Recording of N picked frames, in three streaming passes (memory stays bounded):

1. every message of the chosen topics and of /tf, /tf_static, deserialised one at a time and dropped: the header
   stamps of the scans and images, the first CameraInfo, the frame ids, and the transform buffer;
2. the images that are candidates for the N time slots (``pairing.candidate_slots``), decoded one by one to judge
   darkness and blur, then dropped;
3. the picked images and their scans, read by bag time.

The initial guess is ``T_camera-frame_lidar-frame`` from the transform tree (/tf_static) at the first picked image's
time; the rig's motion between each scan and its image comes from /tf when it holds odometry above the LiDAR frame,
and scans with per-point times are then de-skewed to the image's time.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from calib_app.errors import InputError
from calib_app.geometry.camera import PinholeCamera
from calib_app.recordings import bag as bagio
from calib_app.recordings.frames import RecordedFrame, Recording
from calib_app.recordings.messages import (
    decode_camera_info,
    decode_cloud,
    decode_compressed,
    decode_image,
    frame_id,
    stamp_s,
)
from calib_app.recordings.pairing import Pair, PickConfig, image_quality, pick
from calib_app.recordings.tf import TfBuffer

log = logging.getLogger(__name__)
DESKEW_BINS = 64  # per-point times are de-skewed with this many transforms over the sweep
_CAMERA_SUFFIXES = {"compressed", "image_raw", "image_rect", "image_rect_color", "image_color", "image_mono",
                    "image", "raw"}


@dataclass(frozen=True)
class BagOptions:
    """Topics (None: found automatically), the picking, and intrinsics to use when the bag has no CameraInfo."""

    lidar_topic: str | None = None
    image_topic: str | None = None
    camera_info_topic: str | None = None
    pick: PickConfig = field(default_factory=PickConfig)
    camera: PinholeCamera | None = None


@dataclass
class _Index:
    """What pass 1 gathers."""

    scans: list = field(default_factory=list)  # (stamp s, bag ns)
    images: list = field(default_factory=list)  # (stamp s, bag ns)
    lidar_frame: str = ""
    camera_frame: str = ""
    camera: PinholeCamera | None = None
    tf: TfBuffer = field(default_factory=TfBuffer)
    unstamped: int = 0  # scans and images whose header stamp is 0


def camera_name(image_topic: str) -> str:
    """A folder name for the camera: the image topic without its image_raw/compressed tail ("/cam_front/image_raw"
    -> "cam_front")."""
    parts = [p for p in image_topic.strip("/").split("/") if p]
    while parts and parts[-1] in _CAMERA_SUFFIXES:
        parts.pop()
    return "_".join(parts) or "camera"


def _index(path: Path, reader: Any, topics: bagio.TopicChoice) -> _Index:
    idx = _Index()
    tf_topics = [c.topic for c in reader.connections if c.msgtype == bagio.TF_TYPE]
    conns = bagio.connections(reader, topics.lidar, topics.image, topics.camera_info, *tf_topics)
    for conn, t, msg in bagio.stream(path, reader, conns, "index"):
        if conn.topic in (topics.lidar, topics.image):
            stamp = stamp_s(msg)
            if stamp == 0:  # a driver that leaves the header stamp unset: the recorder's time instead
                idx.unstamped += 1
                stamp = t * 1e-9
        if conn.topic == topics.lidar:
            idx.scans.append((stamp, t))
            idx.lidar_frame = idx.lidar_frame or frame_id(msg)
        elif conn.topic == topics.image:
            idx.images.append((stamp, t))
            idx.camera_frame = idx.camera_frame or frame_id(msg)
        elif conn.topic == topics.camera_info:
            if idx.camera is None:
                idx.camera = decode_camera_info(f"{path}:{conn.topic}", msg)
        elif conn.msgtype == bagio.TF_TYPE:
            idx.tf.add_message(msg, static=conn.topic.rstrip("/").endswith("tf_static"))
    return idx


def _fetch(path: Path, reader: Any, topic: str, bag_ns: int) -> Any:
    conns = bagio.connections(reader, topic)
    for _, _, msg in bagio.stream(path, reader, conns, "read", start=bag_ns, stop=bag_ns + 1):
        return msg
    raise InputError(path, f"the message on {topic} at bag time {bag_ns * 1e-9:.3f} s is gone on a second read")


def _image(path: Path, topics: bagio.TopicChoice, msg: Any) -> tuple[np.ndarray, bytes | None, str]:
    where = f"{path}:{topics.image}"
    if topics.image_type.endswith("CompressedImage"):
        return decode_compressed(where, msg)
    return decode_image(where, msg), None, ".png"


def _deskew(tf: TfBuffer, frame: str, scan_s: float, image_s: float,
            times: np.ndarray | None) -> tuple[np.ndarray, tuple | None]:
    """(motion_T_lidar, per-point motion or None); identity without odometry."""
    motion = tf.motion(frame, scan_s, image_s) if tf.has_motion else None
    if motion is None:
        return np.eye(4), None
    if times is None or not np.isfinite(times).all() or np.ptp(times) <= 0:
        return motion, None
    edges = np.linspace(times.min(), times.max(), DESKEW_BINS + 1)
    mids = 0.5 * (edges[:-1] + edges[1:])
    Ts = [tf.motion(frame, scan_s + float(m), image_s) for m in mids]
    if any(T is None for T in Ts):
        return motion, None
    b = np.clip(np.searchsorted(edges, times, side="right") - 1, 0, DESKEW_BINS - 1)
    return motion, (np.stack(Ts), b)


def _frames(path: Path, reader: Any, topics: bagio.TopicChoice, idx: _Index, picked: list[Pair]) -> list:
    frames = []
    for k, p in enumerate(picked):
        img_ns, scan_ns = idx.images[p.image][1], idx.scans[p.scan][1]
        rgb, data, ext = _image(path, topics, _fetch(path, reader, topics.image, img_ns))
        cloud, times = decode_cloud(f"{path}:{topics.lidar}", _fetch(path, reader, topics.lidar, scan_ns))
        motion, point_motion = _deskew(idx.tf, idx.lidar_frame, p.scan_s, p.image_s, times)
        frames.append(RecordedFrame(f"{k:03d}", cloud, rgb, p.scan_s, p.image_s, motion, times, point_motion,
                                    data, ext, {"bag": str(path), "lidar_topic": topics.lidar,
                                                "image_topic": topics.image, "scan_bag_time_ns": int(scan_ns),
                                                "image_bag_time_ns": int(img_ns)}))
    return frames


def _quality(path: Path, reader: Any, topics: bagio.TopicChoice, idx: _Index):
    def of(i: int) -> tuple[float, float]:
        rgb, _, _ = _image(path, topics, _fetch(path, reader, topics.image, idx.images[i][1]))
        if rgb.shape[:2] != (idx.camera.height, idx.camera.width):
            raise InputError(path, f"the images on {topics.image} are {rgb.shape[1]}x{rgb.shape[0]} but the "
                                   f"camera info is for {idx.camera.width}x{idx.camera.height}")
        return image_quality(rgb)

    return of


def _turn_rate(idx: _Index):
    if not idx.tf.has_motion or not idx.lidar_frame:
        return None
    return lambda t: idx.tf.turn_rate_deg_s(idx.lidar_frame, t)


def read_bag(path: str | Path, options: BagOptions | None = None) -> Recording:
    """Read a recording and pick its frames (see the module docstring). InputError (one line, naming the file) on a
    missing/ambiguous topic, a truncated bag, no intrinsics, no image near any scan, an unknown image encoding."""
    path, options = Path(path), options or BagOptions()
    with bagio.open_bag(path) as reader:
        topics = bagio.choose_topics(path, reader, options.lidar_topic, options.image_topic,
                                     options.camera_info_topic)
        if topics.camera_info is None and options.camera is None:
            raise InputError(path, f"no CameraInfo topic for {topics.image} and no --intrinsics given")
        idx = _index(path, reader, topics)
        if options.camera is not None:
            idx.camera = options.camera
        elif idx.camera is None:
            raise InputError(path, f"no message on {topics.camera_info} and no --intrinsics given")
        picked, table = pick(str(path), np.array([s for s, _ in idx.images]), np.array([s for s, _ in idx.scans]),
                             options.pick, _quality(path, reader, topics, idx), _turn_rate(idx))
        frames = _frames(path, reader, topics, idx, picked)
        kind = "ros2" if reader.is2 else "ros1"
    notes = []
    if idx.unstamped:
        notes.append(f"{idx.unstamped} scans/images have no header stamp (0): paired by the time the recorder "
                     f"received them, which lags the sensor")
    uncovered = [f.name for f, p in zip(frames, picked) if idx.tf.motion(idx.lidar_frame, p.scan_s, p.image_s) is None]
    if idx.tf.has_motion and uncovered:
        notes.append(f"/tf odometry above {idx.lidar_frame!r} does not cover the scan and image times of frame(s) "
                     f"{', '.join(uncovered)}: no motion compensation there")
    T_init = None
    if idx.lidar_frame and idx.camera_frame:
        T_init = idx.tf.lookup(idx.camera_frame, idx.lidar_frame, picked[0].image_s)
    return Recording(str(path), kind, idx.camera, camera_name(topics.image),
                     idx.lidar_frame or "lidar", idx.camera_frame or "camera", T_init, tuple(frames),
                     table,
                     {"lidar": topics.lidar, "image": topics.image, "camera_info": topics.camera_info},
                     tuple(notes))
