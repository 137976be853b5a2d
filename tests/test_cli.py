"""The calib-app CLI: --help for every subcommand, reserved subcommands exit 2, and every bad input to
``calib-app overlay`` exits 2 with one line naming the file, no traceback, and no output written."""

from __future__ import annotations

import inspect
import subprocess
import sys
import textwrap
from pathlib import Path

import cv2
import numpy as np
import pytest

from calib_app.cli import COMMANDS, build_parser, main

REPO = Path(__file__).resolve().parents[1]
W, H = 64, 48
T_TEXT = "0 -1 0 0\n0 0 -1 0\n1 0 0 0\n0 0 0 1\n"  # LiDAR x forward -> camera z forward


def _camera_info(fx=50.0, fy=50.0, width=W, height=H) -> str:
    return textwrap.dedent(f"""\
        image_width: {width}
        image_height: {height}
        camera_matrix: {{rows: 3, cols: 3, data: [{fx}, 0, 31.5, 0, {fy}, 23.5, 0, 0, 1]}}
        distortion_model: plumb_bob
        distortion_coefficients: {{rows: 1, cols: 5, data: [-0.1, 0.01, 0, 0, 0]}}
        """)


@pytest.fixture
def inputs(tmp_path) -> dict[str, Path]:
    """A valid set of overlay inputs; tests break one of them."""
    rng = np.random.default_rng(0)
    pts = np.c_[rng.uniform(2, 20, 500), rng.uniform(-5, 5, 500), rng.uniform(-2, 2, 500), rng.uniform(0, 1, 500)]
    (tmp_path / "scan.bin").write_bytes(pts.astype("<f4").tobytes())
    cv2.imwrite(str(tmp_path / "image.png"), np.full((H, W, 3), 90, np.uint8))
    (tmp_path / "camera_info.yaml").write_text(_camera_info())
    (tmp_path / "T_cam_lidar.txt").write_text(T_TEXT)
    return {"cloud": tmp_path / "scan.bin", "image": tmp_path / "image.png",
            "intrinsics": tmp_path / "camera_info.yaml", "extrinsic": tmp_path / "T_cam_lidar.txt",
            "out": tmp_path / "out" / "overlay.png"}


def _argv(inputs: dict[str, Path], **extra: str) -> list[str]:
    argv = ["overlay"]
    for k in ("cloud", "image", "intrinsics", "extrinsic", "out"):
        argv += [f"--{k}", str(inputs[k])]
    for k, v in extra.items():
        argv += [f"--{k}", v]
    return argv


# ------------------------------------------------------------------------------------------------------ help, etc.
def test_top_level_help_lists_every_subcommand():
    r = subprocess.run([sys.executable, "-m", "calib_app", "--help"], capture_output=True, text=True, cwd=REPO,
                       timeout=120)
    assert r.returncode == 0
    for name in COMMANDS:
        assert name in r.stdout
    assert "T_cam_lidar" in r.stdout


@pytest.mark.parametrize("name", COMMANDS)
def test_every_subcommand_has_real_help(name, capsys):
    with pytest.raises(SystemExit) as e:
        main([name, "--help"])
    assert e.value.code == 0
    out = capsys.readouterr().out
    assert out.startswith(f"usage: calib-app {name}")
    module = __import__(f"calib_app.commands.{name}", fromlist=["HELP"])
    assert len(module.HELP) > 20 and module.DESCRIPTION.split()[0] in out


def test_no_command_prints_help_and_exits_2(capsys):
    assert main([]) == 2
    assert "usage: calib-app" in capsys.readouterr().out


def test_unknown_command_and_missing_arguments_exit_2(capsys):
    with pytest.raises(SystemExit) as e:
        main(["frobnicate"])
    assert e.value.code == 2
    with pytest.raises(SystemExit) as e:
        main(["overlay", "--cloud", "x.bin"])
    assert e.value.code == 2
    assert "required" in capsys.readouterr().err


