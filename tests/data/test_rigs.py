"""Rig folders as registration pairs: the time split, the paper protocol on them (small folders written here and the
real rigs), the focal-length scale, and synthetic + real pairs mixed at a ratio."""

from __future__ import annotations

from collections import Counter
from pathlib import Path

import numpy as np
import pytest
import yaml

from calib_app.data import PairDataset, protocol_config
from calib_app.data.kitti import write_toy_dataset
from calib_app.data.mix import MixedPairs, mix_length
from calib_app.data.protocol import network_scale
from calib_app.data.rigs import RigPairIndex, is_rig_data, parse_frame_spec, train_positions
from calib_app.errors import InputError
from calib_app.geometry.camera import PinholeCamera
from calib_app.geometry.se3 import T_from_xyz_rpy
from calib_app.io.clouds import Cloud, write_cloud
from calib_app.io.images import read_image, write_image

K = np.array([[300.0, 0.0, 319.5], [0.0, 300.0, 119.5], [0.0, 0.0, 1.0]])
# LiDAR x forward, y left, z up -> camera x right, y down, z forward, plus a small offset
T_REF = np.array([[0, -1, 0, 0.05], [0, 0, -1, -0.1], [1, 0, 0, -0.2], [0, 0, 0, 1]], float)


def write_tiny_rig(root: Path, name: str = "tiny", frames: int = 4, cameras=("front",)) -> Path:
    """A rig of ``frames`` frames: a ground plane and a wall ahead (LiDAR frame), 640x240 images, references."""
    rng = np.random.default_rng(0)
    info = {"image_width": 640, "image_height": 240, "camera_name": "cam",
            "camera_matrix": {"rows": 3, "cols": 3, "data": K.ravel().tolist()}, "distortion_model": "plumb_bob",
            "distortion_coefficients": {"rows": 1, "cols": 5, "data": [0.0] * 5}}
    names = [f"{i:03d}" for i in range(frames)]
    for f in names:
        ground = np.c_[rng.uniform(2, 30, 3000), rng.uniform(-15, 15, 3000), np.full(3000, -1.6)]
        wall = np.c_[np.full(2000, 12.0), rng.uniform(-10, 10, 2000), rng.uniform(-1.6, 3, 2000)]
        write_cloud(root / f / "cloud.bin", Cloud(np.r_[ground, wall].astype(np.float32), rng.uniform(0, 1, 5000)))
        for c in cameras:
            d = root / f / c
            write_image(d / "image.png", rng.integers(0, 255, (240, 640, 3), dtype=np.uint8))
            (d / "camera_info.yaml").write_text(yaml.safe_dump(info))
            (d / "T_cam_lidar.txt").write_text("\n".join(" ".join(repr(float(x)) for x in r) for r in T_REF) + "\n")
    (root / "rig.yaml").write_text(yaml.safe_dump({"rig": name, "cameras": [{"name": c} for c in cameras],
                                                   "frames": names}))
    return root


