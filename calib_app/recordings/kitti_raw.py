"""A KITTI raw drive folder -> a Recording.

The layout of the synced+rectified download::

    DATE/calib_cam_to_cam.txt, DATE/calib_velo_to_cam.txt       (or inside the drive folder)
    DATE/DATE_drive_NNNN_sync/image_02/data/0000000000.png ...  (+ image_02/timestamps.txt)
    DATE/DATE_drive_NNNN_sync/velodyne_points/data/0000000000.bin ...  (+ velodyne_points/timestamps.txt)

Intrinsics and the initial guess come from the calib files (calib_app.io.kitti.read_kitti_raw: rectified camera
``camera``, T = [I | K^-1 P_rect[:, 3]] @ R_rect_00 @ [R | T]). Images and scans are paired by their timestamps.txt
(``YYYY-MM-DD HH:MM:SS.fffffffff``) when both exist, else by file name at 10 Hz. KITTI triggers the cameras when the
scanner faces forward, so the rig's motion between a scan and its image is taken as none (identity; the OXTS poses
are not read).
"""

from __future__ import annotations

import datetime as _dt
from pathlib import Path

import numpy as np

from calib_app.errors import InputError
from calib_app.io.clouds import read_cloud
from calib_app.io.images import read_image
from calib_app.io.kitti import RAW_CAM_TO_CAM, RAW_VELO_TO_CAM, read_kitti_raw
from calib_app.recordings.frames import RecordedFrame, Recording
from calib_app.recordings.pairing import PickConfig, image_quality, pick

FRAME_RATE_HZ = 10.0


def _calib_file(drive: Path, name: str) -> Path:
    for folder in (drive, drive.parent):
        if (folder / name).is_file():
            return folder / name
    raise InputError(drive, f"no {name} in the drive folder or beside it (the date folder)")


def _stamps(folder: Path, n: int) -> np.ndarray | None:
    """Seconds from timestamps.txt (one line per file), or None when it is missing or does not fit."""
    path = folder / "timestamps.txt"
    if not path.is_file():
        return None
    lines = [ln.strip() for ln in path.read_text().splitlines() if ln.strip()]
    if len(lines) != n:
        return None
    out = []
    for ln in lines:
        day, _, frac = ln.partition(".")
        try:
            t = _dt.datetime.strptime(day, "%Y-%m-%d %H:%M:%S").replace(tzinfo=_dt.timezone.utc).timestamp()
        except ValueError:
            raise InputError(path, f"not a KITTI timestamp line: {ln[:40]!r}") from None
        out.append(t + (float("0." + frac) if frac else 0.0))
    return np.array(out)


def _files(folder: Path, suffix: str) -> list[Path]:
    data = folder / "data"
    if not data.is_dir():
        raise InputError(folder, "no data/ folder: not a KITTI raw drive (expected image_02/data and "
                                 "velodyne_points/data)")
    files = sorted(data.glob(f"*{suffix}"))
    if not files:
        raise InputError(data, f"no {suffix} files")
    return files


def read_kitti_raw_drive(drive: str | Path, cfg: PickConfig | None = None, camera: int = 2) -> Recording:
    """Read a KITTI raw drive and pick ``cfg.frames`` frames (image_0{camera} and velodyne_points)."""
    drive, cfg = Path(drive), cfg or PickConfig()
    if not drive.is_dir():
        raise InputError(drive, "no such folder (expected a KITTI raw drive, e.g. 2011_09_26_drive_0001_sync)")
    cam_dir, velo_dir = drive / f"image_0{camera}", drive / "velodyne_points"
    images, scans = _files(cam_dir, ".png"), _files(velo_dir, ".bin")
    cam_to_cam, _ = _calib_file(drive, RAW_CAM_TO_CAM), _calib_file(drive, RAW_VELO_TO_CAM)
    calib = read_kitti_raw(cam_to_cam, camera)
    cam = calib.pinhole(*calib.size)
    image_s, scan_s = _stamps(cam_dir, len(images)), _stamps(velo_dir, len(scans))
    if image_s is None or scan_s is None:
        by_name = {p.stem: k for k, p in enumerate(scans)}
        image_s = np.array([int(p.stem) / FRAME_RATE_HZ if p.stem.isdigit() else k / FRAME_RATE_HZ
                            for k, p in enumerate(images)])
        scan_s = np.array([int(p.stem) / FRAME_RATE_HZ if p.stem.isdigit() else by_name[p.stem] / FRAME_RATE_HZ
                           for p in scans])
        stamped = False
    else:
        stamped = True

    def quality(i: int) -> tuple[float, float]:
        rgb = read_image(images[i])
        if rgb.shape[:2] != (cam.height, cam.width):
            raise InputError(images[i], f"image is {rgb.shape[1]}x{rgb.shape[0]} but {RAW_CAM_TO_CAM} gives "
                                        f"S_rect_0{camera} = {cam.width}x{cam.height}")
        return image_quality(rgb)

    picked, table = pick(str(drive), image_s, scan_s, cfg, quality)
    frames = []
    for k, p in enumerate(picked):
        img = images[p.image]
        frames.append(RecordedFrame(f"{k:03d}", read_cloud(scans[p.scan]), read_image(img),
                                    p.scan_s if stamped else None, p.image_s if stamped else None,
                                    image_bytes=img.read_bytes(), image_ext=".png",
                                    source={"cloud": f"velodyne_points/data/{scans[p.scan].name}",
                                            "image": f"image_0{camera}/data/{img.name}"}))
    notes = ("KITTI raw: the camera is triggered as the scanner faces forward; motion_T_lidar is identity.",)
    if not stamped:
        notes += ("No timestamps.txt: images and scans paired by file name at 10 Hz.",)
    return Recording(str(drive), "kitti_raw", cam, f"image_0{camera}", "velodyne", f"camera_0{camera}",
                     calib.T_cam_lidar, tuple(frames), table, {}, notes)
