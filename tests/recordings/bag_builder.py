"""Small ROS 1 / ROS 2 bags written with rosbags' writers from the shared real rig frames (read in place).

``RigSample`` holds a few frames of a rig folder (downsampled clouds); ``write_bag`` serialises them with the
typestore of the bag's ROS version: PointCloud2 (x y z intensity, optionally ring and per-point time), Image (rgb8,
bgr8, mono8, an unknown encoding) or CompressedImage (the rig's JPEG/PNG bytes), CameraInfo, /tf_static (base_link ->
LiDAR and camera frames, so that T_cam_lidar is the rig's static extrinsic) and, for a moving rig, /tf odometry.
"""

from __future__ import annotations

import argparse
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np
import yaml
from rosbags.rosbag1 import Writer as Writer1
from rosbags.rosbag2 import StoragePlugin
from rosbags.rosbag2 import Writer as Writer2
from rosbags.typesys import Stores, get_types_from_msg, get_typestore

from calib_app.geometry.se3 import invert, matrix_to_quat
from calib_app.io.clouds import read_cloud
from calib_app.io.images import read_image

KITTI_RIG = "kitti_raw_2011_09_26"
NUSCENES_RIG = "nuscenes_scene-0523"
KITTI_FRAMES = ["0000000000", "0000000001", "0000000002"]
NUSCENES_FRAMES = ["000", "001", "002"]


@dataclass
class SampleFrame:
    points: np.ndarray  # (N, 4) float32 x y z intensity
    image_path: Path
    scan_s: float
    image_s: float
    T_cam_lidar: np.ndarray  # the frame's reference
    motion_T_lidar: np.ndarray
    T_world_base_scan: np.ndarray | None = None  # odometry at scan / image time (moving rig)
    T_world_base_image: np.ndarray | None = None
    ring: np.ndarray | None = None  # (N,) the source's ring field, when it has one


@dataclass
class RigSample:
    camera_info: dict
    static_T_cam_lidar: np.ndarray
    T_base_lidar: np.ndarray
    frames: list[SampleFrame]
    lidar_frame: str = "velodyne"
    camera_frame: str = "camera_optical"

    @property
    def T_base_cam(self) -> np.ndarray:
        return self.T_base_lidar @ invert(self.static_T_cam_lidar)


def _meta(d: Path) -> dict:
    p = d / "meta.yaml"
    return yaml.safe_load(p.read_text()) if p.is_file() else {}


def load_sample(rig_dir: Path, camera: str, frames: list[str], every: int = 8, t0: float = 1000.0,
                image_offset_s: float = 0.01) -> RigSample:
    """Frames of a rig folder; clouds keep every ``every``-th point. Stamps from meta.yaml when it has them, else
    t0 + 0.1 s per frame with the image ``image_offset_s`` after its scan."""
    info = yaml.safe_load((rig_dir / frames[0] / camera / "camera_info.yaml").read_text())
    out = []
    for k, name in enumerate(frames):
        cdir = rig_dir / name / camera
        cloud_path = next(p for p in (rig_dir / name).iterdir() if p.name.startswith("cloud."))
        c = read_cloud(cloud_path)
        inten = c.intensity if c.intensity is not None else np.zeros(len(c), np.float32)
        pts = np.concatenate([c.points, inten[:, None]], axis=1)[::every].astype(np.float32)
        meta = _meta(cdir)
        stamps = meta.get("timestamps") or {}
        scan_s = stamps.get("scan_s") or t0 + 0.1 * k
        image_s = stamps.get("image_s") or scan_s + image_offset_s
        motion = np.asarray(meta.get("motion_T_lidar", np.eye(4)), dtype=np.float64)
        T = np.loadtxt(cdir / "T_cam_lidar.txt")
        f = SampleFrame(pts, next(p for p in cdir.iterdir() if p.name.startswith("image.")), float(scan_s),
                        float(image_s), T, motion, ring=None if c.ring is None else c.ring[::every].astype(np.uint16))
        if "ego_pose_at_scan" in meta:
            f.T_world_base_scan = np.asarray(meta["ego_pose_at_scan"]["T_global_ego"])
            f.T_world_base_image = np.asarray(meta["ego_pose_at_image"]["T_global_ego"])
        out.append(f)
    meta0 = _meta(rig_dir / frames[0] / camera)
    static = np.asarray(meta0.get("static_T_cam_lidar", out[0].T_cam_lidar), dtype=np.float64)
    T_base_lidar = np.asarray(meta0["T_ego_lidar"]) if "T_ego_lidar" in meta0 else _offset()
    return RigSample(info, static, T_base_lidar, out)


