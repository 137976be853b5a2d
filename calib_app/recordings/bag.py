"""Open a ROS 1 ``.bag`` or a ROS 2 bag (a folder with metadata.yaml and sqlite3 ``.db3`` or ``.mcap`` files, or one
``.mcap``/``.db3`` file) with rosbags' AnyReader, find the topics a calibration needs, and stream their messages.

rosbags is pure Python and reads every one of these formats without a ROS install; messages are deserialised one at
a time (the bag is never loaded whole). Every failure of the reader becomes one InputError line naming the file.
"""

from __future__ import annotations

import contextlib
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Iterator

from rosbags.highlevel import AnyReader
from rosbags.typesys import Stores, get_typestore
from tqdm import tqdm

from calib_app.errors import InputError

CLOUD_TYPE = "sensor_msgs/msg/PointCloud2"
IMAGE_TYPES = ("sensor_msgs/msg/Image", "sensor_msgs/msg/CompressedImage")
INFO_TYPE = "sensor_msgs/msg/CameraInfo"
TF_TYPE = "tf2_msgs/msg/TFMessage"
ROLES = {"lidar": (CLOUD_TYPE,), "image": IMAGE_TYPES, "camera_info": (INFO_TYPE,)}
OPTIONS = {"lidar": "--lidar-topic", "image": "--image-topic", "camera_info": "--camera-info-topic"}


@dataclass(frozen=True)
class TopicChoice:
    """The topics one calibration reads ({role: topic or None}) and their message types."""

    lidar: str
    image: str
    camera_info: str | None
    image_type: str


def is_recording(path: str | Path) -> bool:
    p = Path(path)
    return p.suffix.lower() in (".bag", ".mcap", ".db3") or (p / "metadata.yaml").is_file()


def _bag_paths(path: Path) -> list[Path]:
    """What AnyReader opens: the .bag file, or the ROS 2 bag folder (a lone .mcap/.db3's folder when it has a
    metadata.yaml)."""
    if not path.exists():
        raise InputError(path, "no such file or folder")
    if path.is_dir():
        if not (path / "metadata.yaml").is_file():
            raise InputError(path, "not a ROS 2 bag folder (no metadata.yaml) and not a ROS 1 .bag file")
        return [path]
    suffix = path.suffix.lower()
    if suffix == ".bag":
        return [path]
    if suffix in (".mcap", ".db3"):
        return [path.parent] if (path.parent / "metadata.yaml").is_file() else [path]
    raise InputError(path, f"unknown recording {path.suffix or '(no extension)'!r}: expected a ROS 1 .bag, a ROS 2 "
                           f"bag folder (metadata.yaml), .mcap or .db3")


def _reason(e: BaseException) -> str:
    text = " ".join(str(e).split()) or type(e).__name__
    return text[:200]


@contextlib.contextmanager
def open_bag(path: str | Path) -> Iterator[Any]:
    """AnyReader over the recording, opened; InputError naming the file when it cannot be read (truncated, not a
    bag, no type definitions)."""
    path = Path(path)
    paths = _bag_paths(path)
    reader = AnyReader(paths, default_typestore=get_typestore(Stores.ROS2_HUMBLE))
    try:
        reader.open()
    except Exception as e:  # rosbags raises its reader errors, and OSError/struct errors on damaged files
        raise InputError(path, f"cannot read the recording ({_reason(e)}): truncated or not a bag") from None
    try:
        yield reader
    finally:
        with contextlib.suppress(Exception):
            reader.close()


def topics_by_type(reader: Any) -> dict[str, str]:
    """{topic: message type} of the recording, sorted by topic."""
    return {c.topic: c.msgtype for c in sorted(reader.connections, key=lambda c: c.topic)}


def _listing(topics: dict[str, str]) -> str:
    return ", ".join(f"{t} ({m.rsplit('/', 1)[-1]})" for t, m in topics.items()) or "none"


def pick_topic(path: str | Path, topics: dict[str, str], role: str, given: str | None,
               required: bool = True) -> str | None:
    """The topic for ``role`` (lidar, image, camera_info): ``given`` checked against the recording, else the only
    topic of that kind. InputError listing the candidates (or every topic) when there is none or several."""
    kinds = ROLES[role]
    if given is not None:
        if given not in topics:
            raise InputError(path, f"no topic {given} ({OPTIONS[role]}); the recording has: {_listing(topics)}")
        if topics[given] not in kinds:
            raise InputError(path, f"{OPTIONS[role]} {given} is a {topics[given]}, expected {' or '.join(kinds)}")
        return given
    found = [t for t, m in topics.items() if m in kinds]
    if len(found) == 1:
        return found[0]
    if not found:
        if not required:
            return None
        raise InputError(path, f"no {' or '.join(k.rsplit('/', 1)[-1] for k in kinds)} topic; the recording has: "
                               f"{_listing(topics)}")
    raise InputError(path, f"several {role} topics: {', '.join(found)}; choose one with {OPTIONS[role]}")


def choose_topics(path: str | Path, reader: Any, lidar: str | None = None, image: str | None = None,
                  camera_info: str | None = None) -> TopicChoice:
    """The LiDAR, image and camera_info topics (camera_info optional; a lone CameraInfo beside several images is
    taken only when the image topic's namespace matches)."""
    topics = topics_by_type(reader)
    lidar_t = pick_topic(path, topics, "lidar", lidar)
    image_t = pick_topic(path, topics, "image", image)
    infos = [t for t, m in topics.items() if m == INFO_TYPE]
    if camera_info is None and len(infos) > 1:
        ns = image_t.rsplit("/", 1)[0]
        same = [t for t in infos if t.rsplit("/", 1)[0] == ns or t.startswith(ns + "/")]
        if len(same) == 1:
            camera_info = same[0]
    info_t = pick_topic(path, topics, "camera_info", camera_info, required=False)
    return TopicChoice(lidar_t, image_t, info_t, topics[image_t])


def connections(reader: Any, *topics: str | None) -> list[Any]:
    wanted = {t for t in topics if t}
    return [c for c in reader.connections if c.topic in wanted]


def stream(path: str | Path, reader: Any, conns: list[Any], desc: str, start: int | None = None,
           stop: int | None = None) -> Iterator[tuple[Any, int, Any]]:
    """(connection, bag time ns, deserialised message) for the given connections in time order, one at a time
    (``start``/``stop``: bag times in ns), with a progress bar on a terminal for a whole pass. A message that
    cannot be read is an InputError naming the file."""
    total = sum(c.msgcount for c in conns)
    bar = None
    if sys.stderr.isatty() and start is None and total > 50:  # a whole pass, not a look-up by bag time
        bar = tqdm(total=total, desc=desc, unit="msg", file=sys.stderr, leave=False)
    try:
        for conn, t, raw in reader.messages(connections=conns, start=start, stop=stop):
            try:
                msg = reader.deserialize(raw, conn.msgtype)
            except Exception as e:
                raise InputError(path, f"message on {conn.topic} at bag time {t * 1e-9:.3f} s cannot be read "
                                       f"({_reason(e)}): truncated or damaged bag") from None
            if bar is not None:
                bar.update(1)
            yield conn, t, msg
    except InputError:
        raise
    except Exception as e:  # a chunk or index that ends early
        raise InputError(path, f"cannot read the recording ({_reason(e)}): truncated or damaged bag") from None
    finally:
        if bar is not None:
            bar.close()
