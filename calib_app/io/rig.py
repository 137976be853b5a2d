"""A rig folder: frames of one rig (one LiDAR, several cameras), each image with its reference extrinsic.

Layout (docs/inputs.md; the shared real frames use it)::

    RIG/rig.yaml                         optional: cameras (names), frames (time order), consecutive, licence, notes
    RIG/FRAME/cloud.bin | cloud.pcd      one LiDAR scan, shared by the frame's cameras (any io.clouds format)
    RIG/FRAME/CAMERA/image.png | .jpg    the image
    RIG/FRAME/CAMERA/camera_info.yaml    intrinsics (any io.intrinsics format; ROS camera_info, distortion included)
    RIG/FRAME/CAMERA/T_cam_lidar.txt     optional: the reference extrinsic this image agrees with (4x4 or 3x4)
    RIG/FRAME/CAMERA/meta.yaml           optional: static_T_cam_lidar, motion_T_lidar, timestamps {scan_s, image_s}

Convention: ``p_cam = T_cam_lidar @ p_lidar``. ``static_T_cam_lidar`` is the rig's fixed extrinsic; ``motion_T_lidar``
takes points from the LiDAR frame at scan time to the LiDAR frame at image time (the rig moved in between), so that
``T_cam_lidar = static_T_cam_lidar @ motion_T_lidar``. Without meta.yaml the static extrinsic is the reference and
the motion the identity. ``read_rig`` reads and checks the small files (YAML, matrices, intrinsics) of every frame;
``load_view`` reads one camera's image and the frame's scan. Every problem is an InputError naming the file.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable

import numpy as np
import yaml

from calib_app.errors import InputError
from calib_app.geometry.camera import PinholeCamera
from calib_app.geometry.se3 import apply
from calib_app.io.clouds import CLOUD_SUFFIXES, Cloud, read_cloud
from calib_app.io.extrinsics import read_extrinsic, rigid_or_error
from calib_app.io.images import read_image
from calib_app.io.intrinsics import check_image_matches, read_intrinsics
from calib_app.io.text import read_text_file

RIG_FILE = "rig.yaml"
IMAGE_NAMES = ("image.png", "image.jpg", "image.jpeg")
INTRINSICS_NAME = "camera_info.yaml"
REFERENCE_NAME = "T_cam_lidar.txt"
META_NAME = "meta.yaml"
# a reference that disagrees with static @ motion by more than this is a broken meta.yaml (rounding is ~1e-6)
CONSISTENCY_TOL = 1e-4
SAFE_LOADER = getattr(yaml, "CSafeLoader", yaml.SafeLoader)


@dataclass(frozen=True, eq=False)
class RigView:
    """One camera's image of one frame.

    camera_name: the camera's folder name; image_path; camera: PinholeCamera (distortion as camera_info gives it);
    T_cam_lidar: (4, 4) reference the image agrees with, or None when the folder has none; static_T_cam_lidar:
    (4, 4) the rig's fixed extrinsic (= T_cam_lidar without meta.yaml); motion_T_lidar: (4, 4) scan time -> image
    time LiDAR motion (identity when unknown); scan_s / image_s: timestamps in seconds or None.
    """

    camera_name: str
    image_path: Path
    intrinsics_path: Path
    camera: PinholeCamera
    T_cam_lidar: np.ndarray | None
    static_T_cam_lidar: np.ndarray | None
    motion_T_lidar: np.ndarray
    scan_s: float | None = None
    image_s: float | None = None

    @property
    def has_motion(self) -> bool:
        return not np.array_equal(self.motion_T_lidar, np.eye(4))


@dataclass(frozen=True, eq=False)
class RigFrame:
    """One scan and the images taken with it: name (folder), cloud_path, views {camera name: RigView}."""

    name: str
    cloud_path: Path
    views: dict[str, RigView]


@dataclass(frozen=True, eq=False)
class Rig:
    """A rig folder: name, root, cameras (names, rig.yaml's order), frames (time order), consecutive (rig.yaml's
    flag: the frames follow each other in time), info (rig.yaml as read, {} without one)."""

    name: str
    root: Path
    cameras: tuple[str, ...]
    frames: tuple[RigFrame, ...]
    consecutive: bool = False
    info: dict[str, Any] | None = None

    def views(self, camera: str) -> list[tuple[RigFrame, RigView]]:
        """The frames that have an image of ``camera``, in time order, with that image."""
        return [(f, f.views[camera]) for f in self.frames if camera in f.views]


@dataclass(frozen=True, eq=False)
class LoadedView:
    """What one camera of one frame calibrates on: cloud (io.clouds.Cloud, LiDAR frame at scan time), image (H, W, 3)
    uint8 RGB, view (RigView)."""

    cloud: Cloud
    image: np.ndarray
    view: RigView

    def points_at_image_time(self) -> np.ndarray:
        """(N, 3) float32: the scan moved by ``motion_T_lidar`` into the LiDAR frame at image time, where
        ``static_T_cam_lidar`` projects it onto the image."""
        if not self.view.has_motion:
            return self.cloud.points
        return apply(self.view.motion_T_lidar, self.cloud.points.astype(np.float64)).astype(np.float32)


def same_rig_state(T_a: np.ndarray | None, camera_a: PinholeCamera, T_b: np.ndarray | None,
                   camera_b: PinholeCamera) -> bool:
    """True when two images share one calibration: the same static extrinsic ((4, 4), or both unknown: None) and the
    same camera (size, K, distortion), so that frames of both can be calibrated together."""
    if (T_a is None) != (T_b is None) or (T_a is not None and not np.allclose(T_a, T_b, atol=1e-9)):
        return False
    return (camera_a.size == camera_b.size and np.allclose(camera_a.K, camera_b.K)
            and np.asarray(camera_a.dist).shape == np.asarray(camera_b.dist).shape
            and np.allclose(camera_a.dist, camera_b.dist))


def largest_shared_group(items: list, same: Callable[[Any, Any], bool]) -> tuple[list[int], int]:
    """(indices of the largest group of ``items`` that share one calibration, number of groups): each item joins the
    first group whose first item is ``same`` as it; of equal groups the earliest."""
    groups: list[list[int]] = []
    for i, item in enumerate(items):
        for g in groups:
            if same(items[g[0]], item):
                g.append(i)
                break
        else:
            groups.append([i])
    return max(groups, key=len, default=[]), len(groups)


def spread_indices(length: int, n: int) -> np.ndarray:
    """(min(n, length),) int64 indices spread evenly over range(length), first and last included."""
    return np.unique(np.linspace(0, length - 1, min(n, length)).round().astype(np.int64))


# ------------------------------------------------------------------------------------------------------- finding
def is_rig_folder(path: str | Path) -> bool:
    """True when ``path`` holds a rig.yaml, or frame folders with a cloud and camera folders with an image."""
    path = Path(path)
    if (path / RIG_FILE).is_file():
        return True
    return path.is_dir() and any(_cloud_file(d) is not None and _camera_dirs(d) for d in _subdirs(path))


def find_rigs(path: str | Path) -> list[Path]:
    """``path`` itself when it is a rig folder, else its sub-folders that are (sorted); InputError when none is."""
    path = Path(path)
    if not path.is_dir():
        raise InputError(path, "no such folder" if not path.exists() else "not a folder")
    if is_rig_folder(path):
        return [path]
    rigs = [d for d in _subdirs(path) if is_rig_folder(d)]
    if not rigs:
        raise InputError(path, f"no rig folders (expected {RIG_FILE} or FRAME/cloud.* with FRAME/CAMERA/image.* "
                               "here or in its sub-folders)")
    return rigs


def _subdirs(path: Path) -> list[Path]:
    return sorted(d for d in path.iterdir() if d.is_dir() and not d.name.startswith("."))


def _cloud_file(frame_dir: Path) -> Path | None:
    found = [frame_dir / f"cloud{s}" for s in CLOUD_SUFFIXES if (frame_dir / f"cloud{s}").is_file()]
    return found[0] if found else None


def _image_file(camera_dir: Path) -> Path | None:
    found = [camera_dir / n for n in IMAGE_NAMES if (camera_dir / n).is_file()]
    return found[0] if found else None


def _camera_dirs(frame_dir: Path) -> list[Path]:
    return [d for d in _subdirs(frame_dir) if _image_file(d) is not None]


# ------------------------------------------------------------------------------------------------------- reading
def read_rig(path: str | Path) -> Rig:
    """Read a rig folder (module docstring): every frame's intrinsics, reference and meta.yaml, checked."""
    root = Path(path)
    if not root.is_dir():
        raise InputError(root, "no such folder" if not root.exists() else "not a folder")
    info = _read_rig_yaml(root / RIG_FILE) if (root / RIG_FILE).is_file() else {}
    frame_names = _listed(root / RIG_FILE, info, "frames") or [d.name for d in _subdirs(root)
                                                                if _cloud_file(d) is not None]
    frames = tuple(_read_frame(root / name) for name in frame_names)
    if not frames:
        raise InputError(root, "no frames (expected FRAME/cloud.bin or FRAME/cloud.pcd folders)")
    seen = [c for f in frames for c in f.views]
    cameras = tuple(_listed(root / RIG_FILE, info, "cameras") or dict.fromkeys(seen))
    missing = [c for c in cameras if c not in seen]
    if missing:
        raise InputError(root / RIG_FILE, f"camera {missing[0]!r} is listed but no frame has an image of it")
    return Rig(name=str(info.get("rig") or root.name), root=root, cameras=cameras, frames=frames,
               consecutive=bool(info.get("consecutive", False)), info=info)


