"""calib-app calibrate --rig: every camera of a rig folder in one call, one YAML (and snippets) per camera."""

from __future__ import annotations

import json

import numpy as np
import pytest
from rig_builder import small_rig, source_rig

from calib_app.cli import main
from calib_app.commands.calibrate_rig import output_paths, trace_path
from calib_app.geometry.metrics import rre_geodesic_deg, rte_m
from calib_app.geometry.se3 import euler_to_matrix, make_T
from calib_app.io.calibration import read_calibration

NUSCENES = "nuscenes_scene-0523"
CAMERAS = ("CAM_FRONT", "CAM_BACK")
# the start: each camera's reference moved by a small known offset (camera frame), about 0.5 deg and 4 cm
OFFSETS = {"CAM_FRONT": make_T(euler_to_matrix(np.radians([0.3, -0.25, 0.3])), np.array([0.03, -0.02, 0.02])),
           "CAM_BACK": make_T(euler_to_matrix(np.radians([-0.3, 0.3, 0.2])), np.array([-0.02, 0.02, 0.03]))}
FAST = ["--method", "edge", "--restarts", "0", "--frames", "2"]


@pytest.fixture
def rig(real_rigs, tmp_path):
    """Two cameras of three nuScenes frames (the rig drove between each scan and its images), each camera's stored
    extrinsic perturbed by OFFSETS."""
    return small_rig(real_rigs / NUSCENES, tmp_path / "rig", ("000", "020", "039"), CAMERAS, offsets=OFFSETS)


def _errors(T, T_ref):
    return float(rre_geodesic_deg(T, T_ref)), float(rte_m(T, T_ref))


def _one_line(err: str) -> str:
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    return lines[0]


@pytest.mark.slow
def test_two_cameras_in_one_call_end_no_farther_than_their_start(real_rigs, rig, tmp_path, capsys):
    out = tmp_path / "out"
    rc = main(["calibrate", "--rig", str(rig), "--init-from-tf", *FAST, "--out", str(out), "--json"])
    captured = capsys.readouterr()
    assert rc == 0, captured.err
    assert sorted(p.name for p in out.iterdir()) == sorted(f"{c}{s}" for c in CAMERAS
                                                           for s in (".yaml", ".urdf", ".launch.py"))
    entries = json.loads(captured.out)
    assert [e["camera"] for e in entries] == list(CAMERAS)
    assert "[1/2] CAM_FRONT: picked 2 of 3 frames (000, 039); 2 moved" in captured.err
    ref = source_rig(real_rigs / NUSCENES).frames[0].views
    for cam in CAMERAS:
        calib = read_calibration(out / f"{cam}.yaml")
        T_ref = ref[cam].static_T_cam_lidar
        T_start = np.asarray(calib.provenance["T_start"])
        np.testing.assert_allclose(T_start, OFFSETS[cam] @ T_ref, atol=1e-7)  # the perturbed stored extrinsic
        start_deg, start_m = _errors(T_start, T_ref)
        deg, m = _errors(calib.T_cam_lidar, T_ref)
        assert start_deg > 0.4 and start_m > 0.03
        assert deg <= start_deg + 0.05 and m <= start_m + 0.005, (cam, deg, m, start_deg, start_m)
        inputs = calib.provenance["inputs"]
        assert inputs["camera"] == cam and inputs["recording_kind"] == "rig"
        assert inputs["init"] == "rig folder static_T_cam_lidar"
        assert [f["name"] for f in inputs["frames"]] == ["000", "039"]
        assert all(f["moved_to_image_time"] for f in inputs["frames"])
        assert (calib.lidar_frame, calib.camera_frame) == ("lidar", cam)
    assert not any(p.name.startswith(".") for p in tmp_path.rglob("*"))  # the frames' temporary folders are gone


@pytest.mark.slow
def test_one_camera_writes_the_yaml_named_and_a_failed_camera_does_not_stop_the_others(rig, tmp_path, capsys):
    out = tmp_path / "one" / "front.yaml"
    rc = main(["calibrate", "--rig", str(rig), "--camera", "CAM_FRONT", "--init-from-tf", *FAST, "--out", str(out)])
    captured = capsys.readouterr()
    assert rc == 0, captured.err
    assert sorted(p.name for p in out.parent.iterdir()) == ["front.launch.py", "front.urdf", "front.yaml"]
    assert captured.out.startswith(f"wrote {out}: ")

    (rig / "039" / "CAM_FRONT" / "image.jpg").write_bytes(b"not a jpeg")  # read only when CAM_FRONT's turn comes
    rc = main(["calibrate", "--rig", str(rig), "--init-from-tf", *FAST, "--out", str(tmp_path / "both")])
    captured = capsys.readouterr()
    assert rc == 1
    assert "calib-app calibrate: CAM_FRONT: error: " in captured.err and "image.jpg" in captured.err
    assert captured.err.strip().splitlines()[-1] == "calib-app calibrate: failed for CAM_FRONT (1 other camera written)"
    assert sorted(p.name for p in (tmp_path / "both").iterdir()) == ["CAM_BACK.launch.py", "CAM_BACK.urdf",
                                                                     "CAM_BACK.yaml"]
    assert "CAM_BACK: wrote " in captured.out


