"""A KITTI raw drive folder and a nuScenes-style folder rebuilt (in a temporary folder) from the shared rig frames.

The shared rigs keep what the original layouts hold: KITTI's P_rect_02 and the velodyne -> camera 2 extrinsic, and
nuScenes' sample/sample_data tokens, timestamps, ego poses and calibrated sensors (meta.yaml), so the readers can be
tested on the original layouts without the original downloads.
"""

from __future__ import annotations

import argparse
import datetime as _dt
import json
import shutil
from pathlib import Path

import numpy as np
import yaml

from calib_app.geometry.se3 import invert, matrix_to_quat
from calib_app.io.clouds import read_cloud


def _meta(path: Path) -> dict:
    return yaml.safe_load(path.read_text())


def _stamp(t: float) -> str:
    d = _dt.datetime.fromtimestamp(int(t), tz=_dt.timezone.utc)
    return d.strftime("%Y-%m-%d %H:%M:%S") + f".{int(round((t % 1) * 1e9)):09d}"


def make_kitti_raw(out: Path, rig: Path, frames: list[str], t0: float = 1317042145.0,
                   stamps: bool = True) -> Path:
    """DATE/calib_*.txt and DATE/DATE_drive_0001_sync/{image_02,velodyne_points}/data (+ timestamps.txt)."""
    date = out / "2011_09_26"
    drive = date / "2011_09_26_drive_0001_sync"
    (drive / "image_02" / "data").mkdir(parents=True)
    (drive / "velodyne_points" / "data").mkdir(parents=True)
    meta = _meta(rig / frames[0] / "image_02" / "meta.yaml")
    P = np.asarray(meta["P_rect_02"], dtype=np.float64)
    offset = np.eye(4)
    offset[:3, 3] = np.linalg.solve(P[:, :3], P[:, 3])
    Rt = invert(offset) @ np.asarray(meta["static_T_cam_lidar"], dtype=np.float64)  # R_rect_00 = I

    def fmt(a) -> str:
        return " ".join(f"{x:.12e}" for x in np.asarray(a).reshape(-1))

    (date / "calib_cam_to_cam.txt").write_text(
        f"calib_time: 09-Jan-2012 13:57:47\nS_rect_02: 1.242000e+03 3.750000e+02\nR_rect_00: {fmt(np.eye(3))}\n"
        f"P_rect_02: {fmt(P)}\n")
    (date / "calib_velo_to_cam.txt").write_text(
        f"calib_time: 15-Mar-2012 11:37:16\nR: {fmt(Rt[:3, :3])}\nT: {fmt(Rt[:3, 3])}\n")
    img_t, scan_t = [], []
    for k, name in enumerate(frames):
        shutil.copy(rig / name / "image_02" / "image.png", drive / "image_02" / "data" / f"{k:010d}.png")
        shutil.copy(rig / name / "cloud.bin", drive / "velodyne_points" / "data" / f"{k:010d}.bin")
        scan_t.append(t0 + 0.1 * k)
        img_t.append(t0 + 0.1 * k + 0.004)
    if stamps:
        (drive / "image_02" / "timestamps.txt").write_text("".join(_stamp(t) + "\n" for t in img_t))
        (drive / "velodyne_points" / "timestamps.txt").write_text("".join(_stamp(t) + "\n" for t in scan_t))
    return drive


def _pose(T: np.ndarray) -> dict:
    x, y, z, w = matrix_to_quat(np.asarray(T)[:3, :3])
    return {"translation": np.asarray(T)[:3, 3].tolist(), "rotation": [w, x, y, z]}