def _read_rig_yaml(path: Path) -> dict[str, Any]:
    data = _yaml(path)
    if not isinstance(data, dict):
        raise InputError(path, "expected a mapping (rig, cameras, frames, ...)")
    return data


def _yaml(path: Path) -> Any:
    text = read_text_file(path, "a YAML file")
    try:
        return yaml.load(text, Loader=SAFE_LOADER)  # the safe loader (its C version when libyaml is present)
    except yaml.YAMLError as e:
        first = " ".join(str(e).split())[:160]
        raise InputError(path, f"malformed YAML ({first})") from None


def _listed(path: Path, info: dict[str, Any], key: str) -> list[str]:
    """rig.yaml's list of frame or camera names (cameras may be {name: ...} mappings); [] when absent."""
    items = info.get(key)
    if items is None:
        return []
    if not isinstance(items, list):
        raise InputError(path, f"{key!r} must be a list, got {type(items).__name__}")
    names = [str(it["name"]) if isinstance(it, dict) and "name" in it else str(it) for it in items]
    if len(set(names)) != len(names):
        raise InputError(path, f"{key!r} lists a name twice")
    return names


def _read_frame(frame_dir: Path) -> RigFrame:
    if not frame_dir.is_dir():
        raise InputError(frame_dir, "frame folder listed in rig.yaml is missing")
    cloud = _cloud_file(frame_dir)
    if cloud is None:
        raise InputError(frame_dir, f"no cloud file (expected cloud{' or cloud'.join(CLOUD_SUFFIXES)})")
    views = {d.name: _read_view(d) for d in _camera_dirs(frame_dir)}
    if not views:
        raise InputError(frame_dir, "no camera folder with an image (expected CAMERA/image.png or .jpg)")
    return RigFrame(frame_dir.name, cloud, views)