def test_help_does_not_import_heavy_libraries():
    code = ("import sys; from calib_app.cli import build_parser; build_parser(); "
            "print(sorted(m for m in ('torch', 'open3d', 'viser', 'cv2', 'trimesh') if m in sys.modules))")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=REPO, timeout=120)
    assert r.returncode == 0 and r.stdout.strip() == "[]", r.stdout + r.stderr


def _reserved() -> list[str]:
    parser = build_parser()
    sub = next(a for a in parser._actions if a.dest == "command")
    return [n for n in COMMANDS if "not_built(" in inspect.getsource(sub.choices[n].get_default("_run"))]


def test_every_subcommand_is_built():
    """Every reserved subcommand has landed: none still answers "not built yet"."""
    assert _reserved() == []


# ------------------------------------------------------------------------------------------------------ overlay
def test_overlay_with_valid_inputs_writes_the_png(inputs, capsys):
    assert main(_argv(inputs)) == 0
    out = cv2.imread(str(inputs["out"]))
    assert out.shape == (H, W, 3) and (out != 90).any()
    assert "points in view" in capsys.readouterr().out
    assert main(_argv(inputs, color="intensity")) == 0
    assert [p.name for p in inputs["out"].parent.iterdir()] == ["overlay.png"]  # no temp file left


def test_overlay_notes_dropped_no_return_points_in_one_line(inputs):
    """NaN rows of an organised scan are dropped, not refused: the run succeeds and says how many, once."""
    pts = np.fromfile(inputs["cloud"], "<f4").reshape(-1, 4)
    pts[::10, :3] = np.nan
    pts.tofile(inputs["cloud"])
    r = subprocess.run([sys.executable, "-m", "calib_app", *_argv(inputs)], capture_output=True, text=True,
                       cwd=REPO, timeout=120)
    assert r.returncode == 0, r.stderr
    assert r.stderr.strip().splitlines() == [
        f"calib-app overlay: note: {inputs['cloud']}: dropped 50 of 500 points with no return (NaN/inf coordinates "
        "or at the sensor origin)"]
    assert inputs["out"].is_file()


def _nan_cloud(p: Path) -> None:
    p.write_bytes(np.array([[np.nan, 0, 0, 0.1], [np.nan, 1, 1, 0.2]], "<f4").tobytes())


def _inf_cloud(p: Path) -> None:
    p.write_bytes(np.array([[0, 0, 0, 0.1], [1, np.inf, 1, 0.2]], "<f4").tobytes())


def _resize_image(p: Path) -> None:
    cv2.imwrite(str(p), np.zeros((H + 2, W, 3), np.uint8))


def _opencv_fy_zero(p: Path) -> None:
    p.write_text("%YAML:1.0\n---\nimage_width: 64\nimage_height: 48\ncamera_matrix: !!opencv-matrix\n   rows: 3\n"
                 "   cols: 3\n   dt: d\n   data: [ 50., 0., 31.5, 0., 0., 23.5, 0., 0., 1. ]\n")


# (which input, how to break it, the message expected after "<that file>: ")
BAD_INPUTS = {
    "missing cloud": ("cloud", lambda p: p.unlink(), "no such file"),
    "missing image": ("image", lambda p: p.unlink(), "no such file"),
    "missing intrinsics": ("intrinsics", lambda p: p.unlink(), "no such file"),
    "missing extrinsic": ("extrinsic", lambda p: p.unlink(), "no such file"),
    "truncated bin": ("cloud", lambda p: p.write_bytes(p.read_bytes()[:-6]), "size 7994 bytes is not a multiple of 16"),
    "odd-sized bin": ("cloud", lambda p: p.write_bytes(b"\0" * 21), "size 21 bytes is not a multiple of 16"),
    "NaN points": ("cloud", _nan_cloud, "no valid points: all 2 are NaN/inf or at the sensor origin"),
    "inf points": ("cloud", _inf_cloud, "no valid points: all 2 are NaN/inf or at the sensor origin"),
    "empty cloud": ("cloud", lambda p: p.write_bytes(b""), "empty cloud"),
    "unreadable image": ("image", lambda p: p.write_bytes(b"\x89PNG broken"), "not a readable image"),
    "fx <= 0": ("intrinsics", lambda p: p.write_text(_camera_info(fx=0.0)), "fx and fy must be > 0"),
    "fy <= 0 (OpenCV)": ("intrinsics", _opencv_fy_zero, "fx and fy must be > 0"),
    "image size differs": ("image", _resize_image, "image is 64x50 but the intrinsics"),
    "declared size differs": ("intrinsics", lambda p: p.write_text(_camera_info(width=640, height=480)),
                              None),  # reported against the image, naming the intrinsics
    "non-rigid matrix": ("extrinsic", lambda p: p.write_text("2 0 0 0\n0 1 0 0\n0 0 1 0\n"),
                         "T_cam_lidar is not a rigid transform: |R^T R - I| = 3.00e+00"),
    "malformed YAML intrinsics": ("intrinsics", lambda p: p.write_text("camera_matrix: {rows: 3, data: [1, 2\n"),
                                  "malformed YAML"),
    "malformed YAML extrinsic": ("extrinsic", lambda p: p.write_text("T_cam_lidar: [[1, 0, 0, 0],\n  - x: ]\n"),
                                 "malformed YAML"),
}