def make_nuscenes(out: Path, rig: Path, frames: list[str], cameras: tuple[str, ...] = ("CAM_FRONT",),
                  scene: str = "scene-0523") -> Path:
    """samples/{LIDAR_TOP,CAMERA...}/ and v1.0-mini/*.json for the given frames and cameras of the nuScenes rig."""
    root = out / "nuscenes"
    (root / "samples" / "LIDAR_TOP").mkdir(parents=True)
    tables = {n: [] for n in ("scene", "sample", "sample_data", "calibrated_sensor", "sensor", "ego_pose")}
    tables["sensor"] = [{"token": "s_lidar", "channel": "LIDAR_TOP", "modality": "lidar"}]
    metas = {cam: [_meta(rig / f / cam / "meta.yaml") for f in frames] for cam in cameras}
    m0 = metas[cameras[0]]
    tables["calibrated_sensor"] = [{"token": "cs_lidar", "sensor_token": "s_lidar", **_pose(m0[0]["T_ego_lidar"]),
                                    "camera_intrinsic": []}]
    for cam in cameras:
        (root / "samples" / cam).mkdir()
        K = yaml.safe_load((rig / frames[0] / cam / "camera_info.yaml").read_text())["camera_matrix"]["data"]
        tables["sensor"].append({"token": f"s_{cam}", "channel": cam, "modality": "camera"})
        tables["calibrated_sensor"].append({"token": f"cs_{cam}", "sensor_token": f"s_{cam}",
                                            **_pose(metas[cam][0]["T_ego_cam"]),
                                            "camera_intrinsic": np.asarray(K).reshape(3, 3).tolist()})
    tokens = [m["sample_token"] for m in m0]
    for k, name in enumerate(frames):
        m = m0[k]
        ts = m["timestamps"]
        lid_file = f"samples/LIDAR_TOP/{m['lidar_sample_data_token']}.pcd.bin"
        c = read_cloud(rig / name / "cloud.pcd")
        ring = c.ring if c.ring is not None else np.zeros(len(c))
        np.concatenate([c.points, c.intensity[:, None], ring[:, None]], axis=1).astype("<f4").tofile(root / lid_file)
        tables["sample"].append({"token": tokens[k], "scene_token": "scene_tok", "timestamp": ts["scan_us"],
                                 "prev": tokens[k - 1] if k else "",
                                 "next": tokens[k + 1] if k + 1 < len(tokens) else ""})
        records = [("lidar", m["lidar_sample_data_token"], ts["scan_us"], lid_file, "cs_lidar", m["ego_pose_at_scan"])]
        for cam in cameras:
            mc = metas[cam][k]
            cam_file = f"samples/{cam}/{mc['camera_sample_data_token']}.jpg"
            shutil.copy(rig / name / cam / "image.jpg", root / cam_file)
            records.append(("cam", mc["camera_sample_data_token"], mc["timestamps"]["image_us"], cam_file, f"cs_{cam}",
                            mc["ego_pose_at_image"]))
        for kind, tok, t_us, f, cs, pose in records:
            tables["ego_pose"].append({"token": f"ep_{tok}", "timestamp": t_us, **_pose(pose["T_global_ego"])})
            tables["sample_data"].append({"token": tok, "sample_token": tokens[k], "ego_pose_token": f"ep_{tok}",
                                          "calibrated_sensor_token": cs, "timestamp": t_us, "filename": f,
                                          "is_key_frame": True, "fileformat": "pcd" if kind == "lidar" else "jpg"})
    tables["scene"] = [{"token": "scene_tok", "name": scene, "first_sample_token": tokens[0],
                        "last_sample_token": tokens[-1], "nbr_samples": len(tokens)}]
    (root / "v1.0-mini").mkdir()
    for n, rows in tables.items():
        (root / "v1.0-mini" / f"{n}.json").write_text(json.dumps(rows))
    return root


def main(argv: list[str] | None = None) -> int:
    """python tests/recordings/dataset_builder.py {kitti-raw,nuscenes} RIG OUT: rebuild the original layout."""
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("kind", choices=("kitti-raw", "nuscenes"))
    p.add_argument("rig", type=Path, help="a shared rig folder (kitti_raw_2011_09_26 or nuscenes_scene-0523)")
    p.add_argument("out", type=Path, help="a new folder")
    a = p.parse_args(argv)
    frames = yaml.safe_load((a.rig / "rig.yaml").read_text())["frames"]
    a.out.mkdir(parents=True)
    if a.kind == "kitti-raw":
        made = make_kitti_raw(a.out, a.rig, frames)
    else:
        cameras = tuple(c["name"] for c in yaml.safe_load((a.rig / "rig.yaml").read_text())["cameras"])
        made = make_nuscenes(a.out, a.rig, frames, cameras)
    print(f"wrote {made}: {len(frames)} frames")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