def _read_view(camera_dir: Path) -> RigView:
    image = _image_file(camera_dir)
    intrinsics = camera_dir / INTRINSICS_NAME
    if not intrinsics.is_file():
        raise InputError(intrinsics, "missing (every camera folder needs its camera_info.yaml)")
    camera = read_intrinsics(intrinsics)
    ref_path = camera_dir / REFERENCE_NAME
    T_ref = read_extrinsic(ref_path) if ref_path.is_file() else None
    meta_path = camera_dir / META_NAME
    meta = _yaml(meta_path) if meta_path.is_file() else {}
    if not isinstance(meta, dict):
        raise InputError(meta_path, "expected a mapping (static_T_cam_lidar, motion_T_lidar, timestamps)")
    static = _matrix(meta_path, meta, "static_T_cam_lidar")
    motion = _matrix(meta_path, meta, "motion_T_lidar")
    motion = np.eye(4) if motion is None else motion
    if static is None and T_ref is not None:
        static = T_ref @ np.linalg.inv(motion)
    if T_ref is not None and static is not None:
        gap = float(np.abs(static @ motion - T_ref).max())
        if gap > CONSISTENCY_TOL:
            raise InputError(meta_path, f"static_T_cam_lidar @ motion_T_lidar differs from {REFERENCE_NAME} by "
                                        f"{gap:.3g} (expected T_cam_lidar = static_T_cam_lidar @ motion_T_lidar)")
    stamps = meta.get("timestamps") or {}
    if not isinstance(stamps, dict):
        raise InputError(meta_path, "'timestamps' must be a mapping {scan_s, image_s}")
    return RigView(camera_dir.name, image, intrinsics, camera, T_ref, static, motion,
                   _seconds(meta_path, stamps, "scan_s"), _seconds(meta_path, stamps, "image_s"))


def _matrix(path: Path, meta: dict[str, Any], key: str) -> np.ndarray | None:
    if meta.get(key) is None:
        return None
    return rigid_or_error(path, meta[key], key)


def _seconds(path: Path, stamps: dict[str, Any], key: str) -> float | None:
    v = stamps.get(key)
    if v is None:
        return None
    try:
        return float(v)
    except (TypeError, ValueError):
        raise InputError(path, f"timestamps.{key} must be a number of seconds, got {v!r}") from None


def load_view(frame: RigFrame, camera: str) -> LoadedView:
    """Read ``camera``'s image and the frame's scan, and check the image against its intrinsics' size."""
    if camera not in frame.views:
        raise InputError(frame.cloud_path.parent, f"no image of camera {camera!r} in this frame")
    view = frame.views[camera]
    image = read_image(view.image_path)
    check_image_matches(view.camera, image, view.image_path, view.intrinsics_path)
    return LoadedView(read_cloud(frame.cloud_path), image, view)
