"""A nuScenes-style folder -> a Recording of one scene's keyframes (one camera, LIDAR_TOP).

The layout of the nuScenes download (v1.0-mini, -trainval, ...)::

    DIR/samples/LIDAR_TOP/*.pcd.bin     float32 (N, 5): x y z intensity ring
    DIR/samples/CAM_FRONT/*.jpg         undistorted images
    DIR/v1.0-*/scene.json, sample.json, sample_data.json, calibrated_sensor.json, sensor.json, ego_pose.json

The scene's samples are followed from ``first_sample_token`` through ``next``; each sample's key-frame sample_data of
the LiDAR and of ``camera`` become a scan and an image (paired by their timestamps like any recording).
Intrinsics: ``camera_intrinsic``, no distortion. The initial guess: ``T_cam_lidar = T_ego_cam^-1 @ T_ego_lidar``
(calibrated_sensor; quaternions w x y z). The rig's motion between the scan and the image comes from the two
ego poses: ``motion_T_lidar = (T_global_ego(t_image) T_ego_lidar)^-1 @ T_global_ego(t_scan) T_ego_lidar``, the
nuScenes devkit's ``map_pointcloud_to_image``. The JSON tables are read whole, as the devkit does.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np

from calib_app.errors import InputError
from calib_app.geometry.camera import PinholeCamera
from calib_app.geometry.se3 import invert, make_T, quat_to_matrix
from calib_app.io.clouds import Cloud
from calib_app.io.images import read_image
from calib_app.recordings.frames import RecordedFrame, Recording
from calib_app.recordings.pairing import PickConfig, image_quality, pick

TABLES = ("scene", "sample", "sample_data", "calibrated_sensor", "sensor", "ego_pose")
LIDAR = "LIDAR_TOP"


def _tables_dir(root: Path) -> Path:
    found = sorted(p for p in root.glob("v1.0-*") if p.is_dir())
    if not found:
        raise InputError(root, "no v1.0-* folder with the JSON tables: not a nuScenes folder")
    return found[0]


def _load(folder: Path, name: str) -> list[dict]:
    path = folder / f"{name}.json"
    if not path.is_file():
        raise InputError(folder, f"no {name}.json table")
    try:
        data = json.loads(path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise InputError(path, f"malformed JSON ({' '.join(str(e).split())[:120]})") from None
    if not isinstance(data, list):
        raise InputError(path, "expected a JSON list of records")
    return data


def _pose(rec: dict) -> np.ndarray:
    w, x, y, z = rec["rotation"]
    return make_T(quat_to_matrix(np.array([x, y, z, w], dtype=np.float64)), np.asarray(rec["translation"], float))


def read_lidar_bin(path: Path) -> Cloud:
    """A nuScenes .pcd.bin (float32 x y z intensity ring per point) as a Cloud."""
    if not path.is_file():
        raise InputError(path, "no such file")
    size = path.stat().st_size
    if size == 0 or size % 20:
        raise InputError(path, f"size {size} bytes is not a multiple of 20 (float32 x y z intensity ring)")
    a = np.fromfile(path, dtype="<f4").reshape(-1, 5)
    keep = np.isfinite(a[:, :3]).all(axis=1) & (a[:, :3] != 0).any(axis=1)
    a = a[keep]
    return Cloud(a[:, :3], a[:, 3], str(path), int((~keep).sum()), a[:, 4].astype(np.int64))


class _Scene:
    """The tables, indexed, for one scene and camera."""

    def __init__(self, root: Path, scene: str, camera: str):
        folder = _tables_dir(root)
        t = {n: _load(folder, n) for n in TABLES}
        by_token = {n: {r["token"]: r for r in t[n]} for n in TABLES if n != "scene"}
        scenes = {r["name"]: r for r in t["scene"]}
        if scene not in scenes:
            raise InputError(folder / "scene.json", f"no scene {scene!r}; it has: {', '.join(sorted(scenes))}")
        channel = {c["token"]: by_token["sensor"][c["sensor_token"]]["channel"] for c in t["calibrated_sensor"]}
        self.by_token, self.root = by_token, root
        per_sample: dict[str, dict[str, dict]] = {}
        for sd in t["sample_data"]:
            if sd.get("is_key_frame", True):
                per_sample.setdefault(sd["sample_token"], {})[channel[sd["calibrated_sensor_token"]]] = sd
        self.rows: list[tuple[dict, dict]] = []  # (lidar sample_data, camera sample_data) per keyframe
        token = scenes[scene]["first_sample_token"]
        while token:
            sds = per_sample.get(token, {})
            if LIDAR in sds and camera in sds:
                self.rows.append((sds[LIDAR], sds[camera]))
            token = by_token["sample"][token]["next"]
        if not self.rows:
            chans = sorted({c for s in per_sample.values() for c in s})
            raise InputError(folder, f"scene {scene!r} has no keyframe with {LIDAR} and {camera} (channels: "
                                     f"{', '.join(chans) or 'none'})")

    def calibrated(self, sd: dict) -> dict:
        return self.by_token["calibrated_sensor"][sd["calibrated_sensor_token"]]

    def ego(self, sd: dict) -> np.ndarray:
        return _pose(self.by_token["ego_pose"][sd["ego_pose_token"]])

    def file(self, sd: dict) -> Path:
        return self.root / sd["filename"]


def _camera(scene: _Scene, sd: dict, image: np.ndarray) -> PinholeCamera:
    K = scene.calibrated(sd).get("camera_intrinsic")
    if not K:
        raise InputError(scene.file(sd), "calibrated_sensor has no camera_intrinsic")
    return PinholeCamera(int(image.shape[1]), int(image.shape[0]), np.asarray(K, dtype=np.float64), "none")


def read_nuscenes(root: str | Path, scene: str, camera: str = "CAM_FRONT", cfg: PickConfig | None = None) -> Recording:
    """Read one scene of a nuScenes-style folder and pick ``cfg.frames`` keyframes (module docstring)."""
    root, cfg = Path(root), cfg or PickConfig()
    if not root.is_dir():
        raise InputError(root, "no such folder (expected a nuScenes folder with samples/ and v1.0-*/)")
    sc = _Scene(root, scene, camera)
    scan_s = np.array([lid["timestamp"] * 1e-6 for lid, _ in sc.rows])
    image_s = np.array([cam["timestamp"] * 1e-6 for _, cam in sc.rows])
    picked, table = pick(str(root), image_s, scan_s, cfg, lambda i: image_quality(read_image(sc.file(sc.rows[i][1]))))
    lid0, cam0 = sc.rows[picked[0].image]
    T_ego_lidar, T_ego_cam = _pose(sc.calibrated(lid0)), _pose(sc.calibrated(cam0))
    frames, camera_model = [], None
    for k, p in enumerate(picked):
        lid, cam = sc.rows[p.scan][0], sc.rows[p.image][1]
        image = read_image(sc.file(cam))
        camera_model = camera_model or _camera(sc, cam, image)
        motion = invert(sc.ego(cam) @ T_ego_lidar) @ sc.ego(lid) @ T_ego_lidar
        frames.append(RecordedFrame(f"{k:03d}", read_lidar_bin(sc.file(lid)), image, p.scan_s, p.image_s, motion,
                                    image_bytes=sc.file(cam).read_bytes(), image_ext=sc.file(cam).suffix.lower(),
                                    source=_source(lid, cam)))
    return Recording(str(root), "nuscenes", camera_model, camera, LIDAR, camera, invert(T_ego_cam) @ T_ego_lidar,
                     tuple(frames), table, {"scene": scene}, ("Motion from the nuScenes ego poses of both records.",))


def _source(lid: dict[str, Any], cam: dict[str, Any]) -> dict:
    return {"cloud": lid["filename"], "image": cam["filename"], "lidar_sample_data_token": lid["token"],
            "camera_sample_data_token": cam["token"]}
