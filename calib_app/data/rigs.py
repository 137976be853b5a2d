"""Index the real rig layout (``calib_app.io.rig``) as registration pairs, split by time.

    ROOT/RIG/rig.yaml, ROOT/RIG/FRAME/cloud.*, ROOT/RIG/FRAME/CAMERA/{image.*, camera_info.yaml, T_cam_lidar.txt}

(ROOT may also be one rig folder.) Every camera image with a reference extrinsic is one pair (cloud, image,
T_cam_lidar); views without ``T_cam_lidar.txt`` are skipped. The split is by time, never at random: a spec
``"RIG:A-B"`` (``ProtocolConfig.rig_train_frames``) puts frames A..B (positions in rig.yaml's time order, inclusive)
of that rig into the training split; every other frame of that rig, and every frame of a rig not named, is a test
frame. So no test frame shares a scan with a training one, and whole rigs can be kept unseen.

``load`` returns what ``KittiOdometryIndex.load`` does: the scan as read (LiDAR frame at scan time), the image
undistorted with cv2 keeping K when its camera has distortion, K, and the reference T_cam_lidar (which already
includes meta.yaml's motion, so it maps the scan-time points onto the image).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from calib_app.errors import InputError
from calib_app.io.clouds import read_cloud
from calib_app.io.images import read_image, undistorted_image
from calib_app.io.intrinsics import check_image_matches
from calib_app.io.rig import RigFrame, RigView, find_rigs, read_rig

SPLITS = ("train", "test", "all")


@dataclass(frozen=True, eq=False)
class RigPair:
    """One (cloud, image) pair of a rig: sequence = the rig's name, frame = the frame folder, camera = the camera
    folder, position = the frame's index in the rig's time order."""

    sequence: str
    frame: str
    camera: str
    position: int
    cloud_path: Path
    image_path: Path
    view: RigView


def parse_frame_spec(spec: str) -> tuple[str, int, int]:
    """``"RIG:A-B"`` (or ``"RIG:A"``) -> (rig, A, B); ValueError on anything else."""
    rig, sep, rng = spec.rpartition(":")
    if not sep or not rig:
        raise ValueError(f"frame range {spec!r}: expected RIG:FIRST-LAST (positions in rig.yaml's time order)")
    first, _, last = rng.partition("-")
    try:
        a, b = int(first), int(last or first)
    except ValueError:
        raise ValueError(f"frame range {spec!r}: FIRST and LAST must be integers") from None
    if a < 0 or b < a:
        raise ValueError(f"frame range {spec!r}: expected 0 <= FIRST <= LAST")
    return rig, a, b


def train_positions(specs: tuple[str, ...]) -> dict[str, set[int]]:
    """{rig name: frame positions in the training split} from ``"RIG:A-B"`` specs."""
    out: dict[str, set[int]] = {}
    for s in specs:
        rig, a, b = parse_frame_spec(s)
        out.setdefault(rig, set()).update(range(a, b + 1))
    return out


def in_split(split: str, rig: str, position: int, train: dict[str, set[int]]) -> bool:
    if split == "all":
        return True
    is_train = position in train.get(rig, set())
    return is_train if split == "train" else not is_train


class RigPairIndex:
    """All (cloud, image, camera) pairs with a reference of the rigs under ``root`` in ``split``, sorted by
    (rig, frame position, camera order).

    train_frames: ``"RIG:A-B"`` specs of the training frames (module docstring); rigs: only these rig names;
    cameras: only these camera names (None = all)."""

    def __init__(self, root: str | Path, split: str = "all", train_frames: tuple[str, ...] = (),
                 rigs: tuple[str, ...] | None = None, cameras: tuple[str, ...] | None = None):
        if split not in SPLITS:
            raise ValueError(f"split must be one of {SPLITS}, got {split!r}")
        self.root = Path(root)
        train = train_positions(train_frames)
        self.rigs = [read_rig(p) for p in find_rigs(self.root)]
        pairs: list[RigPair] = []
        for rig in self.rigs:
            if rigs is not None and rig.name not in rigs:
                continue
            for pos, frame in enumerate(rig.frames):
                if not in_split(split, rig.name, pos, train):
                    continue
                pairs.extend(_frame_pairs(rig.name, rig.cameras, pos, frame, cameras))
        self.pairs = pairs
        self.split = split

    def __len__(self) -> int:
        return len(self.pairs)

    def load(self, i: int) -> tuple[np.ndarray, np.ndarray | None, np.ndarray, np.ndarray, np.ndarray]:
        """Pair i -> (points (N, 3) float32 LiDAR frame at scan time, intensity (N,) or None, image (H, W, 3) uint8
        RGB undistorted, K (3, 3), T_cam_lidar (4, 4) the reference of that image)."""
        pair = self.pairs[i]
        view = pair.view
        cloud = read_cloud(pair.cloud_path)
        image = read_image(pair.image_path)
        check_image_matches(view.camera, image, view.image_path, view.intrinsics_path)
        image, cam = undistorted_image(image, view.camera)
        return cloud.points, cloud.intensity, image, cam.K.copy(), np.array(view.T_cam_lidar, dtype=np.float64)


def _frame_pairs(rig: str, order: tuple[str, ...], pos: int, frame: RigFrame,
                 cameras: tuple[str, ...] | None) -> list[RigPair]:
    names = [c for c in order if c in frame.views] + [c for c in frame.views if c not in order]
    out = []
    for c in names:
        view = frame.views[c]
        if view.T_cam_lidar is None or (cameras is not None and c not in cameras):
            continue
        out.append(RigPair(rig, frame.name, c, pos, frame.cloud_path, view.image_path, view))
    return out


def is_rig_data(root: str | Path) -> bool:
    """True when ``root`` is a rig folder or holds rig folders (and is not a KITTI Odometry-layout folder)."""
    root = Path(root)
    if (root / "sequences").is_dir() or not root.is_dir():
        return False
    try:
        find_rigs(root)
    except InputError:
        return False
    return True
