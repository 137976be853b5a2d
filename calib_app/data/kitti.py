"""Index a dataset in the KITTI Odometry layout (real KITTI or ``calib-app synth`` output).

    ROOT/sequences/XX/velodyne/NNNNNN.bin
    ROOT/sequences/XX/image_2/NNNNNN.png   (and image_3/ for the second colour camera, when present)
    ROOT/sequences/XX/calib.txt            (P0..P3, Tr)
    ROOT/poses/XX.txt                      (not needed here)

As in CorrI2P, both colour cameras give a pair per frame: (cloud, image_2, cam2 extrinsic) and (cloud, image_3,
cam3 extrinsic). A camera is used for a sequence only when its image folder exists.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

import cv2
import numpy as np

from calib_app.errors import InputError
from calib_app.geometry.camera import PinholeCamera
from calib_app.io.clouds import read_cloud
from calib_app.io.images import read_image
from calib_app.io.kitti import read_kitti_calib, write_kitti_odometry_calib

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg")


@dataclass(frozen=True)
class FramePair:
    """One (cloud, image) pair: sequence id "00", frame id "000123", colour camera 2 or 3, and the files."""

    sequence: str
    frame: str
    camera: int
    cloud_path: Path
    image_path: Path
    calib_path: Path


class KittiOdometryIndex:
    """All (cloud, image, camera) pairs of ``root``, sorted by (sequence, frame, camera).

    sequences: the sequence numbers to index (ints or "00" strings); None = all found.
    cameras: which colour cameras to pair (default both, 2 and 3).
    """

    def __init__(self, root: str | Path, sequences: tuple[int | str, ...] | None = None,
                 cameras: tuple[int, ...] = (2, 3)):
        self.root = Path(root)
        seq_dir = self.root / "sequences"
        if not seq_dir.is_dir():
            raise InputError(self.root, "not a KITTI Odometry layout dataset (no sequences/ folder)")
        for c in cameras:
            if c not in (2, 3):
                raise ValueError(f"cameras must be 2 and/or 3 (the colour cameras), got {cameras}")
        found = sorted(p.name for p in seq_dir.iterdir() if p.is_dir() and p.name.isdigit())
        if sequences is None:
            wanted = found
        else:
            names = {f"{int(s):02d}" for s in sequences}
            wanted = [s for s in found if f"{int(s):02d}" in names]
        self.sequences: list[str] = wanted
        self.cameras = tuple(cameras)
        pairs: list[FramePair] = []
        for s in wanted:
            d = seq_dir / s
            calib = d / "calib.txt"
            velo = d / "velodyne"
            if not velo.is_dir() or not calib.is_file():
                continue
            clouds = {p.stem: p for p in velo.iterdir() if p.suffix == ".bin"}
            for cam in cameras:
                img_dir = d / f"image_{cam}"
                if not img_dir.is_dir():
                    continue
                images = {p.stem: p for p in img_dir.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES}
                for frame in sorted(set(clouds) & set(images)):
                    pairs.append(FramePair(s, frame, cam, clouds[frame], images[frame], calib))
        pairs.sort(key=lambda p: (p.sequence, p.frame, p.camera))
        self.pairs = pairs

    def __len__(self) -> int:
        return len(self.pairs)

    def frames(self, sequence: int | str) -> list[str]:
        """Frame ids of one sequence that have a cloud and at least one image."""
        s = f"{int(sequence):02d}"
        return sorted({p.frame for p in self.pairs if p.sequence == s})

    def calib(self, pair: FramePair):
        """The KittiCalib of the pair's camera (cached per file and camera)."""
        return _read_calib(str(pair.calib_path), pair.camera)

    def load(self, i: int) -> tuple[np.ndarray, np.ndarray | None, np.ndarray, np.ndarray, np.ndarray]:
        """Pair i -> (points (N, 3) float32 LiDAR frame, intensity (N,) or None, image (H, W, 3) uint8 RGB,
        K (3, 3), T_cam_lidar (4, 4) of that camera)."""
        pair = self.pairs[i]
        cloud = read_cloud(pair.cloud_path)
        image = read_image(pair.image_path)
        cal = self.calib(pair)
        return cloud.points, cloud.intensity, image, cal.K.copy(), cal.T_cam_lidar.copy()


