"""Small rig folders for tests, written from a shared real rig: a few frames and cameras, the images and clouds
copied, each camera's stored extrinsic optionally moved by a known offset (meta.yaml and T_cam_lidar.txt together).

The shared rigs' licences stay in their rig.yaml: the copies live in a test's tmp_path only.
"""

from __future__ import annotations

import shutil
from functools import lru_cache
from pathlib import Path

import numpy as np
import yaml

from calib_app.io.rig import read_rig


@lru_cache(maxsize=4)
def source_rig(src: Path):
    return read_rig(src)  # the small files of every frame: read once per source rig and test session


def _matrix_text(T: np.ndarray) -> str:
    return "\n".join(" ".join(repr(float(x)) for x in row) for row in T) + "\n"


def small_rig(src: Path, dst: Path, frames: tuple[str, ...], cameras: tuple[str, ...],
              offsets: dict[str, np.ndarray] | None = None, rig_yaml: dict | None = None) -> Path:
    """Write ``frames`` x ``cameras`` of the rig ``src`` to ``dst``; ``offsets`` {camera: (4, 4) T_delta}: the stored
    static extrinsic becomes ``T_delta @ static`` (the reference of the original stays in ``src``)."""
    rig = source_rig(Path(src))
    by_name = {f.name: f for f in rig.frames}
    dst.mkdir(parents=True)
    for name in frames:
        frame = by_name[name]
        (dst / name).mkdir()
        shutil.copyfile(frame.cloud_path, dst / name / frame.cloud_path.name)
        for cam in cameras:
            view = frame.views[cam]
            cdir = dst / name / cam
            cdir.mkdir()
            shutil.copyfile(view.image_path, cdir / view.image_path.name)
            shutil.copyfile(view.intrinsics_path, cdir / "camera_info.yaml")
            static = view.static_T_cam_lidar
            if offsets and cam in offsets:
                static = offsets[cam] @ static
            meta = {"static_T_cam_lidar": static.tolist(), "motion_T_lidar": view.motion_T_lidar.tolist(),
                    "timestamps": {"scan_s": view.scan_s, "image_s": view.image_s}}
            (cdir / "meta.yaml").write_text(yaml.safe_dump(meta))
            (cdir / "T_cam_lidar.txt").write_text(_matrix_text(static @ view.motion_T_lidar))
    info = {"rig": dst.name, "cameras": list(cameras), "frames": list(frames), **(rig_yaml or {})}
    (dst / "rig.yaml").write_text(yaml.safe_dump(info, sort_keys=False))
    return dst
