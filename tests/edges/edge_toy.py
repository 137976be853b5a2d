"""A small ray-cast toy rig for the edge-scorer tests: boxes, a wall and a striped road seen by a 64-beam LiDAR
(ring by ring, azimuth falling, like a Velodyne) and by a pinhole camera, with the exact T_cam_lidar.

LiDAR frame: x forward, y left, z up, sensor at the origin, road at z = -1.73. The camera sits 0.27 m ahead and
0.08 m below the LiDAR, looking forward (KITTI-like), 620 x 188 px with f = 360 px (KITTI at half size).
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import yaml

from calib_app.geometry.camera import PinholeCamera
from calib_app.geometry.se3 import invert, make_T
from calib_app.io.clouds import Cloud, write_cloud
from calib_app.io.images import write_image
from calib_app.retrieval.frames import Frame

GROUND_Z = -1.73
# boxes: (x0, y0, z0, x1, y1, z1), RGB colour, LiDAR reflectance
BOXES = [
    ((30.0, -40.0, GROUND_Z, 31.0, 40.0, 6.0), (120, 125, 135), 0.30),   # wall
    ((8.0, 2.2, GROUND_Z, 12.0, 4.0, -0.2), (180, 40, 40), 0.50),        # car
    ((12.0, -4.3, GROUND_Z, 12.3, -4.0, 3.5), (230, 230, 90), 0.60),     # pole
    ((15.0, 0.5, GROUND_Z, 17.0, 2.5, 0.3), (40, 160, 60), 0.40),        # crate
    ((6.0, -3.5, GROUND_Z, 7.0, -2.5, -0.5), (50, 60, 200), 0.20),       # bin
    ((20.0, -8.0, GROUND_Z, 22.0, -5.0, 2.5), (200, 120, 40), 0.35),     # kiosk
    ((10.0, -7.0, GROUND_Z, 10.4, -6.6, 1.5), (240, 240, 240), 0.70),    # post
]
# behind the rig (only in a full-circle scan): unlike the scene ahead, so a camera turned round sees other outlines
BOXES_BEHIND = [
    ((-26.0, -30.0, GROUND_Z, -25.0, 30.0, 4.0), (110, 110, 110), 0.30),  # wall
    ((-9.0, -5.0, GROUND_Z, -7.0, -1.5, 1.0), (90, 60, 160), 0.45),       # van
    ((-14.0, 3.0, GROUND_Z, -13.6, 3.4, 3.0), (230, 230, 90), 0.60),      # pole
]
STRIPES = ((1.6, 1.75), (-1.75, -1.6))  # lane paint on the road: |y| bands, x > 3 m
SKY = (200, 220, 250)
ASPHALT, PAINT = (70, 70, 75), (235, 235, 235)


def toy_camera() -> PinholeCamera:
    return PinholeCamera(620, 188, np.array([[360.0, 0.0, 309.5], [0.0, 360.0, 93.5], [0.0, 0.0, 1.0]]))


def toy_T_cam_lidar() -> np.ndarray:
    R = np.array([[0.0, -1.0, 0.0], [0.0, 0.0, -1.0], [1.0, 0.0, 0.0]])  # LiDAR (x fwd, z up) -> camera (z fwd)
    c = np.array([0.27, 0.0, -0.08])  # camera centre in the LiDAR frame
    return make_T(R, -R @ c)


def cast(origin: np.ndarray, dirs: np.ndarray, boxes: list = BOXES) -> tuple[np.ndarray, np.ndarray]:
    """Ray cast (R, 3) unit directions from origin (3,): distance t (R,) (inf: no hit) and material id (R,):
    box index, len(boxes) = asphalt, len(boxes) + 1 = paint, -1 = sky."""
    lo = np.array([b[0][:3] for b in boxes])  # (B, 3)
    hi = np.array([b[0][3:] for b in boxes])
    with np.errstate(divide="ignore", invalid="ignore"):
        inv = 1.0 / np.where(np.abs(dirs) < 1e-12, 1e-12, dirs)  # (R, 3)
        t1 = (lo[None] - origin) * inv[:, None]  # (R, B, 3)
        t2 = (hi[None] - origin) * inv[:, None]
    tmin = np.minimum(t1, t2).max(axis=2)  # (R, B)
    tmax = np.maximum(t1, t2).min(axis=2)
    hit = (tmax >= np.maximum(tmin, 0.0)) & (tmin > 0)
    t_box = np.where(hit, tmin, np.inf)
    best = np.argmin(t_box, axis=1)
    t = t_box[np.arange(len(dirs)), best]
    mat = np.where(np.isfinite(t), best, -1)
    with np.errstate(divide="ignore", invalid="ignore"):
        t_g = np.where(dirs[:, 2] < -1e-9, (GROUND_Z - origin[2]) / dirs[:, 2], np.inf)
    g = t_g < t
    t = np.where(g, t_g, t)
    p = origin + t_g[:, None] * dirs
    paint = np.zeros(len(dirs), dtype=bool)
    for a, b in STRIPES:
        paint |= (p[:, 1] > a) & (p[:, 1] < b) & (p[:, 0] > 3.0)
    mat = np.where(g, np.where(paint, len(boxes) + 1, len(boxes)), mat)
    return t, mat


def toy_scan(az_step_deg: float = 0.2, full_circle: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """points (N, 3) float32 and intensity (N,) float32, ring by ring (top ring first), azimuth falling; the 120 deg
    ahead, or with ``full_circle`` the whole circle and the boxes behind."""
    boxes = BOXES + BOXES_BEHIND if full_circle else BOXES
    el = np.radians(np.linspace(2.0, -24.8, 64))[:, None]  # (64, 1)
    az = np.radians(np.arange(180.0, -180.0, -az_step_deg) if full_circle
                    else np.arange(60.0, -60.0, -az_step_deg))[None]  # (1, C)
    dirs = np.stack([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el) * np.ones_like(az)], axis=-1)
    dirs = dirs.reshape(-1, 3)  # (64 * C, 3)
    t, mat = cast(np.zeros(3), dirs, boxes)
    ok = np.isfinite(t) & (t < 80.0)
    refl = np.array([b[2] for b in boxes] + [0.12, 0.85])
    return (t[ok, None] * dirs[ok]).astype(np.float32), refl[mat[ok]].astype(np.float32)


def toy_image(camera: PinholeCamera, T_cam_lidar: np.ndarray) -> np.ndarray:
    """(H, W, 3) uint8 RGB render of the toy scene from the camera, lightly blurred like real optics."""
    H, W = camera.height, camera.width
    u, v = np.meshgrid(np.arange(W), np.arange(H))
    rays_cam = np.stack([(u - camera.cx) / camera.fx, (v - camera.cy) / camera.fy, np.ones_like(u, float)], -1)
    rays_cam = rays_cam.reshape(-1, 3)
    R, t = T_cam_lidar[:3, :3], T_cam_lidar[:3, 3]
    dirs = rays_cam @ R  # camera -> LiDAR directions (R^T d)
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    origin = -R.T @ t
    _, mat = cast(origin, dirs)
    colours = np.array([b[1] for b in BOXES] + [ASPHALT, PAINT, SKY], dtype=np.float32)
    img = colours[np.where(mat < 0, len(colours) - 1, mat)].reshape(H, W, 3)  # (H, W, 3)
    img = cv2.GaussianBlur(img, (0, 0), 0.7)
    return np.clip(np.rint(img), 0, 255).astype(np.uint8)


def toy_frame(full_circle: bool = False) -> tuple[Frame, np.ndarray]:
    """(Frame, T_cam_lidar truth); ``full_circle``: the scan also covers the scene behind (``toy_scan``)."""
    cam = toy_camera()
    T = toy_T_cam_lidar()
    points, intensity = toy_scan(full_circle=full_circle)
    return Frame(points=points, image=toy_image(cam, T), camera=cam, intensity=intensity), T


def write_toy_rig(root: Path, motions) -> Path:
    """The toy scene as a rig folder "toyrig" (camera "cam") of len(motions) frames: frame k's scan is stored at scan
    time, i.e. the toy points moved by inv(motion_k); its meta.yaml gives the motion and T_cam_lidar.txt = static @
    motion."""
    frame, T = toy_frame()
    names = [f"{k:03d}" for k in range(len(motions))]
    for name, M in zip(names, motions):
        p_scan = frame.points.astype(np.float64) @ invert(M)[:3, :3].T + invert(M)[:3, 3]
        write_cloud(root / name / "cloud.bin", Cloud(p_scan, frame.intensity))
        d = root / name / "cam"
        write_image(d / "image.png", frame.image)
        (d / "camera_info.yaml").write_text(yaml.safe_dump({
            "image_width": frame.camera.width, "image_height": frame.camera.height,
            "camera_matrix": {"rows": 3, "cols": 3, "data": frame.camera.K.ravel().tolist()},
            "distortion_model": "plumb_bob", "distortion_coefficients": {"rows": 1, "cols": 5, "data": [0.0] * 5}}))
        (d / "T_cam_lidar.txt").write_text("\n".join(" ".join(repr(float(x)) for x in row) for row in T @ M) + "\n")
        (d / "meta.yaml").write_text(yaml.safe_dump({"static_T_cam_lidar": T.tolist(), "motion_T_lidar": M.tolist()}))
    (root / "rig.yaml").write_text(yaml.safe_dump({"rig": "toyrig", "frames": names, "consecutive": True}))
    return root
