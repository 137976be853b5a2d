"""Intrinsics readers on sample files written here: ROS camera_info, OpenCV FileStorage, KITTI; and bad files."""

from __future__ import annotations

import textwrap

import cv2
import numpy as np
import pytest
from kitti_data import write_raw_calib

from calib_app.errors import InputError
from calib_app.io.intrinsics import check_image_matches, read_intrinsics

K = np.array([[612.3, 0.0, 318.7], [0.0, 611.9, 241.2], [0.0, 0.0, 1.0]])
D5 = [-0.291, 0.083, 0.0011, -0.0007, -0.009]

CAMERA_INFO = textwrap.dedent("""\
    image_width: 640
    image_height: 480
    camera_name: front
    camera_matrix:
      rows: 3
      cols: 3
      data: [612.3, 0.0, 318.7, 0.0, 611.9, 241.2, 0.0, 0.0, 1.0]
    distortion_model: {model}
    distortion_coefficients:
      rows: 1
      cols: {n}
      data: {dist}
    rectification_matrix:
      rows: 3
      cols: 3
      data: [1, 0, 0, 0, 1, 0, 0, 0, 1]
    projection_matrix:
      rows: 3
      cols: 4
      data: [612.3, 0.0, 318.7, 0.0, 0.0, 611.9, 241.2, 0.0, 0.0, 0.0, 1.0, 0.0]
    """)


def _camera_info(tmp_path, model="plumb_bob", dist=D5, name="camera_info.yaml", replace=("", "")):
    text = CAMERA_INFO.format(model=model, n=len(dist), dist=list(dist)).replace(*replace)
    (tmp_path / name).write_text(text)
    return tmp_path / name


def test_ros_camera_info_plumb_bob(tmp_path):
    cam = read_intrinsics(_camera_info(tmp_path))
    assert cam.size == (640, 480) and np.allclose(cam.K, K)
    assert cam.distortion_model == "plumb_bob" and np.allclose(cam.dist, D5)


def test_ros_camera_info_equidistant(tmp_path):
    cam = read_intrinsics(_camera_info(tmp_path, "equidistant", [0.01, -0.02, 0.003, -0.001]))
    assert cam.distortion_model == "equidistant" and np.allclose(cam.dist, [0.01, -0.02, 0.003, -0.001])


def test_rational_polynomial(tmp_path):
    cam = read_intrinsics(_camera_info(tmp_path, "rational_polynomial", D5 + [0.0, 0.0, 0.0]))
    assert cam.distortion_model == "plumb_bob" and np.allclose(cam.dist, D5)  # k4..k6 zero: the same camera
    cam = read_intrinsics(_camera_info(tmp_path, "rational_polynomial", D5 + [0.1, 0.0, 0.0], name="r.yaml"))
    assert cam.distortion_model == "rational_polynomial" and np.allclose(cam.dist, D5 + [0.1, 0.0, 0.0])
    cam = read_intrinsics(_camera_info(tmp_path, "", D5 + [0.1, 0.02, 0.0], name="unnamed.yaml"))
    assert cam.distortion_model == "rational_polynomial"  # 8 coefficients without a name: OpenCV's model
    with pytest.raises(InputError, match="t.yaml.*thin-prism or tilt terms"):
        read_intrinsics(_camera_info(tmp_path, "rational_polynomial", D5 + [0.1, 0, 0, 0.01, 0, 0, 0], name="t.yaml"))


def test_unknown_model_is_rejected(tmp_path):
    with pytest.raises(InputError, match="distortion_model 'division' is not supported"):
        read_intrinsics(_camera_info(tmp_path, "division", [0.1]))


def test_ros1_and_ros2_message_dumps(tmp_path):
    ros1 = {"height": 480, "width": 640, "distortion_model": "plumb_bob", "D": D5, "K": K.reshape(-1).tolist(),
            "R": np.eye(3).reshape(-1).tolist()}
    import yaml

    (tmp_path / "ros1.yaml").write_text(yaml.safe_dump(ros1))
    ros2 = {k.lower() if len(k) == 1 else k: v for k, v in ros1.items()}
    (tmp_path / "ros2.yaml").write_text(yaml.safe_dump(ros2))
    for name in ("ros1.yaml", "ros2.yaml"):
        cam = read_intrinsics(tmp_path / name)
        assert cam.size == (640, 480) and np.allclose(cam.K, K) and np.allclose(cam.dist, D5)


