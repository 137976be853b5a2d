"""KITTI calib files: object, odometry and raw layouts, camera 2's true extrinsic (P2's baseline offset included),
the writer."""

from __future__ import annotations

import numpy as np
import pytest
from kitti_data import write_raw_calib

from calib_app.errors import InputError
from calib_app.geometry.se3 import T_from_xyz_rpy, apply, rot_x, rot_y
from calib_app.io.kitti import (
    format_kitti_line,
    kitti_raw_kind,
    read_kitti_calib,
    read_kitti_raw,
    write_kitti_odometry_calib,
)

K = np.array([[721.5, 0.0, 609.6], [0.0, 721.5, 172.9], [0.0, 0.0, 1.0]])
# Camera i of KITTI's rig sits at t_i in the rectified camera-0 frame: P_i = K [I | t_i].
T_I = {0: [0.0, 0.0, 0.0], 1: [-0.537, 0.0, 0.0], 2: [0.0599, -0.0003, 0.0027], 3: [-0.4731, 0.0024, 0.0037]}
R_VELO_TO_CAM = np.array([[0.0, -1.0, 0.0], [0.0, 0.0, -1.0], [1.0, 0.0, 0.0]])  # x fwd,y left,z up -> x r,y d,z f


def _P(i: int) -> np.ndarray:
    return K @ np.c_[np.eye(3), T_I[i]]


def _tr() -> np.ndarray:
    return np.c_[rot_y(0.004) @ R_VELO_TO_CAM, [-0.004, -0.076, -0.272]]  # (3, 4)


def _r0() -> np.ndarray:
    return rot_x(0.006) @ rot_y(-0.009)


def _fmt(key: str, M: np.ndarray) -> str:
    return key + ": " + " ".join(f"{v:.12e}" for v in np.asarray(M).reshape(-1))


def _write_object(path, r0=None, tr=None, extra=""):
    lines = [_fmt(f"P{i}", _P(i)) for i in range(4)]
    lines += [_fmt("R0_rect", _r0() if r0 is None else r0), _fmt("Tr_velo_to_cam", _tr() if tr is None else tr),
              _fmt("Tr_imu_to_velo", np.c_[np.eye(3), [-0.8, 0.3, -0.8]])]
    path.write_text("\n".join(lines) + "\n" + extra)
    return path


def test_object_layout_matches_hand_computation(tmp_path):
    c = read_kitti_calib(_write_object(tmp_path / "000000.txt"))
    assert c.layout == "object" and c.camera == 2
    assert np.allclose(c.K, K)
    R0_4 = np.eye(4)
    R0_4[:3, :3] = _r0()
    Tr_4 = np.vstack([_tr(), [0, 0, 0, 1]])
    offset = np.eye(4)
    offset[:3, 3] = T_I[2]
    assert np.allclose(c.T_rect0_lidar, R0_4 @ Tr_4, atol=1e-12)
    assert np.allclose(c.T_cam_lidar, offset @ R0_4 @ Tr_4, atol=1e-12)


def test_object_layout_point_by_hand(tmp_path):
    """With R0 = I and Tr = the axis swap plus t, a point ahead of the LiDAR lands ahead of camera 2, by hand."""
    tr = np.c_[R_VELO_TO_CAM, [0.1, -0.2, 0.3]]
    c = read_kitti_calib(_write_object(tmp_path / "c.txt", r0=np.eye(3), tr=tr))
    p = apply(c.T_cam_lidar, np.array([[10.0, 1.0, 2.0]]))[0]
    # velo (10, 1, 2) -> cam0 (-1, -2, 10) + (0.1, -0.2, 0.3) -> cam2 + (0.0599, -0.0003, 0.0027)
    assert np.allclose(p, [-1 + 0.1 + 0.0599, -2 - 0.2 - 0.0003, 10 + 0.3 + 0.0027], atol=1e-12)


