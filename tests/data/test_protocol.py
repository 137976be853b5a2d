"""The KITTI-layout index and the paper / calib protocols."""

import numpy as np
import pytest
import torch

from calib_app.data import KittiOdometryIndex, PairDataset, ProtocolConfig, make_dataset, protocol_config
from calib_app.data.kitti import write_toy_dataset
from calib_app.data.protocol import labels, paper_transform, resize_crop, sample_fixed
from calib_app.errors import InputError
from calib_app.geometry.camera import PinholeCamera
from calib_app.geometry.se3 import invert, matrix_to_euler


@pytest.fixture(scope="module")
def toy(tmp_path_factory):
    return write_toy_dataset(tmp_path_factory.mktemp("toy"), sequences=2, frames=2, seed=0)


SPLIT = dict(train_sequences=(0,), test_sequences=(1,))


def test_index_pairs_both_colour_cameras(toy):
    idx = KittiOdometryIndex(toy)
    assert idx.sequences == ["00", "01"]
    assert len(idx) == 2 * 2 * 2  # sequences x frames x cameras
    assert {p.camera for p in idx.pairs} == {2, 3}
    assert idx.frames(1) == ["000000", "000001"]
    assert len(KittiOdometryIndex(toy, sequences=(1,), cameras=(2,))) == 2
    pts, inten, img, K, T = idx.load(0)
    assert pts.shape[1] == 3 and img.ndim == 3 and K.shape == (3, 3) and T.shape == (4, 4)
    c2, c3 = idx.calib(idx.pairs[0]), idx.calib(idx.pairs[1])
    assert abs(c2.T_cam_lidar[0, 3] - c3.T_cam_lidar[0, 3]) > 0.4  # the stereo baseline
    with pytest.raises(InputError, match="sequences/"):
        KittiOdometryIndex(toy / "sequences")


def test_paper_sample_shapes_and_labels(toy):
    ds = make_dataset(toy, "paper", "small", split="test", **SPLIT)
    assert len(ds) == 4
    s = ds[0]
    n = 8192
    assert s["image"].shape == (3, 80, 256) and s["image"].dtype == torch.float32
    assert 0.0 <= float(s["image"].min()) and float(s["image"].max()) <= 1.0
    assert s["points"].shape == (n, 3) and s["y3d"].shape == (n,) and s["uv_feat"].shape == (n, 2)
    assert s["y2d"].shape == (20, 64)
    assert torch.equal(s["T_cam_cloud_init"], torch.eye(4, dtype=torch.float64))
    # labels agree with projecting the cloud through the ground truth
    T = s["T_cam_cloud"].numpy()
    p_cam = s["points"].numpy().astype(np.float64) @ T[:3, :3].T + T[:3, 3]
    cam = PinholeCamera(256, 80, s["K"].numpy())
    assert np.array_equal(cam.in_frustum(p_cam, 0.1), s["y3d"].numpy() > 0.5)
    assert s["y3d"].sum() > 100
    inside = s["y3d"].numpy() > 0.5
    uv = s["uv_feat"].numpy()[inside]
    px = np.floor(uv + 0.5).astype(int)
    assert np.all(s["y2d"].numpy()[px[:, 1], px[:, 0]] == 1.0)
    assert s["y2d"].sum() == len({(a, b) for a, b in px})
    assert np.allclose(s["K_feat"].numpy(), cam.scaled(0.25).K)


def test_paper_transform_is_rotation_about_camera_y_with_ty_zero(toy):
    rng = np.random.default_rng(3)
    angles = []
    for _ in range(50):
        T = paper_transform(rng)
        R = T[:3, :3]
        assert np.allclose(R[1], [0, 1, 0]) and np.allclose(R[:, 1], [0, 1, 0])
        assert T[1, 3] == 0.0 and abs(T[0, 3]) <= 10 and abs(T[2, 3]) <= 10
        angles.append(np.arctan2(R[0, 2], R[0, 0]))
    assert np.ptp(angles) > np.radians(300)  # the full circle
    ds = make_dataset(toy, "paper", "small", split="test", **SPLIT)
    for i in range(len(ds)):
        s = ds[i]
        # T_rand = T_cloud_cam = T_cloud_lidar @ inv(T_cam_lidar) is such a transform, and the truth its inverse
        T_rand = s["T_cloud_lidar"].numpy() @ invert(s["T_cam_lidar"].numpy())
        assert np.allclose(T_rand[1], [0, 1, 0, 0], atol=1e-9)
        assert np.allclose(invert(s["T_cam_cloud"].numpy()), T_rand, atol=1e-9)