def _offset() -> np.ndarray:
    T = np.eye(4)
    T[:3, 3] = [0.3, 0.0, 1.7]
    return T


# ------------------------------------------------------------------------------------------------- serialisation
@dataclass(frozen=True)
class BagSpec:
    """What goes into the bag."""

    version: str = "ros2"  # "ros1" or "ros2"
    storage: str = "sqlite3"  # ros2: "sqlite3" or "mcap"
    compressed: bool = False
    encoding: str = "rgb8"
    ring_time: bool = False  # synthetic ring (elevation bins) and sweep time (azimuth) fields
    source_ring: bool = True  # the source cloud's own ring field, when it has one (and ring_time is off)
    camera_info: bool = True
    tf_static: bool = True
    moving: bool = False
    extra_image_topic: bool = False
    image_delay_s: float = 0.0  # added to every image stamp
    zero_image_stamps: bool = False  # header stamps of the images left 0 (a driver that does not set them)
    nan_points: int = 0
    lidar_topic: str = "/velodyne_points"
    image_topic: str = "/camera/image_raw"
    extra: dict = field(default_factory=dict)


def _typestore(version: str):
    ts = get_typestore(Stores.ROS1_NOETIC if version == "ros1" else Stores.ROS2_HUMBLE)
    if "tf2_msgs/msg/TFMessage" not in ts.types:  # the ROS 1 store lacks it
        ts.register(get_types_from_msg("geometry_msgs/TransformStamped[] transforms", "tf2_msgs/msg/TFMessage"))
    return ts


def _header(ts, version: str, t: float, frame: str):
    Time = ts.types["builtin_interfaces/msg/Time"]
    H = ts.types["std_msgs/msg/Header"]
    sec = int(np.floor(t))
    stamp = Time(sec=sec, nanosec=int(round((t - sec) * 1e9)))
    return H(seq=0, stamp=stamp, frame_id=frame) if version == "ros1" else H(stamp=stamp, frame_id=frame)