def _opencv_file(tmp_path, name="opencv.yaml", dist=np.array(D5), model=None, size=True):
    fs = cv2.FileStorage(str(tmp_path / name), cv2.FILE_STORAGE_WRITE)
    if size:
        fs.write("image_width", 640)
        fs.write("image_height", 480)
    fs.write("camera_matrix", K)
    fs.write("distortion_coefficients", np.asarray(dist, dtype=np.float64).reshape(1, -1))
    if model:
        fs.write("distortion_model", model)
    fs.release()
    return tmp_path / name


def test_opencv_filestorage(tmp_path):
    path = _opencv_file(tmp_path)
    assert path.read_text().startswith("%YAML") and "!!opencv-matrix" in path.read_text()
    cam = read_intrinsics(path)
    assert cam.size == (640, 480) and np.allclose(cam.K, K)
    assert cam.distortion_model == "plumb_bob" and np.allclose(cam.dist, D5)


OPENCV_4_TEXT = """%YAML:1.0
---
image_width: 640
image_height: 480
camera_matrix: !!opencv-matrix
   rows: 3
   cols: 3
   dt: d
   data: [ 612.3, 0., 318.7, 0., 611.9, 241.2, 0., 0., 1. ]
distortion_coefficients: !!opencv-matrix
   rows: 1
   cols: 5
   dt: d
   data: [ -0.291, 0.083, 0.0011, -0.0007, -0.009 ]
"""


def test_opencv_4_style_file(tmp_path):
    """The %YAML:1.0 header that OpenCV 3/4 (and most calibration tools) write."""
    (tmp_path / "cv4.yaml").write_text(OPENCV_4_TEXT)
    cam = read_intrinsics(tmp_path / "cv4.yaml")
    assert cam.size == (640, 480) and np.allclose(cam.K, K) and np.allclose(cam.dist, D5)


def test_opencv_filestorage_fisheye_and_missing_size(tmp_path):
    cam = read_intrinsics(_opencv_file(tmp_path, dist=[0.01, 0.02, 0.0, 0.0], model="equidistant"))
    assert cam.distortion_model == "equidistant"
    path = _opencv_file(tmp_path, name="nosize.yaml", size=False)
    with pytest.raises(InputError, match="no image_width/image_height"):
        read_intrinsics(path)
    assert read_intrinsics(path, image_size=(800, 600)).size == (800, 600)
    rational = read_intrinsics(_opencv_file(tmp_path, name="rat.yaml", dist=D5 + [0.2, 0.0, 0.0]))
    assert rational.distortion_model == "rational_polynomial" and np.allclose(rational.dist, D5 + [0.2, 0.0, 0.0])
    with pytest.raises(InputError, match="thin-prism"):
        read_intrinsics(_opencv_file(tmp_path, name="prism.yaml", dist=D5 + [0.2, 0, 0, 0.01, 0, 0, 0]))


def test_kitti_calib_needs_image_size(tmp_path):
    P = [" ".join(f"{v:.12e}" for v in (K @ np.c_[np.eye(3), [b, 0, 0]]).reshape(-1)) for b in (0, -0.5, 0.06, -0.47)]
    text = "\n".join(f"P{i}: {p}" for i, p in enumerate(P)) + "\nTr: " + " ".join(
        f"{v:.12e}" for v in np.c_[np.eye(3), np.zeros(3)].reshape(-1)) + "\n"
    (tmp_path / "calib.txt").write_text(text)
    with pytest.raises(InputError, match="hold no image size"):
        read_intrinsics(tmp_path / "calib.txt")
    cam = read_intrinsics(tmp_path / "calib.txt", image_size=(1241, 376))
    assert cam.size == (1241, 376) and np.allclose(cam.K, K) and not cam.is_distorted


def test_real_kitti_calib(kitti_frame):
    cam = read_intrinsics(kitti_frame.calib, image_size=(1224, 370))
    assert cam.size == (1224, 370) and cam.fx == pytest.approx(707.0493)


