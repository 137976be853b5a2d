"""Decoding PointCloud2, Image, CompressedImage and CameraInfo messages built with rosbags' typestore."""

from __future__ import annotations

import logging

import cv2
import numpy as np
import pytest
from rosbags.typesys import Stores, get_typestore

from calib_app.errors import InputError
from calib_app.recordings.messages import decode_camera_info, decode_cloud, decode_compressed, decode_image, point_times

TS = get_typestore(Stores.ROS2_HUMBLE)
T = TS.types


def _header(t=100.25, frame="lidar"):
    return T["std_msgs/msg/Header"](stamp=T["builtin_interfaces/msg/Time"](sec=int(t), nanosec=int((t % 1) * 1e9)),
                                    frame_id=frame)


def _cloud(arr: np.ndarray, fields, height=1, row_pad=0, big=False):
    PF = T["sensor_msgs/msg/PointField"]
    w = arr.size // height
    step = arr.dtype.itemsize
    rows = arr.reshape(height, w).view(np.uint8).reshape(height, w * step)
    data = np.concatenate([rows, np.zeros((height, row_pad), np.uint8)], axis=1).reshape(-1)
    msg = T["sensor_msgs/msg/PointCloud2"](header=_header(), height=height, width=w,
                                           fields=[PF(name=n, offset=o, datatype=d, count=1) for n, o, d in fields],
                                           is_bigendian=big, point_step=step, row_step=w * step + row_pad,
                                           data=data, is_dense=False)
    # through CDR and back, as a bag would give it
    return TS.deserialize_cdr(TS.serialize_cdr(msg, msg.__msgtype__), msg.__msgtype__)


def test_ouster_like_layout_organised_with_padding_and_ns_times():
    dt = np.dtype({"names": ["x", "y", "z", "intensity", "t", "reflectivity", "ring"],
                   "formats": ["<f4", "<f4", "<f4", "<f4", "<u4", "<u2", "<u2"],
                   "offsets": [0, 4, 8, 16, 20, 24, 26], "itemsize": 48})
    arr = np.zeros(8, dtype=dt)
    arr["x"] = np.arange(1, 9)
    arr["y"], arr["z"] = 2.0, -1.0
    arr["intensity"] = np.arange(8) * 10
    arr["t"] = np.arange(8) * 1_000_000  # ns
    arr["ring"] = [0, 0, 0, 0, 1, 1, 1, 1]
    fields = [("x", 0, 7), ("y", 4, 7), ("z", 8, 7), ("intensity", 16, 7), ("t", 20, 6), ("reflectivity", 24, 4),
              ("ring", 26, 4)]
    cloud, times = decode_cloud("b.bag:/ouster/points", _cloud(arr, fields, height=2, row_pad=5))
    np.testing.assert_array_equal(cloud.points[:, 0], np.arange(1, 9))
    np.testing.assert_array_equal(cloud.intensity, np.arange(8) * 10)
    np.testing.assert_array_equal(cloud.ring, [0, 0, 0, 0, 1, 1, 1, 1])
    np.testing.assert_allclose(times, np.arange(8) * 1e-3)


def test_big_endian_float64_and_organised_rows_as_rings():
    dt = np.dtype({"names": ["x", "y", "z"], "formats": [">f8"] * 3, "offsets": [0, 8, 16], "itemsize": 24})
    arr = np.zeros(6, dtype=dt)
    arr["x"], arr["y"], arr["z"] = np.arange(1, 7), 1.0, 0.5
    cloud, times = decode_cloud("b", _cloud(arr, [("x", 0, 8), ("y", 8, 8), ("z", 16, 8)], height=3, big=True))
    np.testing.assert_array_equal(cloud.points[:, 0], np.arange(1, 7))
    np.testing.assert_array_equal(cloud.ring, [0, 0, 1, 1, 2, 2])  # an organised scan: one row per beam
    assert cloud.intensity is None and times is None


def test_nan_returns_are_dropped_with_a_note(caplog):
    dt = np.dtype({"names": ["x", "y", "z", "time"], "formats": ["<f4"] * 4, "offsets": [0, 4, 8, 12],
                   "itemsize": 16})
    arr = np.zeros(5, dtype=dt)
    arr["x"] = [1, np.nan, 3, 0, 5]
    arr["y"], arr["z"] = 1.0, 1.0
    arr["y"][3] = arr["z"][3] = 0  # the origin: no return either
    arr["time"] = [0.0, 0.01, 0.02, 0.03, 0.04]  # Velodyne: seconds
    with caplog.at_level(logging.WARNING, logger="calib_app"):
        cloud, times = decode_cloud("b.mcap:/velodyne_points", _cloud(arr, [("x", 0, 7), ("y", 4, 7), ("z", 8, 7),
                                                                              ("time", 12, 7)]))
    np.testing.assert_array_equal(cloud.points[:, 0], [1, 3, 5])
    np.testing.assert_allclose(times, [0.0, 0.02, 0.04], atol=1e-7)
    assert cloud.dropped == 2
    assert "b.mcap:/velodyne_points: dropped 2 of 5 points with no return" in caplog.text


def test_absolute_point_times_become_relative():
    stamp = 1535639716.25
    np.testing.assert_allclose(point_times(np.array([stamp, stamp + 0.05]), stamp), [0.0, 0.05], atol=1e-6)
    ns = np.array([1535639716250000000, 1535639716300000000], np.uint64)  # absolute nanoseconds
    np.testing.assert_allclose(point_times(ns, stamp), [0.0, 0.05], atol=1e-6)
    np.testing.assert_allclose(point_times(np.array([5, 7], np.uint32), stamp), [5e-9, 7e-9])