def test_test_transforms_fixed_by_seed_train_random(toy):
    a = make_dataset(toy, "paper", "small", split="test", **SPLIT)
    b = make_dataset(toy, "paper", "small", split="test", **SPLIT)
    c = make_dataset(toy, "paper", "small", split="test", seed=5, **SPLIT)
    assert torch.equal(a[1]["T_cam_cloud"], b[1]["T_cam_cloud"])
    assert torch.equal(a[1]["points"], b[1]["points"])
    assert not torch.equal(a[1]["T_cam_cloud"], c[1]["T_cam_cloud"])
    tr = make_dataset(toy, "paper", "small", split="train", **SPLIT)
    assert not torch.equal(tr[0]["T_cam_cloud"], tr[0]["T_cam_cloud"])


def test_calib_protocol_perturbation_within_bounds(toy):
    ds = make_dataset(toy, "calib", "small", split="all", calib_rotation_deg=10.0, calib_translation_m=0.5)
    for i in range(len(ds)):
        s = ds[i]
        T_delta = invert(s["T_cam_cloud"].numpy())  # T_cam_lidar_init = T_delta @ T_cam_lidar
        rpy = np.degrees(matrix_to_euler(T_delta[:3, :3]))
        assert np.all(np.abs(rpy) <= 10.0 + 1e-9) and np.all(np.abs(T_delta[:3, 3]) <= 0.5 + 1e-9)
        assert np.allclose(s["T_cloud_lidar"].numpy(), T_delta @ s["T_cam_lidar"].numpy())
        assert s["y3d"].sum() > 100


def test_resize_crop_keeps_projection_on_the_same_content():
    K = np.array([[500.0, 0, 511.5], [0, 500.0, 159.5], [0, 0, 1]])
    cam = PinholeCamera(1024, 320, K)
    p = np.array([[1.3, -0.4, 6.0]])
    (u, v), _ = cam.project(p)[0][0], None
    img = np.zeros((320, 1024, 3), np.uint8)
    img[int(round(v)) - 6:int(round(v)) + 7, int(round(u)) - 6:int(round(u)) + 7] = 255
    for offset in (None, (30, 0), (0, 0)):
        out, cam2 = resize_crop(img, cam, 0.25, (80, 224), offset)
        assert out.shape == (80, 224, 3) and (cam2.width, cam2.height) == (224, 80)
        (u2, v2) = cam2.project(p)[0][0]
        assert out[int(round(v2)), int(round(u2))].min() > 200
        assert out[int(round(v2)) + 8, int(round(u2))].max() == 0
    with pytest.raises(ValueError, match="crop offset"):
        resize_crop(img, cam, 0.25, (80, 224), (30, 5))
    with pytest.raises(ValueError, match="smaller than the crop"):
        resize_crop(img, cam, 0.1, (80, 256), None)


def test_sampling_labels_and_config_checks():
    rng = np.random.default_rng(0)
    assert len(set(sample_fixed(100, 50, rng).tolist())) == 50
    rep = sample_fixed(10, 25, rng)
    assert len(rep) == 25 and set(rep.tolist()) == set(range(10))
    cam = PinholeCamera(16, 8, np.array([[8.0, 0, 7.5], [0, 8.0, 3.5], [0, 0, 1]]))
    lab = labels(np.array([[0.0, 0.0, 2.0], [0.0, 0.0, -2.0], [100.0, 0, 1.0]]), cam, 4, 0.1)
    assert lab["y3d"].tolist() == [1.0, 0.0, 0.0] and lab["y2d"].sum() == 1
    assert lab["uv_feat"][1].tolist() == [-1.0, -1.0]
    with pytest.raises(ValueError, match="protocol"):
        ProtocolConfig(protocol="nope")
    with pytest.raises(ValueError, match="multiple of 16"):
        protocol_config("paper", "small", crop=(81, 256))
    with pytest.raises(InputError, match="unknown key"):
        ProtocolConfig.from_dict({"num_pointz": 3})


def test_missing_split_and_too_small_images(toy, tmp_path):
    with pytest.raises(InputError, match="no .* frames"):
        PairDataset(toy, protocol_config("paper", "small", train_sequences=(7,)), "train")
    ds = make_dataset(toy, "paper", "paper", split="all")  # 1024x320 * 0.5 = 512x160: fits exactly
    assert ds[0]["image"].shape == (3, 160, 512)
    with pytest.raises(InputError, match="smaller than"):
        make_dataset(toy, "paper", "paper", split="all", resize=0.3)[0]


def test_cache_gives_the_same_items(toy):
    a = make_dataset(toy, "paper", "small", split="test", **SPLIT)
    b = PairDataset(toy, a.cfg, "test", cache=True)
    for _ in range(2):
        assert torch.equal(a[2]["points"], b[2]["points"]) and torch.equal(a[2]["image"], b[2]["image"])
    assert 2 in b.cache