def ring_and_time(points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """A ring number from the elevation angle (64 bins) and a sweep time from the azimuth (10 Hz, clockwise)."""
    elev = np.arctan2(points[:, 2], np.linalg.norm(points[:, :2], axis=1))
    ring = np.clip(((elev - elev.min()) / max(np.ptp(elev), 1e-9) * 63).round(), 0, 63).astype(np.uint16)
    az = np.arctan2(points[:, 1], points[:, 0])
    t = ((np.pi - az) / (2 * np.pi) * 0.1).astype(np.float32)  # 0..0.1 s
    return ring, t


def cloud_msg(ts, spec: BagSpec, f: SampleFrame, frame: str):
    PF, PC = ts.types["sensor_msgs/msg/PointField"], ts.types["sensor_msgs/msg/PointCloud2"]
    pts = f.points.copy()
    if spec.nan_points:
        pts[: spec.nan_points, :3] = np.nan
    fields = [PF(name=n, offset=4 * i, datatype=7, count=1) for i, n in enumerate(("x", "y", "z", "intensity"))]
    if spec.ring_time:
        ring, t = ring_and_time(f.points)
        dt = np.dtype({"names": ["x", "y", "z", "intensity", "ring", "time"],
                       "formats": ["<f4"] * 4 + ["<u2", "<f4"], "offsets": [0, 4, 8, 12, 16, 20], "itemsize": 24})
        arr = np.zeros(len(pts), dtype=dt)
        for i, n in enumerate(("x", "y", "z", "intensity")):
            arr[n] = pts[:, i]
        arr["ring"], arr["time"] = ring, t
        fields += [PF(name="ring", offset=16, datatype=4, count=1), PF(name="time", offset=20, datatype=7, count=1)]
        data, step = arr.view(np.uint8).reshape(-1), 24
    elif spec.source_ring and f.ring is not None:
        dt = np.dtype({"names": ["x", "y", "z", "intensity", "ring"], "formats": ["<f4"] * 4 + ["<u2"],
                       "offsets": [0, 4, 8, 12, 16], "itemsize": 18})
        arr = np.zeros(len(pts), dtype=dt)
        for i, n in enumerate(("x", "y", "z", "intensity")):
            arr[n] = pts[:, i]
        arr["ring"] = f.ring
        fields.append(PF(name="ring", offset=16, datatype=4, count=1))
        data, step = arr.view(np.uint8).reshape(-1), 18
    else:
        data, step = pts.astype("<f4").view(np.uint8).reshape(-1), 16
    return PC(header=_header(ts, spec.version, f.scan_s, frame), height=1, width=len(pts), fields=fields,
              is_bigendian=False, point_step=step, row_step=step * len(pts), data=data, is_dense=not spec.nan_points)


def image_msg(ts, spec: BagSpec, f: SampleFrame, frame: str):
    t = 0.0 if spec.zero_image_stamps else f.image_s + spec.image_delay_s
    if spec.compressed:
        data = np.frombuffer(f.image_path.read_bytes(), dtype=np.uint8)
        fmt = "png" if f.image_path.suffix == ".png" else "jpeg"
        return ts.types["sensor_msgs/msg/CompressedImage"](header=_header(ts, spec.version, t, frame), format=fmt,
                                                           data=data)
    rgb = read_image(f.image_path)
    enc = spec.encoding
    if enc == "bgr8":
        px = rgb[:, :, ::-1]
    elif enc == "mono8":
        px = rgb.mean(axis=2).astype(np.uint8)[:, :, None]
    else:
        px = rgb
    px = np.ascontiguousarray(px)
    h, w = px.shape[:2]
    return ts.types["sensor_msgs/msg/Image"](header=_header(ts, spec.version, t, frame), height=h, width=w,
                                             encoding=enc, is_bigendian=0, step=w * px.shape[2],
                                             data=px.reshape(-1))


def info_msg(ts, spec: BagSpec, sample: RigSample, t: float, frame: str):
    ci = sample.camera_info
    K = np.asarray(ci["camera_matrix"]["data"], dtype=np.float64)
    D = np.asarray(ci["distortion_coefficients"]["data"], dtype=np.float64)
    P = np.asarray(ci["projection_matrix"]["data"], dtype=np.float64)
    RoI = ts.types["sensor_msgs/msg/RegionOfInterest"]
    keys = ("D", "K", "R", "P") if spec.version == "ros1" else ("d", "k", "r", "p")
    vals = dict(zip(keys, (D, K, np.eye(3).reshape(-1), P)))
    return ts.types["sensor_msgs/msg/CameraInfo"](
        header=_header(ts, spec.version, t, frame), height=int(ci["image_height"]), width=int(ci["image_width"]),
        distortion_model=str(ci.get("distortion_model", "plumb_bob")), binning_x=0, binning_y=0,
        roi=RoI(x_offset=0, y_offset=0, height=0, width=0, do_rectify=False), **vals)


def tf_msg(ts, spec: BagSpec, items: list[tuple[float, str, str, np.ndarray]]):
    V, Q = ts.types["geometry_msgs/msg/Vector3"], ts.types["geometry_msgs/msg/Quaternion"]
    Tr, TS = ts.types["geometry_msgs/msg/Transform"], ts.types["geometry_msgs/msg/TransformStamped"]
    out = []
    for t, parent, child, T in items:
        q = matrix_to_quat(T[:3, :3])
        out.append(TS(header=_header(ts, spec.version, t, parent), child_frame_id=child,
                      transform=Tr(translation=V(x=T[0, 3], y=T[1, 3], z=T[2, 3]),
                                   rotation=Q(x=q[0], y=q[1], z=q[2], w=q[3]))))
    return ts.types["tf2_msgs/msg/TFMessage"](transforms=out)


def _ser(ts, version: str, msg, msgtype: str) -> bytes:
    return ts.serialize_ros1(msg, msgtype) if version == "ros1" else ts.serialize_cdr(msg, msgtype)


def write_bag(path: Path, sample: RigSample, spec: BagSpec = BagSpec()) -> Path:
    """Write the sample as a bag at ``path`` (ROS 1: a .bag file; ROS 2: a folder). Returns the path."""
    ts = _typestore(spec.version)
    img_type = "sensor_msgs/msg/CompressedImage" if spec.compressed else "sensor_msgs/msg/Image"
    image_topic = spec.image_topic + ("/compressed" if spec.compressed else "")
    msgs: list[tuple[float, str, str, object]] = []  # (bag time s, topic, type, message)
    lf, cf = sample.lidar_frame, sample.camera_frame
    t_first = min(f.scan_s for f in sample.frames) - 0.05
    if spec.tf_static:
        msgs.append((t_first, "/tf_static", "tf2_msgs/msg/TFMessage",
                     tf_msg(ts, spec, [(t_first, "base_link", lf, sample.T_base_lidar),
                                       (t_first, "base_link", cf, sample.T_base_cam)])))
    for f in sample.frames:
        msgs.append((f.scan_s + 0.001, spec.lidar_topic, "sensor_msgs/msg/PointCloud2", cloud_msg(ts, spec, f, lf)))
        t_img = f.image_s + spec.image_delay_s
        msgs.append((t_img + 0.002, image_topic, img_type, image_msg(ts, spec, f, cf)))
        if spec.extra_image_topic:
            msgs.append((t_img + 0.003, "/camera2/image_raw", img_type, image_msg(ts, spec, f, cf)))
        if spec.camera_info:
            info_topic = spec.image_topic.rsplit("/", 1)[0] + "/camera_info"
            msgs.append((t_img + 0.002, info_topic, "sensor_msgs/msg/CameraInfo",
                         info_msg(ts, spec, sample, t_img, cf)))
        if spec.moving:
            for t, T in ((f.scan_s, f.T_world_base_scan), (f.image_s, f.T_world_base_image)):
                if T is None:
                    continue
                msgs.append((t, "/tf", "tf2_msgs/msg/TFMessage", tf_msg(ts, spec, [(t, "map", "base_link", T)])))
    msgs.sort(key=lambda m: m[0])
    return _write(path, spec, ts, msgs)


def _write(path: Path, spec: BagSpec, ts, msgs: list) -> Path:
    if spec.version == "ros1":
        writer = Writer1(path)
    else:
        plugin = StoragePlugin.MCAP if spec.storage == "mcap" else StoragePlugin.SQLITE3
        writer = Writer2(path, version=9, storage_plugin=plugin)
    with writer:
        conns = {}
        for _, topic, msgtype, _ in msgs:
            if topic not in conns:
                conns[topic] = writer.add_connection(topic, msgtype, typestore=ts)
        for t, topic, msgtype, msg in msgs:
            writer.write(conns[topic], int(round(t * 1e9)), _ser(ts, spec.version, msg, msgtype))
    return path


def spec(**kw) -> BagSpec:
    return replace(BagSpec(), **kw)


def main(argv: list[str] | None = None) -> int:
    """Write a bag from a shared rig folder: python tests/recordings/bag_builder.py RIG CAMERA OUT [options]."""
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("rig", type=Path)
    p.add_argument("camera")
    p.add_argument("out", type=Path, help="a .bag (ROS 1), a .mcap name or a folder (ROS 2)")
    p.add_argument("--every", type=int, default=1, help="keep every n-th point (default 1: all)")
    p.add_argument("--compressed", action="store_true")
    p.add_argument("--ring-time", action="store_true")
    p.add_argument("--moving", action="store_true", help="/tf odometry from the frames' ego poses (nuScenes)")
    a = p.parse_args(argv)
    frames = yaml.safe_load((a.rig / "rig.yaml").read_text())["frames"]
    sample = load_sample(a.rig, a.camera, frames, every=a.every)
    sample.lidar_frame, sample.camera_frame = "lidar", f"{a.camera.lower()}_optical"
    ros1 = a.out.suffix == ".bag"
    out = a.out.with_suffix("") if a.out.suffix == ".mcap" else a.out
    write_bag(out, sample, spec(version="ros1" if ros1 else "ros2", storage="mcap" if a.out.suffix == ".mcap"
                                else "sqlite3", compressed=a.compressed, ring_time=a.ring_time, moving=a.moving,
                                image_topic=f"/{a.camera.lower()}/image_raw"))
    print(f"wrote {out}: {len(frames)} frames")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