@pytest.mark.parametrize("camera", [0, 1, 2, 3])
def test_projection_equals_kitti_devkit_formula(tmp_path, rng, camera):
    """KITTI projects with P_i @ R0_rect @ Tr_velo_to_cam; K @ T_cam_lidar must give the same pixels."""
    c = read_kitti_calib(_write_object(tmp_path / "c.txt"), camera=camera)
    pts = np.c_[rng.uniform(5, 60, 50), rng.uniform(-10, 10, 50), rng.uniform(-2, 2, 50)]
    X = np.c_[pts, np.ones(50)].T  # (4, N)
    R0_4 = np.eye(4)
    R0_4[:3, :3] = _r0()
    devkit = _P(camera) @ R0_4 @ np.vstack([_tr(), [0, 0, 0, 1]]) @ X  # (3, N)
    devkit = (devkit[:2] / devkit[2]).T
    p_cam = apply(c.T_cam_lidar, pts)
    ours = (p_cam @ c.K.T)[:, :2] / p_cam[:, 2:3]
    assert np.abs(ours - devkit).max() < 1e-9
    assert np.allclose(c.T_cam_lidar[:3, :3], c.T_rect0_lidar[:3, :3])  # cameras differ by a translation only


def test_odometry_layout(tmp_path, rng):
    Tr = T_from_xyz_rpy([0.05, -0.07, -0.12], [-1.57, 0.01, -1.56])
    path = write_kitti_odometry_calib(tmp_path / "calib.txt", {f"P{i}": _P(i) for i in range(4)}, Tr)
    lines = path.read_text().splitlines()
    assert [ln.split(":")[0] for ln in lines] == ["P0", "P1", "P2", "P3", "Tr"]
    assert lines[4] == _fmt("Tr", Tr[:3])  # exactly KITTI's %.12e format, 12 numbers
    c = read_kitti_calib(path)
    assert c.layout == "odometry"
    offset = np.eye(4)
    offset[:3, 3] = T_I[2]
    assert np.allclose(c.T_rect0_lidar, Tr, atol=1e-11)
    assert np.allclose(c.T_cam_lidar, offset @ Tr, atol=1e-11)
    assert np.allclose(read_kitti_calib(path, camera=0).T_cam_lidar, Tr, atol=1e-11)


def test_real_object_calib_projects_like_the_devkit(kitti_frame):
    text = kitti_frame.calib.read_text()
    vals = {ln.split(":")[0]: np.array(ln.split()[1:], float) for ln in text.splitlines() if ln.strip()}
    c = read_kitti_calib(kitti_frame.calib)
    assert c.layout == "object" and np.allclose(c.P["P2"], vals["P2"].reshape(3, 4))
    R0_4 = np.eye(4)
    R0_4[:3, :3] = vals["R0_rect"].reshape(3, 3)
    Tr_4 = np.vstack([vals["Tr_velo_to_cam"].reshape(3, 4), [0, 0, 0, 1]])
    pts = np.array([[10.0, 0.5, -1.0], [30.0, -4.0, 0.5], [6.0, 2.0, -1.6]])
    devkit = vals["P2"].reshape(3, 4) @ R0_4 @ Tr_4 @ np.c_[pts, np.ones(3)].T
    p_cam = apply(c.T_cam_lidar, pts)
    assert np.abs((p_cam @ c.K.T)[:, :2] / p_cam[:, 2:3] - (devkit[:2] / devkit[2]).T).max() < 1e-9
    assert 0.05 < np.linalg.norm(c.T_cam_lidar[:3, 3] - c.T_rect0_lidar[:3, 3]) < 0.07  # P2's ~6 cm baseline


def test_tracking_key_names_are_accepted(tmp_path):
    text = _write_object(tmp_path / "a.txt").read_text()
    (tmp_path / "b.txt").write_text(text.replace("R0_rect:", "R_rect:").replace("Tr_velo_to_cam:", "Tr_velo_cam:"))
    a, b = read_kitti_calib(tmp_path / "a.txt"), read_kitti_calib(tmp_path / "b.txt")
    assert np.allclose(a.T_cam_lidar, b.T_cam_lidar)