@pytest.mark.parametrize("extra,expected", [
    (["--camera", "CAM_SIDE"], "--camera 'CAM_SIDE': no such camera in the rig (cameras: CAM_FRONT, CAM_BACK)"),
    (["--init", "guess.yaml"], "--init is one start and the rig has 2 cameras"),
    (["--out-yaml"], "--out with 2 cameras is a folder"),
    (["--frames", "0"], "--frames must be >= 1, got 0"),
    (["--cloud", "a.bin", "--image", "a.png"], "drop --cloud/--image/--intrinsics"),
    (["--bag", "x.bag"], "give either --rig or a recording"),
    (["--camera", "CAM_FRONT", "--init", "missing.yaml"], "missing.yaml"),
    (["--method", "learned"], "several frames are scored by the edge scorer only"),
    (["--restarts", "1"], "--restarts"),
    (["--trace", "t.json"], "--trace must end in .npz"),
])
def test_bad_inputs_exit_2_with_one_line_and_write_nothing(rig, tmp_path, capsys, extra, expected):
    out = tmp_path / "out"
    if extra == ["--out-yaml"]:
        out, extra = tmp_path / "out" / "calib.yaml", []
    start = [] if "--init" in extra else ["--init-from-tf"]
    rc = main(["calibrate", "--rig", str(rig), *start, *FAST, *extra, "--out", str(out)])
    line = _one_line(capsys.readouterr().err)
    assert rc == 2 and line.startswith("calib-app calibrate: error: ") and expected in line, line
    assert not (tmp_path / "out").exists()


def test_missing_rig_unwritable_out_and_no_stored_extrinsic_exit_2(rig, tmp_path, capsys):
    rc = main(["calibrate", "--rig", str(tmp_path / "nope"), "--out", str(tmp_path / "o")])
    assert rc == 2 and "nope: no such folder" in _one_line(capsys.readouterr().err)

    (tmp_path / "file").write_text("x")
    rc = main(["calibrate", "--rig", str(rig), "--init-from-tf", "--out", str(tmp_path / "file")])
    assert rc == 2 and "--out exists and is not a folder" in _one_line(capsys.readouterr().err)
    rc = main(["calibrate", "--rig", str(rig), "--init-from-tf", "--out", str(tmp_path / "file" / "sub")])
    assert rc == 2 and "is a file, not a folder" in _one_line(capsys.readouterr().err)

    for frame in ("000", "020", "039"):
        for name in ("meta.yaml", "T_cam_lidar.txt"):
            (rig / frame / "CAM_BACK" / name).unlink()
    rc = main(["calibrate", "--rig", str(rig), "--init-from-tf", "--frames", "3", "--out", str(tmp_path / "o")])
    line = _one_line(capsys.readouterr().err)
    assert rc == 2 and "--init-from-tf: camera CAM_BACK has no stored extrinsic" in line, line
    assert not (tmp_path / "o").exists()


def test_a_recording_takes_one_camera_name(tmp_path, capsys):
    rc = main(["calibrate", "--nuscenes", str(tmp_path), "--scene", "scene-0001", "--camera", "CAM_FRONT",
               "CAM_BACK", "--out", str(tmp_path / "c.yaml")])
    line = _one_line(capsys.readouterr().err)
    assert rc == 2 and "--camera: a recording has one camera; give one name, got 2" in line


def test_output_paths_and_trace_names(tmp_path):
    assert output_paths(tmp_path / "c.yaml", ("A",)) == {"A": tmp_path / "c.yaml"}
    assert output_paths(tmp_path / "o", ("A", "B")) == {"A": tmp_path / "o" / "A.yaml", "B": tmp_path / "o" / "B.yaml"}
    assert output_paths(tmp_path / "o", ("A",)) == {"A": tmp_path / "o" / "A.yaml"}
    assert trace_path("run/t.npz", "A", True) == "run/t.A.npz" and trace_path("run/t.npz", "A", False) == "run/t.npz"
    assert trace_path(None, "A", True) is None
    assert not (tmp_path / "o").exists()  # checked, not created
