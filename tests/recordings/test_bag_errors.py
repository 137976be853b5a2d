"""Bad recordings: exit 2, one line naming the file and the problem, nothing written (calibrate --bag, frames)."""

from __future__ import annotations

from pathlib import Path

import pytest
from bag_builder import spec, write_bag

from calib_app.cli import main


def _run(capsys, argv: list[str]) -> tuple[int, str]:
    rc = main(argv)
    err = capsys.readouterr().err
    return rc, err


def _error_line(err: str) -> str:
    lines = [ln for ln in err.splitlines() if "error:" in ln]
    assert len(lines) == 1, err
    assert "Traceback" not in err
    return lines[0]


def _nothing_written(out_dir: Path) -> None:
    assert not out_dir.exists() or not any(out_dir.iterdir()), sorted(out_dir.rglob("*"))


def _both(tmp_path: Path, bag: Path, extra: list[str]) -> list[tuple[list[str], Path]]:
    out = tmp_path / "out"
    return [(["frames", "--bag", str(bag), "--out", str(out / "rig"), *extra], out),
            (["calibrate", "--bag", str(bag), "--init-from-tf", "--method", "edge", "--out",
              str(out / "calib.yaml"), *extra], out)]


def _check(capsys, tmp_path, bag, extra, *needles):
    for argv, out in _both(tmp_path, bag, extra):
        rc, err = _run(capsys, argv)
        assert rc == 2, err
        line = _error_line(err)
        assert str(bag) in line, line
        for n in needles:
            assert n in line, line
        _nothing_written(out)


def test_missing_topic_lists_the_topics(tmp_path, capsys, kitti_sample):
    bag = write_bag(tmp_path / "a.bag", kitti_sample, spec(version="ros1"))
    _check(capsys, tmp_path, bag, ["--lidar-topic", "/ouster/points"], "no topic /ouster/points",
           "/velodyne_points (PointCloud2)", "/camera/image_raw (Image)", "/tf_static (TFMessage)")


def test_several_candidate_topics_are_listed(tmp_path, capsys, kitti_sample):
    bag = write_bag(tmp_path / "b", kitti_sample, spec(extra_image_topic=True))
    _check(capsys, tmp_path, bag, [], "several image topics", "/camera/image_raw", "/camera2/image_raw",
           "--image-topic")


@pytest.mark.parametrize("version,storage", [("ros1", ""), ("ros2", "mcap"), ("ros2", "sqlite3")])
def test_truncated_bag(tmp_path, capsys, kitti_sample, version, storage):
    sp = spec(version=version, storage=storage or "sqlite3")
    bag = write_bag(tmp_path / ("t.bag" if version == "ros1" else "t"), kitti_sample, sp)
    data_file = bag if version == "ros1" else next(p for p in bag.iterdir() if p.suffix in (".mcap", ".db3"))
    data = data_file.read_bytes()
    data_file.write_bytes(data[: len(data) // 2])
    for argv, out in _both(tmp_path, bag, []):
        rc, err = _run(capsys, argv)
        assert rc == 2, err
        line = _error_line(err)
        assert str(bag) in line and ("truncated" in line or "damaged" in line), line
        _nothing_written(out)


def test_no_camera_info_and_no_intrinsics(tmp_path, capsys, kitti_sample):
    bag = write_bag(tmp_path / "c", kitti_sample, spec(camera_info=False, storage="mcap"))
    _check(capsys, tmp_path, bag, [], "no CameraInfo topic", "--intrinsics")


def test_no_image_within_the_tolerance(tmp_path, capsys, kitti_sample):
    bag = write_bag(tmp_path / "d", kitti_sample, spec(image_delay_s=0.5))  # images 0.51 s after their scans
    _check(capsys, tmp_path, bag, [], "no image within 50 ms of any scan", "closest: 310.0 ms")


def test_the_tolerance_is_an_option(tmp_path, capsys, kitti_sample):
    bag = write_bag(tmp_path / "e", kitti_sample, spec(image_delay_s=0.5))
    rc, err = _run(capsys, ["frames", "--bag", str(bag), "--tolerance-ms", "400", "--out", str(tmp_path / "rig")])
    assert rc == 0, err
    assert "310.0  picked" in err  # image 0 is 0.51 s after scan 0, 310 ms after scan 2 (the last)
    assert "picked 1 of 3 images" in err and "skipped 2 image(s): no scan within 400 ms" in err


def test_unknown_image_encoding(tmp_path, capsys, kitti_sample):
    bag = write_bag(tmp_path / "f", kitti_sample, spec(encoding="yuv422"))
    _check(capsys, tmp_path, bag, [], "image encoding 'yuv422' is not supported", "rgb8")


def test_not_a_bag(tmp_path, capsys):
    bag = tmp_path / "x.bag"
    bag.write_bytes(b"not a bag at all")
    _check(capsys, tmp_path, bag, [], "cannot read the recording")


def test_missing_recording(tmp_path, capsys):
    _check(capsys, tmp_path, tmp_path / "nope.mcap", [], "no such file")


def test_init_from_tf_without_the_transform(tmp_path, capsys, kitti_sample):
    bag = write_bag(tmp_path / "g.mcap", kitti_sample, spec(storage="mcap", tf_static=False))
    out = tmp_path / "out"
    rc, err = _run(capsys, ["calibrate", "--bag", str(bag), "--init-from-tf", "--out", str(out / "calib.yaml")])
    assert rc == 2
    line = _error_line(err)
    assert str(bag) in line and "no transform between 'velodyne' and 'camera_optical'" in line, line
    _nothing_written(out)