@pytest.mark.parametrize("mutate,match", [
    (lambda t: t.replace("R0_rect:", "R0_rectX:"), "no R0_rect"),
    (lambda t: "\n".join(ln for ln in t.splitlines() if not ln.startswith("P2")), "no P2"),
    (lambda t: t.replace("Tr_velo_to_cam: ", "Tr_velo_to_cam: 1.0 "), "Tr_velo_to_cam has 13 numbers"),
    (lambda t: t.replace("P2: 7.215", "P2: abc"), "not a number"),
    (lambda t: t + "this line has no colon\n", "not 'KEY: numbers'"),
    (lambda t: t.replace("Tr_velo_to_cam:", "Foo:"), "not a KITTI calib file"),
])
def test_malformed_calib_files(tmp_path, mutate, match):
    path = tmp_path / "bad.txt"
    path.write_text(mutate(_write_object(tmp_path / "good.txt").read_text()))
    with pytest.raises(InputError, match=match) as e:
        read_kitti_calib(path)
    assert str(e.value).startswith(str(path))


def test_non_rigid_tr_and_bad_focal(tmp_path):
    with pytest.raises(InputError, match="not a rigid transform"):
        read_kitti_calib(_write_object(tmp_path / "a.txt", tr=np.c_[2 * R_VELO_TO_CAM, np.zeros(3)]))
    text = _write_object(tmp_path / "b.txt").read_text().replace("P2: 7.215", "P2: -7.215")
    (tmp_path / "b.txt").write_text(text)
    with pytest.raises(InputError, match="fx or fy <= 0"):
        read_kitti_calib(tmp_path / "b.txt")
    with pytest.raises(InputError, match="no such file"):
        read_kitti_calib(tmp_path / "missing.txt")


def test_format_line_and_writer_validation(tmp_path):
    T = T_from_xyz_rpy([1, 2, 3], [0.1, 0.2, 0.3])
    line = format_kitti_line("Tr_velo_to_cam", T)
    assert line.startswith("Tr_velo_to_cam: ") and len(line.split()) == 13
    assert np.allclose(np.array(line.split()[1:], float).reshape(3, 4), T[:3], atol=1e-12)
    with pytest.raises(ValueError, match="P must map"):
        write_kitti_odometry_calib(tmp_path / "x.txt", {"P9": _P(0)}, T)
    with pytest.raises(ValueError, match=r"\(3, 4\)"):
        write_kitti_odometry_calib(tmp_path / "x.txt", {"P0": np.eye(3)}, T)
    assert not (tmp_path / "x.txt").exists()


# -------------------------------------------------------------------------------------------------- raw recordings
def test_raw_recording_gives_the_object_layouts_extrinsic_from_either_file(tmp_path):
    obj = read_kitti_calib(_write_object(tmp_path / "000000.txt"))
    folder = write_raw_calib(tmp_path / "2011_09_26", (tmp_path / "000000.txt").read_text())
    for name in ("calib_velo_to_cam.txt", "calib_cam_to_cam.txt"):
        raw = read_kitti_raw(folder / name)
        assert raw.layout == "raw" and raw.camera == 2 and raw.size == (1242, 375)
        assert np.allclose(raw.K, K, atol=1e-12)
        assert np.allclose(raw.T_cam_lidar, obj.T_cam_lidar, atol=1e-12)
        assert np.allclose(raw.T_rect0_lidar, obj.T_rect0_lidar, atol=1e-12)
    assert np.allclose(read_kitti_raw(folder / "calib_velo_to_cam.txt", camera=3).T_cam_lidar,
                       read_kitti_calib(tmp_path / "000000.txt", camera=3).T_cam_lidar, atol=1e-12)