@pytest.mark.parametrize("case", list(BAD_INPUTS))
def test_overlay_bad_input_exits_2_names_the_file_and_writes_nothing(inputs, capsys, case):
    which, breaks, problem = BAD_INPUTS[case]
    breaks(inputs[which])
    assert main(_argv(inputs)) == 2
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1, err
    if problem is None:  # the intrinsics declare 640x480, the image is 64x48
        assert err.startswith(f"calib-app overlay: error: {inputs['image']}: image is 64x48 but the intrinsics "
                              f"{inputs['intrinsics']} are for 640x480")
    else:
        assert err.startswith(f"calib-app overlay: error: {inputs[which]}: {problem}"), err
    assert not inputs["out"].exists() and not inputs["out"].parent.exists()


def test_bad_input_leaves_an_existing_output_untouched(inputs):
    inputs["out"].parent.mkdir()
    inputs["out"].write_bytes(b"previous overlay")
    _nan_cloud(inputs["cloud"])
    assert main(_argv(inputs)) == 2
    assert inputs["out"].read_bytes() == b"previous overlay"
    assert [p.name for p in inputs["out"].parent.iterdir()] == ["overlay.png"]


def test_other_overlay_input_errors(inputs, capsys):
    np.save(inputs["cloud"].with_suffix(".npy"), np.ones((5, 3), np.float32))
    inputs["cloud"] = inputs["cloud"].with_suffix(".npy")
    assert main(_argv(inputs, color="intensity")) == 2
    assert f"{inputs['cloud']}: the cloud has no intensity; use --color depth" in capsys.readouterr().err
    inputs["out"] = inputs["out"].with_suffix(".tif")
    assert main(_argv(inputs)) == 2
    assert "--out must end in .png or .jpg or .jpeg" in capsys.readouterr().err
    assert not inputs["out"].parent.exists()


def _garbage_pcd(inputs: dict[str, Path]) -> None:
    inputs["cloud"] = inputs["cloud"].with_suffix(".pcd")
    inputs["cloud"].write_text("not a point cloud\n")


SUBPROCESS_CASES = {**{k: BAD_INPUTS[k] for k in ("missing cloud", "NaN points", "malformed YAML extrinsic")},
                    "garbage pcd": ("cloud", None, "no points")}


@pytest.mark.parametrize("case", list(SUBPROCESS_CASES))
def test_overlay_bad_input_in_a_subprocess_is_one_line_without_traceback(inputs, case):
    which, breaks, problem = SUBPROCESS_CASES[case]
    if breaks is None:
        _garbage_pcd(inputs)
    else:
        breaks(inputs[which])
    r = subprocess.run([sys.executable, "-m", "calib_app", *_argv(inputs)], capture_output=True, text=True,
                       cwd=REPO, timeout=120)
    assert r.returncode == 2
    assert r.stdout == "" and len(r.stderr.strip().splitlines()) == 1, r.stdout + r.stderr
    assert r.stderr.startswith(f"calib-app overlay: error: {inputs[which]}: {problem}")
    assert not inputs["out"].exists()
