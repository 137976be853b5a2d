"""calib_app.io.rig: the rig-folder reader on the four real rigs and on small folders written here (every bad
input an InputError naming the file)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import yaml

from calib_app.errors import InputError
from calib_app.geometry.se3 import T_from_xyz_rpy, is_rigid
from calib_app.io.clouds import Cloud, write_cloud
from calib_app.io.images import write_image
from calib_app.io.rig import find_rigs, is_rig_folder, load_view, read_rig

K = [[500.0, 0.0, 160.0], [0.0, 500.0, 120.0], [0.0, 0.0, 1.0]]
T_REF = T_from_xyz_rpy(np.array([0.1, -0.2, 0.3]), np.radians([1.0, -2.0, 3.0]))
MOTION = T_from_xyz_rpy(np.array([0.4, 0.0, 0.0]), np.radians([0.0, 0.0, 0.5]))


def camera_info(width=320, height=240, dist=(0.0, 0.0, 0.0, 0.0, 0.0)) -> dict:
    return {"image_width": width, "image_height": height, "camera_name": "cam",
            "camera_matrix": {"rows": 3, "cols": 3, "data": np.ravel(K).tolist()}, "distortion_model": "plumb_bob",
            "distortion_coefficients": {"rows": 1, "cols": 5, "data": list(dist)}}


def write_rig(root: Path, frames=("a", "b"), cameras=("front", "left"), motion=MOTION, rig_yaml=True) -> Path:
    """A tiny rig: each frame a 50-point cloud.bin, each camera a 320x240 image with camera_info, T and meta."""
    rng = np.random.default_rng(0)
    for name in frames:
        write_cloud(root / name / "cloud.bin", Cloud(rng.uniform(-20, 20, (50, 3)), rng.uniform(0, 1, 50)))
        for cam in cameras:
            d = root / name / cam
            write_image(d / "image.png", np.full((240, 320, 3), 90, np.uint8))
            (d / "camera_info.yaml").write_text(yaml.safe_dump(camera_info()))
            T = T_REF @ motion
            (d / "T_cam_lidar.txt").write_text("\n".join(" ".join(repr(float(x)) for x in row) for row in T) + "\n")
            (d / "meta.yaml").write_text(yaml.safe_dump({
                "static_T_cam_lidar": T_REF.tolist(), "motion_T_lidar": motion.tolist(),
                "timestamps": {"scan_s": 10.0, "image_s": 9.96}}))
    if rig_yaml:
        (root / "rig.yaml").write_text(yaml.safe_dump({"rig": "tiny", "cameras": [{"name": c} for c in cameras],
                                                       "frames": list(frames), "consecutive": True}))
    return root


# ------------------------------------------------------------------------------------------------- small folders
def test_a_rig_folder_reads_frames_cameras_reference_and_motion(tmp_path):
    rig = read_rig(write_rig(tmp_path / "tiny"))
    assert rig.name == "tiny" and rig.cameras == ("front", "left") and rig.consecutive
    assert [f.name for f in rig.frames] == ["a", "b"] and len(rig.views("left")) == 2
    v = rig.frames[0].views["front"]
    np.testing.assert_allclose(v.static_T_cam_lidar, T_REF, atol=1e-12)
    np.testing.assert_allclose(v.T_cam_lidar, T_REF @ MOTION, atol=1e-9)
    assert v.has_motion and v.scan_s == 10.0 and v.image_s == 9.96 and v.camera.size == (320, 240)
    lv = load_view(rig.frames[0], "front")
    assert lv.image.shape == (240, 320, 3) and len(lv.cloud) == 50
    # the scan moved to image time projects with the static extrinsic as the raw scan does with the reference
    p_static = lv.points_at_image_time().astype(np.float64) @ T_REF[:3, :3].T + T_REF[:3, 3]
    p_ref = lv.cloud.points.astype(np.float64) @ v.T_cam_lidar[:3, :3].T + v.T_cam_lidar[:3, 3]
    np.testing.assert_allclose(p_static, p_ref, atol=1e-4)


def test_without_rig_yaml_or_meta_the_reference_is_the_static_extrinsic(tmp_path):
    root = write_rig(tmp_path / "bare", frames=("f0",), cameras=("cam",), motion=np.eye(4), rig_yaml=False)
    (root / "f0" / "cam" / "meta.yaml").unlink()
    assert is_rig_folder(root) and find_rigs(tmp_path) == [root]
    rig = read_rig(root)
    v = rig.frames[0].views["cam"]
    assert rig.name == "bare" and rig.cameras == ("cam",) and not v.has_motion
    np.testing.assert_allclose(v.static_T_cam_lidar, v.T_cam_lidar)
    assert v.scan_s is None


@pytest.mark.parametrize("breakage, needle", [
    (lambda r: (r / "a" / "front" / "camera_info.yaml").unlink(), "camera_info.yaml: missing"),
    (lambda r: (r / "b" / "left" / "meta.yaml").write_text("static_T_cam_lidar: [[1, 0]]\n"), "meta.yaml"),
    (lambda r: (r / "a" / "front" / "meta.yaml").write_text(yaml.safe_dump(
        {"static_T_cam_lidar": np.eye(4).tolist(), "motion_T_lidar": np.eye(4).tolist()})), "differs from"),
    (lambda r: (r / "a" / "front" / "meta.yaml").write_text("a: [\n"), "malformed YAML"),
    (lambda r: (r / "rig.yaml").write_text(yaml.safe_dump({"frames": ["a", "zz"]})), "zz: frame folder"),
    (lambda r: (r / "rig.yaml").write_text(yaml.safe_dump({"cameras": ["front", "rear"]})), "'rear' is listed"),
    (lambda r: (r / "a" / "cloud.bin").unlink(), "no cloud file"),
    (lambda r: (r / "a" / "left" / "T_cam_lidar.txt").write_text("1 2 3\n"), "T_cam_lidar.txt"),
])
def test_bad_rig_folders_name_the_file(tmp_path, breakage, needle):
    root = write_rig(tmp_path / "tiny")
    breakage(root)
    with pytest.raises(InputError) as e:
        read_rig(root)
    assert needle in str(e.value) and str(tmp_path) in str(e.value)


def test_an_image_of_another_size_than_its_camera_info_is_named(tmp_path):
    root = write_rig(tmp_path / "tiny")
    write_image(root / "b" / "front" / "image.png", np.zeros((100, 100, 3), np.uint8))
    rig = read_rig(root)
    with pytest.raises(InputError, match=r"image\.png: image is 100x100 but the intrinsics"):
        load_view(rig.frames[1], "front")


def test_no_rig_here(tmp_path):
    with pytest.raises(InputError, match="no such folder"):
        find_rigs(tmp_path / "nope")
    (tmp_path / "empty").mkdir()
    with pytest.raises(InputError, match="no rig folders"):
        find_rigs(tmp_path / "empty")


# ---------------------------------------------------------------------------------------------------- real rigs
def test_the_real_rigs_read_with_their_references(real_rigs):
    rigs = {read_rig(p).name: read_rig(p) for p in find_rigs(real_rigs)}
    assert set(rigs) == {"kitti_raw_2011_09_26", "nuscenes_scene-0523", "opencalib_64beam", "tri_dgp_scene_01"}
    expect = {"kitti_raw_2011_09_26": (30, 1), "nuscenes_scene-0523": (40, 6), "opencalib_64beam": (4, 1),
              "tri_dgp_scene_01": (3, 3)}
    for name, rig in rigs.items():
        assert (len(rig.frames), len(rig.cameras)) == expect[name], name
        for f in rig.frames:
            for v in f.views.values():
                assert is_rigid(v.T_cam_lidar) and is_rigid(v.static_T_cam_lidar)
                np.testing.assert_allclose(v.static_T_cam_lidar @ v.motion_T_lidar, v.T_cam_lidar, atol=1e-4)
    nus = rigs["nuscenes_scene-0523"]
    moved = [np.linalg.norm(v.motion_T_lidar[:3, 3]) for _, v in nus.views("CAM_FRONT")]
    assert 0.1 < max(moved) < 0.5  # the rig drives: up to ~0.4 m between scan and image
    oc = rigs["opencalib_64beam"]
    assert all(v.camera.is_distorted for _, v in oc.views("center_camera"))  # raw images, the source's coefficients
    fx = {round(v.camera.fx, 2) for _, v in oc.views("center_camera")}
    assert fx == {2109.75, 2152.8, 2117.31}  # three calibrations among its four frames


def test_opencalib_binary_compressed_pcd_keeps_ring_and_time(real_rigs):
    rig = read_rig(real_rigs / "opencalib_64beam")
    frame = next(f for f in rig.frames if f.name == "auto_ours_1")
    lv = load_view(frame, "center_camera")
    c = lv.cloud
    assert len(c) > 90_000 and lv.image.shape == (1200, 1920, 3)
    assert c.ring is not None and (c.ring.min(), c.ring.max()) == (0, 63)
    assert c.time is not None and 0.05 < c.time.max() - c.time.min() < 0.2  # one 10 Hz sweep, in seconds
    manual = load_view(next(f for f in rig.frames if f.name == "manual_0"), "center_camera").cloud  # DATA ascii
    assert len(manual) > 70_000 and manual.intensity is not None and manual.time is None