def test_real_frame_through_the_raw_layout_projects_like_the_devkit(kitti_frame, tmp_path):
    """The devkit's raw formula, P_rect_02 @ R_rect_00 @ [R | T], on the real frame's numbers."""
    folder = write_raw_calib(tmp_path / "rec", kitti_frame.calib.read_text())
    raw = read_kitti_raw(folder / "calib_velo_to_cam.txt")
    cams = {ln.split(":")[0]: ln.split()[1:] for ln in (folder / "calib_cam_to_cam.txt").read_text().splitlines()}
    velo = {ln.split(":")[0]: ln.split()[1:] for ln in (folder / "calib_velo_to_cam.txt").read_text().splitlines()}
    R0_4 = np.eye(4)
    R0_4[:3, :3] = np.array(cams["R_rect_00"], float).reshape(3, 3)
    RT = np.eye(4)
    RT[:3, :3], RT[:3, 3] = np.array(velo["R"], float).reshape(3, 3), np.array(velo["T"], float)
    pts = np.array([[10.0, 0.5, -1.0], [30.0, -4.0, 0.5], [6.0, 2.0, -1.6]])
    devkit = np.array(cams["P_rect_02"], float).reshape(3, 4) @ R0_4 @ RT @ np.c_[pts, np.ones(3)].T
    p_cam = apply(raw.T_cam_lidar, pts)
    assert np.abs((p_cam @ raw.K.T)[:, :2] / p_cam[:, 2:3] - (devkit[:2] / devkit[2]).T).max() < 1e-9


def test_raw_recording_errors(tmp_path):
    text = _write_object(tmp_path / "o.txt").read_text()
    lone = write_raw_calib(tmp_path / "lone", text, cams=False)
    with pytest.raises(InputError, match="needs calib_cam_to_cam.txt beside it") as e:
        read_kitti_raw(lone / "calib_velo_to_cam.txt")
    assert str(e.value).startswith(str(lone / "calib_velo_to_cam.txt"))
    cams_only = write_raw_calib(tmp_path / "cams", text, velo=False)
    with pytest.raises(InputError, match="calib_velo_to_cam.txt, not found"):
        read_kitti_raw(cams_only / "calib_cam_to_cam.txt")
    assert read_kitti_raw(cams_only / "calib_cam_to_cam.txt", need_extrinsic=False).size == (1242, 375)
    bad = write_raw_calib(tmp_path / "bad", text)
    (bad / "calib_cam_to_cam.txt").write_text((bad / "calib_cam_to_cam.txt").read_text().replace("P_rect_02", "Px"))
    with pytest.raises(InputError, match="no P_rect_02"):
        read_kitti_raw(bad / "calib_velo_to_cam.txt")
    bent = write_raw_calib(tmp_path / "bent", text)
    velo = (bent / "calib_velo_to_cam.txt").read_text().splitlines()
    velo[1] = _fmt("R", 2 * np.eye(3))
    (bent / "calib_velo_to_cam.txt").write_text("\n".join(velo) + "\n")
    with pytest.raises(InputError, match="R is not a rotation"):
        read_kitti_raw(bent / "calib_cam_to_cam.txt")
    tilted = write_raw_calib(tmp_path / "tilted", text)
    cams = (tilted / "calib_cam_to_cam.txt").read_text().splitlines()
    cams = [_fmt("R_rect_00", 3 * np.eye(3)) if ln.startswith("R_rect_00:") else ln for ln in cams]
    (tilted / "calib_cam_to_cam.txt").write_text("\n".join(cams) + "\n")
    with pytest.raises(InputError, match="R_rect_00 is not a rotation"):
        read_kitti_raw(tilted / "calib_velo_to_cam.txt")


def test_raw_kind_is_not_fooled_by_yaml_with_r_and_t(tmp_path):
    assert kitti_raw_kind("R: [1, 0, 0, 0, 1, 0, 0, 0, 1]\nT: [0, 0, 0]\n") is None
    assert kitti_raw_kind(_write_object(tmp_path / "o.txt").read_text()) is None
    text = (write_raw_calib(tmp_path / "r", (tmp_path / "o.txt").read_text()) / "calib_velo_to_cam.txt").read_text()
    assert kitti_raw_kind(text) == "velo_to_cam"