@pytest.fixture(scope="module")
def rigs(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("rigs")
    write_tiny_rig(root / "a", "rig_a", frames=4, cameras=("front", "left"))
    write_tiny_rig(root / "b", "rig_b", frames=2)
    return root


def test_frame_specs_and_their_errors():
    assert parse_frame_spec("kitti:0-19") == ("kitti", 0, 19)
    assert parse_frame_spec("a:b:3") == ("a:b", 3, 3)
    assert train_positions(("a:0-1", "a:3-3", "b:2-4")) == {"a": {0, 1, 3}, "b": {2, 3, 4}}
    for bad in ("kitti", "kitti:x-3", "kitti:5-2", ":1-2"):
        with pytest.raises(ValueError, match="frame range"):
            parse_frame_spec(bad)
    with pytest.raises(ValueError, match="frame range"):
        protocol_config("paper", "small", rig_train_frames=("nope",))


def test_the_split_is_by_time_and_unnamed_rigs_are_test_only(rigs):
    train = RigPairIndex(rigs, "train", ("rig_a:0-1",))
    test = RigPairIndex(rigs, "test", ("rig_a:0-1",))
    assert [(p.sequence, p.frame, p.camera) for p in train.pairs] == [
        ("rig_a", "000", "front"), ("rig_a", "000", "left"), ("rig_a", "001", "front"), ("rig_a", "001", "left")]
    assert Counter(p.sequence for p in test.pairs) == {"rig_a": 4, "rig_b": 2}
    assert {p.frame for p in test.pairs if p.sequence == "rig_a"} == {"002", "003"}
    assert len(RigPairIndex(rigs, "all")) == 10
    assert len(RigPairIndex(rigs, "all", cameras=("left",))) == 4
    assert is_rig_data(rigs) and is_rig_data(rigs / "a") and not is_rig_data(rigs / "a" / "000")


def test_paper_protocol_on_a_rig_folder(rigs):
    cfg = protocol_config("paper", "small", focal_px=180.0, rig_train_frames=("rig_a:0-1",))
    ds = PairDataset(rigs, cfg, "test")
    assert len(ds) == 6
    it = ds[0]
    assert it["image"].shape == (3, 80, 256) and it["points"].shape == (8192, 3)
    assert it["sequence"] == "rig_a" and it["camera"] == "front"
    assert it["K"][0, 0].item() == pytest.approx(180.0, rel=1e-3)  # the focal-length scale: 300 px -> 180 px
    np.testing.assert_allclose(it["T_cam_lidar"].numpy(), T_REF)
    # the truth takes the cloud onto the image: the wall ahead (12 m along LiDAR x) lands in front of the camera
    T = it["T_cam_cloud"].numpy()
    p_cam = it["points"].numpy() @ T[:3, :3].T + T[:3, 3]
    assert it["y3d"].sum() > 100 and (p_cam[it["y3d"].numpy() > 0, 2] > 0).all()
    with pytest.raises(InputError, match="T_cam_lidar"):
        PairDataset(rigs, protocol_config("paper", "small", focal_px=180.0, rig_train_frames=()), "train")


def test_network_scale_follows_the_focal_length_and_covers_the_crop():
    cfg = protocol_config("paper", "small", focal_px=180.0)
    wide = PinholeCamera(1600, 900, np.array([[1266.0, 0, 800], [0, 1266.0, 450], [0, 0, 1]]))
    assert network_scale(wide, cfg) == pytest.approx(256 / 1600)  # 180 / 1266 would leave a 228 px wide image
    kitti = PinholeCamera(1242, 375, np.array([[721.5, 0, 609], [0, 721.5, 172], [0, 0, 1]]))
    assert network_scale(kitti, cfg) == pytest.approx(180 / 721.5)
    assert network_scale(kitti, protocol_config("paper", "small")) == 0.25  # focal_px 0: the fixed resize


def test_mixed_pairs_follow_the_ratio_and_show_every_pair(rigs, tmp_path):
    assert mix_length(90, 200, 0.5) == 400 and mix_length(300, 10, 0.25) == 400
    toy = write_toy_dataset(tmp_path / "toy", sequences=1, frames=3, seed=0, n_points=2000)
    cfg = protocol_config("paper", "small", num_points=1024, focal_px=180.0, train_sequences=(0,),
                          rig_train_frames=("rig_a:0-3", "rig_b:0-1"))
    synth, real = PairDataset(toy, cfg, "train"), PairDataset(rigs, cfg, "train")
    mix = MixedPairs(synth, real, 0.25)
    slots = [mix.locate(j) for j in range(len(mix))]
    assert len(mix) == 40 and sum(s for s, _ in slots) == 10  # a quarter of the slots are real
    assert {i for s, i in slots if s == 1} == set(range(len(real)))
    assert {i for s, i in slots if s == 0} == set(range(len(synth)))
    sources = {mix[j]["source"] for j in (0, 1, 2, 3)}
    assert sources == {"synthetic", "real"}
    with pytest.raises(ValueError, match="fraction"):
        MixedPairs(synth, real, 1.0)


def test_the_real_rigs_split_by_time_into_the_paper_protocol(real_rigs):
    cfg = protocol_config("paper", "small", focal_px=180.0)  # default split: nuScenes 0-29, KITTI raw 0-19 train
    train, test = RigPairIndex(real_rigs, "train", cfg.rig_train_frames), RigPairIndex(real_rigs, "test",
                                                                                      cfg.rig_train_frames)
    seen = Counter(p.sequence for p in train.pairs)
    assert seen == {"nuscenes_scene-0523": 30 * 6, "kitti_raw_2011_09_26": 20}
    held = Counter(p.sequence for p in test.pairs)
    assert held["opencalib_64beam"] == 4 and held["tri_dgp_scene_01"] == 9  # whole rigs never trained on
    train_frames = {(p.sequence, p.position) for p in train.pairs}
    assert all((p.sequence, p.position) not in train_frames for p in test.pairs)
    assert min(p.position for p in test.pairs if p.sequence == "kitti_raw_2011_09_26") == 20
    ds = PairDataset(real_rigs, cfg, "test")
    for i in (0, len(ds) - 1):  # KITTI raw and a TRI camera: the reference puts points onto the image
        it = ds[i]
        assert it["image"].shape == (3, 80, 256)
        assert it["y3d"].mean() > 0.05 and it["y2d"].mean() > 0.2
        T = it["T_cam_cloud"] @ it["T_cloud_lidar"]
        np.testing.assert_allclose(T.numpy(), it["T_cam_lidar"].numpy(), atol=1e-9)


def test_a_distorted_real_camera_is_undistorted_keeping_k(real_rigs):
    idx = RigPairIndex(real_rigs, "all", rigs=("opencalib_64beam",))
    pair = idx.pairs[0]
    assert pair.view.camera.is_distorted
    _, _, image, K_out, T = idx.load(0)
    np.testing.assert_allclose(K_out, pair.view.camera.K)
    raw = read_image(pair.image_path)
    assert image.shape == raw.shape and np.abs(image.astype(int) - raw.astype(int)).mean() > 1.0
    assert np.allclose(T, pair.view.T_cam_lidar) and not np.allclose(T, T_from_xyz_rpy(np.zeros(3), np.zeros(3)))
