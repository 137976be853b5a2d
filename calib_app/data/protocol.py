"""The evaluation and training protocols as torch Datasets over a KITTI-Odometry-layout folder or rig folders.

Data: a KITTI Odometry-layout folder (``data.kitti``: sequences split by ``train_sequences`` / ``test_sequences``)
or the real rig layout (``data.rigs``: a rig folder or a folder of them, split by time with ``rig_train_frames``).

``paper`` — the seed's protocol (as in the CorrI2P / CFI2P code):
    cloud: LiDAR -> camera frame (true extrinsic), 0.1 m voxel grid (open3d), ``num_points`` sampled at random
           (repeated when fewer);
    image: resize ×``resize`` (or, with ``focal_px`` > 0, by the factor that makes fx equal to it, so that cameras
           of any focal length look alike to the network; at least the factor that covers the crop:
           ``network_scale``) then crop to ``crop`` (random in training, centre in test), K adjusted with
           PinholeCamera.resized / cropped;
    problem: a random rotation about the camera's vertical axis y over the full circle and a translation with
           tx, tz uniform in ±``max_translation_m``, ty = 0, applied to the cloud in camera coordinates:
           p_cloud = T_rand @ p_cam. Ground truth T_cam_cloud = inv(T_rand); the search starts at the identity.
``calib`` — a 6-DoF perturbation of the true extrinsic: T_cam_lidar_init = T_delta @ T_cam_lidar with roll, pitch,
    yaw uniform in ±``calib_rotation_deg`` and x, y, z in ±``calib_translation_m``. The cloud is given in the
    initial guess's camera frame, p_cloud = T_cam_lidar_init @ p_lidar, so ground truth T_cam_cloud = inv(T_delta)
    and the search again starts at the identity (``T_cloud_lidar`` maps back to LiDAR coordinates).

Labels (both): ``y3d`` the points inside the image frustum under the truth, ``y2d`` the feature-resolution pixels
hit by at least one of them, ``uv_feat`` the true projections at feature resolution (-1 outside).
Training transforms are drawn from torch's RNG (so DataLoader workers differ and torch.manual_seed reproduces a run);
test transforms are a pure function of (seed, index).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import torch

from calib_app.config import Config
from calib_app.data.kitti import KittiOdometryIndex
from calib_app.data.rigs import RigPairIndex, is_rig_data, train_positions
from calib_app.errors import InputError
from calib_app.geometry.camera import PinholeCamera
from calib_app.geometry.se3 import T_from_xyz_rpy, invert, make_T, rot_y

PROTOCOLS = ("paper", "calib")


@dataclass(frozen=True)
class ProtocolConfig(Config):
    """Data protocol. ``crop`` is (height, width); ``feature_stride`` is the backbone's (F2d at 1/4 or 1/2: it must
    match ModelConfig.feature_stride; the labels and K_feat are made at it)."""

    protocol: str = "paper"
    num_points: int = 40960
    voxel_size: float = 0.1
    resize: float = 0.5
    crop: tuple[int, int] = (160, 512)
    feature_stride: int = 4
    max_rotation_deg: float = 180.0
    max_translation_m: float = 10.0
    calib_rotation_deg: float = 10.0
    calib_translation_m: float = 0.5
    min_depth_m: float = 0.1
    train_sequences: tuple[int, ...] = (0, 1, 2, 3, 4, 5, 6, 7, 8)
    test_sequences: tuple[int, ...] = (9, 10)
    cameras: tuple[int, ...] = (2, 3)
    seed: int = 0
    # 0 = scale images by ``resize``; > 0 = scale each image so that its fx becomes focal_px (network_scale)
    focal_px: float = 0.0
    # rig folders: the training frames, "RIG:FIRST-LAST" (positions in rig.yaml's time order); the rest is test
    rig_train_frames: tuple[str, ...] = ("kitti_raw_2011_09_26:0-19", "nuscenes_scene-0523:0-29")

    def __post_init__(self) -> None:
        if self.protocol not in PROTOCOLS:
            raise ValueError(f"protocol must be one of {PROTOCOLS}, got {self.protocol!r}")
        h, w = self.crop
        if h % 16 or w % 16:
            raise ValueError(f"crop {self.crop} must be a multiple of 16 (the backbone's coarsest stride)")
        if self.feature_stride not in (2, 4):
            raise ValueError(f"feature_stride must be 2 or 4, got {self.feature_stride}")
        if self.num_points <= 0 or self.voxel_size < 0 or self.resize <= 0:
            raise ValueError("num_points and resize must be > 0 and voxel_size >= 0")
        if self.focal_px < 0:
            raise ValueError(f"focal_px must be >= 0 (0 = use resize), got {self.focal_px}")
        train_positions(self.rig_train_frames)  # ValueError on a malformed "RIG:FIRST-LAST"


PROTOCOL_SIZES = {
    "paper": dict(num_points=40960, resize=0.5, crop=(160, 512)),
    "small": dict(num_points=8192, resize=0.25, crop=(80, 256)),
}


def protocol_config(protocol: str = "paper", size: str = "paper", **changes) -> ProtocolConfig:
    """ProtocolConfig for protocol ``paper``/``calib`` at size ``paper`` (40960 points, 160x512) or ``small``
    (8192 points, 80x256), with any further field changes."""
    if size not in PROTOCOL_SIZES:
        raise ValueError(f"size must be one of {sorted(PROTOCOL_SIZES)}, got {size!r}")
    return ProtocolConfig(protocol=protocol, **{**PROTOCOL_SIZES[size], **changes})


# ------------------------------------------------------------------------------------------------- pure functions
def network_scale(cam: PinholeCamera, cfg: ProtocolConfig) -> float:
    """The factor an image of ``cam`` is resized by before the crop: ``cfg.resize``, or ``cfg.focal_px / fx`` when
    focal_px > 0; never less than the smallest factor whose image still covers ``cfg.crop``."""
    ch, cw = cfg.crop
    scale = cfg.focal_px / float(cam.K[0, 0]) if cfg.focal_px > 0 else float(cfg.resize)
    return max(scale, cw / cam.width, ch / cam.height)


def voxel_downsample(points: np.ndarray, intensity: np.ndarray | None, voxel: float) -> tuple[np.ndarray, np.ndarray]:
    """open3d voxel grid (mean per voxel) -> points (M, 3) float32, intensity (M,) float32 (zeros if None)."""
    import open3d as o3d

    inten = np.zeros(len(points), np.float32) if intensity is None else intensity.astype(np.float32)
    if voxel <= 0:
        return points.astype(np.float32), inten
    pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(points.astype(np.float64)))
    pc.colors = o3d.utility.Vector3dVector(np.repeat(inten[:, None].astype(np.float64), 3, axis=1))
    down = pc.voxel_down_sample(voxel)
    return np.asarray(down.points, np.float32), np.asarray(down.colors, np.float32)[:, 0]


def sample_fixed(n: int, m: int, rng: np.random.Generator) -> np.ndarray:
    """m indices into range(n): a random subset, or all of them plus random repeats when n < m."""
    if n == 0:
        raise ValueError("cannot sample from an empty cloud")
    if n >= m:
        return rng.choice(n, m, replace=False)
    return np.concatenate([rng.permutation(n), rng.choice(n, m - n, replace=True)])


def paper_transform(rng: np.random.Generator, max_rotation_deg: float = 180.0,
                    max_translation_m: float = 10.0) -> np.ndarray:
    """T_rand (4, 4): rotation about camera y by U(±max_rotation), translation (U(±t), 0, U(±t))."""
    a = np.radians(rng.uniform(-max_rotation_deg, max_rotation_deg))
    t = np.array([rng.uniform(-max_translation_m, max_translation_m), 0.0,
                  rng.uniform(-max_translation_m, max_translation_m)])
    return make_T(rot_y(a), t)


def calib_perturbation(rng: np.random.Generator, rotation_deg: float = 10.0, translation_m: float = 0.5) -> np.ndarray:
    """T_delta (4, 4): roll, pitch, yaw each U(±rotation_deg), x, y, z each U(±translation_m), in the camera frame."""
    rpy = np.radians(rng.uniform(-rotation_deg, rotation_deg, 3))
    xyz = rng.uniform(-translation_m, translation_m, 3)
    return T_from_xyz_rpy(xyz, rpy)


def resize_crop(image: np.ndarray, cam: PinholeCamera, scale: float, crop_hw: tuple[int, int],
                offset: tuple[int, int] | None) -> tuple[np.ndarray, PinholeCamera]:
    """Resize by ``scale`` (cv2, INTER_AREA when shrinking) then crop (h, w) at offset (x0, y0), or centred if None.

    Returns the (h, w, 3) image and the PinholeCamera that projects onto it."""
    H, W = image.shape[:2]
    w_new, h_new = int(round(W * scale)), int(round(H * scale))
    img = cv2.resize(image, (w_new, h_new), interpolation=cv2.INTER_AREA if scale < 1 else cv2.INTER_LINEAR)
    cam = cam.resized(w_new, h_new)
    ch, cw = crop_hw
    if h_new < ch or w_new < cw:
        raise ValueError(f"image {W}x{H} resized by {scale} is {w_new}x{h_new}, smaller than the crop {cw}x{ch}")
    x0, y0 = offset if offset is not None else ((w_new - cw) // 2, (h_new - ch) // 2)
    if not (0 <= x0 <= w_new - cw and 0 <= y0 <= h_new - ch):
        raise ValueError(f"crop offset {(x0, y0)} leaves the {w_new}x{h_new} image for a {cw}x{ch} crop")
    return np.ascontiguousarray(img[y0:y0 + ch, x0:x0 + cw]), cam.cropped(x0, y0, cw, ch)


def labels(points_cam: np.ndarray, cam: PinholeCamera, stride: int, min_depth: float) -> dict[str, np.ndarray]:
    """Camera-frame points (N, 3) -> y3d (N,), y2d (H/stride, W/stride), uv_feat (N, 2) (-1 outside)."""
    y3d = cam.in_frustum(points_cam, min_depth=min_depth)
    fcam = cam.scaled(1.0 / stride)
    hf, wf = cam.height // stride, cam.width // stride
    uv, _ = fcam.project(points_cam[y3d])
    u = np.clip(np.floor(uv[:, 0] + 0.5).astype(np.int64), 0, wf - 1)  # pixel rounding of the cost volume
    v = np.clip(np.floor(uv[:, 1] + 0.5).astype(np.int64), 0, hf - 1)
    y2d = np.zeros((hf, wf), np.float32)
    y2d[v, u] = 1.0
    uv_feat = np.full((len(points_cam), 2), -1.0, np.float32)
    uv_feat[y3d] = uv
    return {"y3d": y3d.astype(np.float32), "y2d": y2d, "uv_feat": uv_feat}


# ---------------------------------------------------------------------------------------------------------- dataset
class PairDataset(torch.utils.data.Dataset):
    """(image, cloud) registration pairs under one protocol. ``split``: train, test or all.

    Each item is a dict:
        image (3, h, w) float32 in [0, 1]; points (N, 3) float32 in the cloud frame; intensity (N,) float32;
        T_cam_cloud (4, 4) float64 ground truth; T_cam_cloud_init (4, 4) the search centre (identity);
        T_cloud_lidar (4, 4) float64 (cloud frame from LiDAR frame); T_cam_lidar (4, 4) the true extrinsic;
        K (3, 3) float64 at image resolution; K_feat (3, 3) at feature resolution (PinholeCamera.scaled(1/4));
        y3d (N,), y2d (h/4, w/4), uv_feat (N, 2) float32 labels; index, sequence, frame, camera.
    """

    def __init__(self, root: str | Path, cfg: ProtocolConfig = ProtocolConfig(), split: str = "train",
                 limit: int | None = None, cache: bool = False):
        if split not in ("train", "test", "all"):
            raise ValueError(f"split must be train, test or all, got {split!r}")
        self.index: KittiOdometryIndex | RigPairIndex
        if is_rig_data(root):
            self.index = RigPairIndex(root, split, cfg.rig_train_frames)
            if len(self.index) == 0:
                raise InputError(root, f"no images with a T_cam_lidar.txt reference in split {split!r} (training "
                                       f"frames: {', '.join(cfg.rig_train_frames) or 'none'})")
        else:
            seqs = {"train": cfg.train_sequences, "test": cfg.test_sequences, "all": None}[split]
            self.index = KittiOdometryIndex(root, seqs, cfg.cameras)
            if len(self.index) == 0:
                what = "any sequence" if seqs is None else f"sequences {list(seqs)}"
                raise InputError(root, f"no (velodyne, image_2/3, calib.txt) frames found in {what} for split "
                                       f"{split!r}")
        self.cfg, self.split = cfg, split
        self.train = split == "train"
        self.n = len(self.index) if limit is None else min(limit, len(self.index))
        # cache=True keeps each pair's deterministic part (voxelised cloud, resized image) in memory; the random
        # part (sampling, crop, transform) is drawn anew on every access, so items are distributed as without it
        self.cache: dict[int, tuple] | None = {} if cache else None

    def __len__(self) -> int:
        return self.n

    def rng(self, i: int) -> np.random.Generator:
        if self.train:
            return np.random.default_rng(int(torch.randint(0, 2 ** 62, (1,)).item()))
        return np.random.default_rng([self.cfg.seed, i])

    def _load_resized(self, i: int) -> tuple:
        """The deterministic part of pair i: (resized image, its camera, voxelised LiDAR points, intensity,
        T_cam_lidar)."""
        cfg = self.cfg
        pair = self.index.pairs[i]
        pts_lidar, inten, image, K, T_cam_lidar = self.index.load(i)
        H, W = image.shape[:2]
        cam = PinholeCamera(W, H, K)
        scale = network_scale(cam, cfg) if cfg.focal_px > 0 else cfg.resize
        w_new, h_new = int(round(W * scale)), int(round(H * scale))
        ch, cw = cfg.crop
        if h_new < ch or w_new < cw:
            raise InputError(pair.image_path, f"image {W}x{H} resized by {scale:.4g} is {w_new}x{h_new}, "
                                              f"smaller than the {cw}x{ch} crop")
        img = cv2.resize(image, (w_new, h_new), interpolation=cv2.INTER_AREA if scale < 1 else cv2.INTER_LINEAR)
        cam = cam.resized(w_new, h_new)
        # the voxel grid lives in the LiDAR frame: it is a property of the scan, not of the random transform
        pts, inten = voxel_downsample(pts_lidar, inten, cfg.voxel_size)
        if len(pts) == 0:
            raise InputError(pair.cloud_path, "the cloud is empty")
        return img, cam, pts, inten, T_cam_lidar

    def __getitem__(self, i: int) -> dict:
        cfg = self.cfg
        rng = self.rng(i)
        pair = self.index.pairs[i]
        if self.cache is not None and i in self.cache:
            image, cam, pts, inten, T_cam_lidar = self.cache[i]
        else:
            image, cam, pts, inten, T_cam_lidar = self._load_resized(i)
            if self.cache is not None:
                self.cache[i] = (image, cam, pts, inten, T_cam_lidar)
        h_new, w_new = image.shape[:2]
        ch, cw = cfg.crop
        offset = (int(rng.integers(0, w_new - cw + 1)), int(rng.integers(0, h_new - ch + 1))) if self.train else None
        img, cam = resize_crop(image, cam, 1.0, cfg.crop, offset)
        keep = sample_fixed(len(pts), cfg.num_points, rng)
        pts, inten = pts[keep], inten[keep]
        if cfg.protocol == "paper":
            T_rand = paper_transform(rng, cfg.max_rotation_deg, cfg.max_translation_m)
            T_cloud_lidar = T_rand @ T_cam_lidar
        else:
            T_delta = calib_perturbation(rng, cfg.calib_rotation_deg, cfg.calib_translation_m)
            T_cloud_lidar = T_delta @ T_cam_lidar  # the initial guess T_cam_lidar_init
        T_cam_cloud = T_cam_lidar @ invert(T_cloud_lidar)
        p_cloud = (pts.astype(np.float64) @ T_cloud_lidar[:3, :3].T + T_cloud_lidar[:3, 3]).astype(np.float32)
        p_cam = pts.astype(np.float64) @ T_cam_lidar[:3, :3].T + T_cam_lidar[:3, 3]
        lab = labels(p_cam, cam, cfg.feature_stride, cfg.min_depth_m)
        K_feat = cam.scaled(1.0 / cfg.feature_stride).K
        return {
            "image": torch.from_numpy(img).permute(2, 0, 1).float().div_(255.0),  # (3, h, w)
            "points": torch.from_numpy(p_cloud), "intensity": torch.from_numpy(inten),
            "T_cam_cloud": torch.from_numpy(T_cam_cloud), "T_cam_cloud_init": torch.eye(4, dtype=torch.float64),
            "T_cloud_lidar": torch.from_numpy(T_cloud_lidar), "T_cam_lidar": torch.from_numpy(T_cam_lidar),
            "K": torch.from_numpy(cam.K), "K_feat": torch.from_numpy(K_feat),
            "y3d": torch.from_numpy(lab["y3d"]), "y2d": torch.from_numpy(lab["y2d"]),
            "uv_feat": torch.from_numpy(lab["uv_feat"]),
            "index": i, "sequence": pair.sequence, "frame": pair.frame, "camera": pair.camera,
        }


def make_dataset(root: str | Path, protocol: str = "paper", size: str = "paper", split: str = "test",
                 limit: int | None = None, **changes) -> PairDataset:
    """Shorthand: PairDataset(root, protocol_config(protocol, size, **changes), split, limit)."""
    return PairDataset(root, protocol_config(protocol, size, **changes), split, limit)