@pytest.mark.parametrize("old,new", [("data: [612.3,", "data: [0.0,"), ("0.0, 611.9,", "0.0, -611.9,")])
def test_non_positive_focal_length(tmp_path, old, new):
    path = _camera_info(tmp_path, replace=(old, new))
    with pytest.raises(InputError, match="fx and fy must be > 0") as e:
        read_intrinsics(path)
    assert str(e.value).startswith(str(path))


def test_opencv_non_positive_focal(tmp_path):
    bad = K.copy()
    bad[1, 1] = 0.0
    fs = cv2.FileStorage(str(tmp_path / "o.yaml"), cv2.FILE_STORAGE_WRITE)
    fs.write("image_width", 640)
    fs.write("image_height", 480)
    fs.write("camera_matrix", bad)
    fs.release()
    with pytest.raises(InputError, match="fx and fy must be > 0"):
        read_intrinsics(tmp_path / "o.yaml")


@pytest.mark.parametrize("text,match", [
    ("image_width: 640\ncamera_matrix: {rows: 3, cols: 3, data: [1, 2\n", "malformed YAML"),
    ("just a string\n", "not a camera_info YAML"),
    ("image_width: 640\nimage_height: 480\ncamera_matrix: {data: [1, 2, 3]}\n", "needs 9 numbers, got 3"),
    ("image_width: 640\nimage_height: 480\ncamera_matrix: {data: [a, b, c, d, e, f, g, h, i]}\n", "not a list of num"),
    ("image_width: 640\nimage_height: 480\nfoo: 1\n", "no camera_matrix"),
    ("%YAML:1.0\n---\ncamera_matrix: !!opencv-matrix\n   rows: 3\n   cols: [\n", "malformed OpenCV YAML"),
])
def test_malformed_files(tmp_path, text, match):
    (tmp_path / "bad.yaml").write_text(text)
    with pytest.raises(InputError, match=match) as e:
        read_intrinsics(tmp_path / "bad.yaml")
    assert str(e.value).startswith(str(tmp_path / "bad.yaml")) and "\n" not in str(e.value)


def test_missing_and_binary_files(tmp_path):
    with pytest.raises(InputError, match="no such file"):
        read_intrinsics(tmp_path / "none.yaml")
    (tmp_path / "b.yaml").write_bytes(b"\xff\xfe\x00\x80")
    with pytest.raises(InputError, match="not a text file"):
        read_intrinsics(tmp_path / "b.yaml")


def test_check_image_matches(tmp_path):
    cam = read_intrinsics(_camera_info(tmp_path))
    check_image_matches(cam, np.zeros((480, 640, 3), np.uint8), "img.png", "cam.yaml")
    with pytest.raises(InputError, match=r"img.png: image is 320x240 but the intrinsics cam.yaml are for 640x480"):
        check_image_matches(cam, np.zeros((240, 320, 3), np.uint8), "img.png", "cam.yaml")


def test_kitti_raw_cam_to_cam(tmp_path, kitti_frame):
    """A raw recording's calib_cam_to_cam.txt: rectified camera 2 at S_rect_02; its velo file is refused as
    intrinsics, and an unrectified image size gets a message that says so."""
    folder = write_raw_calib(tmp_path / "2011_09_26", kitti_frame.calib.read_text(), size=(1224, 370))
    cam = read_intrinsics(folder / "calib_cam_to_cam.txt")
    assert cam.size == (1224, 370) and not cam.is_distorted
    assert np.allclose(cam.K, read_intrinsics(kitti_frame.calib, image_size=(1224, 370)).K, atol=1e-12)
    assert read_intrinsics(folder / "calib_cam_to_cam.txt", image_size=(1224, 370)).size == (1224, 370)
    with pytest.raises(InputError, match="unrectified size of camera 2") as e:
        read_intrinsics(folder / "calib_cam_to_cam.txt", image_size=(1392, 512))
    assert str(e.value).startswith(str(folder / "calib_cam_to_cam.txt"))
    with pytest.raises(InputError, match="holds no intrinsics: pass calib_cam_to_cam.txt"):
        read_intrinsics(folder / "calib_velo_to_cam.txt")