def test_cloud_without_xyz_or_truncated():
    dt = np.dtype({"names": ["a"], "formats": ["<f4"], "offsets": [0], "itemsize": 4})
    with pytest.raises(InputError, match="PointCloud2 has no x, y, z field"):
        decode_cloud("b", _cloud(np.zeros(3, dt), [("a", 0, 7)]))
    dt = np.dtype({"names": ["x", "y", "z"], "formats": ["<f4"] * 3, "offsets": [0, 4, 8], "itemsize": 12})
    msg = _cloud(np.ones(4, dt), [("x", 0, 7), ("y", 4, 7), ("z", 8, 7)])
    msg.data = msg.data[:30]
    with pytest.raises(InputError, match="truncated message"):
        decode_cloud("b", msg)


def _image_msg(px: np.ndarray, enc: str, pad: int = 0, big: bool = False):
    h, w = px.shape[:2]
    rows = px.reshape(h, -1).view(np.uint8)
    data = np.concatenate([rows, np.zeros((h, pad), np.uint8)], axis=1).reshape(-1)
    return T["sensor_msgs/msg/Image"](header=_header(), height=h, width=w, encoding=enc, is_bigendian=big,
                                      step=rows.shape[1] + pad, data=data)


def test_image_encodings(rng):
    rgb = rng.integers(0, 256, (6, 8, 3), dtype=np.uint8)
    np.testing.assert_array_equal(decode_image("b", _image_msg(rgb, "rgb8", pad=3)), rgb)
    np.testing.assert_array_equal(decode_image("b", _image_msg(rgb[:, :, ::-1].copy(), "bgr8")), rgb)
    grey = rgb[:, :, 0].copy()
    np.testing.assert_array_equal(decode_image("b", _image_msg(grey, "mono8")), np.repeat(grey[:, :, None], 3, 2))
    m16 = (grey.astype(np.uint16) * 16).astype(">u2")  # 12-bit data, big endian
    out = decode_image("b", _image_msg(m16, "mono16", big=True))
    np.testing.assert_allclose(out[:, :, 0], np.round(grey * 255.0 / float(grey.max())), atol=1)
    bayer = cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY)
    np.testing.assert_array_equal(decode_image("b", _image_msg(bayer, "bayer_rggb8")),
                                  cv2.cvtColor(bayer, cv2.COLOR_BayerRG2RGB))


def test_unknown_encoding_names_the_supported_ones(rng):
    with pytest.raises(InputError, match=r"b.bag:/cam: image encoding 'yuv422' is not supported \(supported: rgb8"):
        decode_image("b.bag:/cam", _image_msg(rng.integers(0, 255, (2, 4, 2), dtype=np.uint8), "yuv422"))


def test_compressed_jpeg_and_png(rng):
    rgb = rng.integers(0, 256, (16, 24, 3), dtype=np.uint8)
    for ext in (".png", ".jpg"):
        _, buf = cv2.imencode(ext, rgb[:, :, ::-1])
        msg = T["sensor_msgs/msg/CompressedImage"](header=_header(), format="rgb8; jpeg compressed bgr8",
                                                   data=buf.reshape(-1))
        out, data, got_ext = decode_compressed("b", msg)
        assert data == buf.tobytes() and got_ext == ext and out.shape == rgb.shape
        if ext == ".png":
            np.testing.assert_array_equal(out, rgb)
    bad = T["sensor_msgs/msg/CompressedImage"](header=_header(), format="jpeg", data=np.zeros(10, np.uint8))
    with pytest.raises(InputError, match="not a readable JPEG/PNG"):
        decode_compressed("b", bad)


def _info(model: str, d: list[float], k=(500.0, 0, 320, 0, 500, 240, 0, 0, 1)):
    RoI = T["sensor_msgs/msg/RegionOfInterest"]
    return T["sensor_msgs/msg/CameraInfo"](header=_header(), height=480, width=640, distortion_model=model,
                                           d=np.array(d, float), k=np.array(k, float), r=np.eye(3).reshape(-1),
                                           p=np.zeros(12), binning_x=0, binning_y=0,
                                           roi=RoI(x_offset=0, y_offset=0, height=0, width=0, do_rectify=False))


def test_camera_info_models():
    cam = decode_camera_info("b:/info", _info("plumb_bob", [0.1, -0.2, 0.001, 0.002, 0.05]))
    assert cam.distortion_model == "plumb_bob" and (cam.width, cam.height) == (640, 480)
    np.testing.assert_allclose(cam.dist, [0.1, -0.2, 0.001, 0.002, 0.05])
    assert decode_camera_info("b", _info("equidistant", [0.1, 0.01, -0.001, 0.0])).distortion_model == "equidistant"
    rp = decode_camera_info("b", _info("rational_polynomial", [0.1, -0.2, 0, 0, 0.05, 0, 0, 0]))
    assert rp.distortion_model == "plumb_bob"
    rp = decode_camera_info("b", _info("rational_polynomial", [0.1, -0.2, 0, 0, 0.05, 0.3, 0, 0]))
    assert rp.distortion_model == "rational_polynomial" and rp.dist[5] == 0.3
    with pytest.raises(InputError, match="b: .*thin-prism"):
        decode_camera_info("b", _info("rational_polynomial", [0.1, -0.2, 0, 0, 0.05, 0.3, 0, 0, 0.01, 0, 0, 0]))
    with pytest.raises(InputError, match="b: CameraInfo has no camera matrix K"):
        decode_camera_info("b", _info("plumb_bob", [], k=(0,) * 9))