@lru_cache(maxsize=64)
def _read_calib(path: str, camera: int):
    return read_kitti_calib(path, camera=camera)


def write_toy_dataset(root: str | Path, sequences: int = 2, frames: int = 2, seed: int = 0,
                      width: int = 1024, height: int = 320, n_points: int = 6000) -> Path:
    """A tiny KITTI-Odometry-layout dataset of random boxes on a ground plane, for tests and smoke runs.

    Each frame: a cloud of points on the ground and on a few boxes (LiDAR frame: x forward, y left, z up, sensor
    1.7 m above the ground), and an image that is those points splatted through the camera 2 (and 3) extrinsic,
    coloured by height and surface, so image and cloud share structure. Not a substitute for ``calib-app synth``.
    """
    root = Path(root)
    rng = np.random.default_rng(seed)
    fx = 0.55 * width
    K = np.array([[fx, 0, width / 2 - 0.5], [0, fx, height / 2 - 0.5], [0, 0, 1.0]])
    # velodyne -> camera 0: x_cam = -y_lidar, y_cam = -z_lidar, z_cam = x_lidar, plus a small offset
    Tr = np.eye(4)
    Tr[:3, :3] = np.array([[0, -1, 0], [0, 0, -1], [1, 0, 0]], float)
    Tr[:3, 3] = (0.0, -0.08, -0.27)
    P = {}
    for i, b in enumerate((0.0, -0.54, 0.06, -0.48)):
        M = np.zeros((3, 4))
        M[:, :3] = K
        M[:, 3] = K @ np.array([b, 0.0, 0.0])
        P[f"P{i}"] = M
    for s in range(sequences):
        d = root / "sequences" / f"{s:02d}"
        (d / "velodyne").mkdir(parents=True, exist_ok=True)
        write_kitti_odometry_calib(d / "calib.txt", P, Tr)
        for f in range(frames):
            g = rng.uniform([-30, -30], [30, 30], (int(n_points * 0.5), 2))
            ground = np.c_[g, np.full(len(g), -1.7) + rng.normal(0, 0.02, len(g))]
            parts, colour = [ground], [np.full(len(g), 0.3)]
            for _ in range(8):
                c = rng.uniform([3, -12], [25, 12])
                size = rng.uniform([0.5, 0.5, 0.8], [4, 4, 4])
                m = int(n_points * 0.5 / 8)
                q = rng.uniform(-0.5, 0.5, (m, 3)) * size
                face = rng.integers(0, 3, m)
                q[np.arange(m), face] = np.sign(q[np.arange(m), face]) * size[face] / 2
                q[:, :2] += c
                q[:, 2] += size[2] / 2 - 1.7
                parts.append(q)
                colour.append(np.full(m, rng.uniform(0.5, 1.0)))
            pts = np.concatenate(parts).astype(np.float32)
            inten = np.concatenate(colour).astype(np.float32)
            np.c_[pts, inten].astype(np.float32).tofile(d / "velodyne" / f"{f:06d}.bin")
            for cam_id in (2, 3):
                T = np.eye(4)
                T[:3, 3] = np.linalg.solve(K, P[f"P{cam_id}"][:, 3])
                T_cam_lidar = T @ Tr
                p_cam = pts @ T_cam_lidar[:3, :3].T + T_cam_lidar[:3, 3]
                cam = PinholeCamera(width, height, K)
                ok = cam.in_frustum(p_cam)
                uv, z = cam.project(p_cam[ok])
                img = np.zeros((height, width, 3), np.uint8)
                img[: height // 2] = (120, 150, 200)  # sky
                order = np.argsort(-z)  # far first, near overwrites
                col = np.stack([inten[ok] * 255, (pts[ok, 2] + 1.7) * 60, 255 - np.minimum(z, 40) * 5], 1)
                for (u, v), c, r in zip(uv[order].astype(int), col[order].clip(0, 255).astype(int),
                                        np.clip(8 / z[order], 1, 4).astype(int)):
                    cv2.circle(img, (int(u), int(v)), int(r), tuple(int(x) for x in c), -1)
                out = d / f"image_{cam_id}"
                out.mkdir(exist_ok=True)
                cv2.imwrite(str(out / f"{f:06d}.png"), img[:, :, ::-1])
    return root
