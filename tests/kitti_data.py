"""Where the real KITTI frames are: ../shared/data beside the checkout (CC BY-NC-SA, read in place, never copied).

A plain module (not conftest) so test files can import it without clashing with the sub-folders' conftest modules.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
# ../shared/data beside the checkout; CALIB_APP_SHARED_DATA overrides it (e.g. a CI clone elsewhere).
SHARED_DATA = Path(os.environ.get("CALIB_APP_SHARED_DATA", REPO / ".." / "shared" / "data"))
if not SHARED_DATA.is_dir() and Path("/work/shared/data").is_dir():
    SHARED_DATA = Path("/work/shared/data")
KITTI_OBJECT = SHARED_DATA / "kitti_object"
KITTI_FRAME_IDS = ("000000", "000001", "000002")


@dataclass(frozen=True)
class KittiFrame:
    """Paths of one KITTI object-detection frame (calib serves as both intrinsics and extrinsic, camera 2)."""

    id: str
    cloud: Path
    image: Path
    calib: Path
    label: Path


def kitti_frame_paths(frame_id: str) -> KittiFrame:
    d = KITTI_OBJECT / frame_id
    return KittiFrame(frame_id, d / "velodyne" / f"{frame_id}.bin", d / "image_2" / f"{frame_id}.png",
                      d / "calib" / f"{frame_id}.txt", d / "label_2" / f"{frame_id}.txt")
