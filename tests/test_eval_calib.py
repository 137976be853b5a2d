"""calib_app.eval_calib and ``calib-app eval --protocol calib`` on frames with a reference: the seeded starts, the
windows, the runs (calibrate's own function), the tables and files, the scan changes, the sources (toy rig folders
with motion, KITTI object frames, the real rigs) and bad inputs (exit 2)."""

from __future__ import annotations

import csv
import json
import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent / "edges"))
from edge_toy import toy_frame, write_toy_rig

import calib_app.eval_calib as ec
from calib_app.cli import main
from calib_app.errors import InputError
from calib_app.eval_calib import (
    BenchConfig,
    BenchItem,
    BenchSource,
    bench_sources,
    camera_axis_errors,
    every_kth_ring,
    firing_order,
    format_spread,
    format_tables,
    parse_levels,
    plan_runs,
    run_bench,
    spread_window,
    start_offsets,
    windows,
)
from calib_app.geometry.metrics import rre_geodesic_deg
from calib_app.geometry.se3 import T_from_xyz_rpy, is_rigid
from calib_app.retrieval.sampling import offsets_to_T

FAST = dict(restarts=0, seeds=2, levels=((2.0, 0.10),), guard_steps=0)  # the plan alone: what the tables count


def toy_source(name: str = "toy") -> BenchSource:
    frame, T = toy_frame()
    return BenchSource("toyrig", name, (BenchItem("f0", T, frame.camera, lambda: frame),))


# ------------------------------------------------------------------------------------------------------- pieces
def test_start_offsets_are_seeded_and_bounded_per_axis():
    a = start_offsets(0, "rig/cam/f0/0", 2.0, 0.1)
    np.testing.assert_array_equal(a, start_offsets(0, "rig/cam/f0/0", 2.0, 0.1))
    assert not np.array_equal(a, start_offsets(1, "rig/cam/f0/0", 2.0, 0.1))
    assert not np.array_equal(a, start_offsets(0, "rig/cam/f1/0", 2.0, 0.1))
    many = np.array([start_offsets(s, "k", 2.0, 0.1) for s in range(200)])
    assert np.all(np.abs(many[:, :3]) <= np.radians(2.0)) and np.all(np.abs(many[:, 3:]) <= 0.1)
    assert np.abs(many[:, :3]).max() > np.radians(1.8) and np.abs(many[:, 3:]).max() > 0.09  # uniform, not tiny


def test_camera_axis_errors_are_signed_in_the_camera_frame():
    T_gt = T_from_xyz_rpy(np.array([0.1, 0.2, 0.3]), np.radians([5.0, 0.0, 1.0]))
    T = offsets_to_T(np.array([[0.0, np.radians(-0.5), 0.0, 0.0, 0.0, 0.03]]))[0] @ T_gt
    np.testing.assert_allclose(camera_axis_errors(T, T_gt), [0, -0.5, 0, 0, 0, 3.0], atol=1e-9)


def test_levels_parse_and_bad_settings_are_input_errors():
    assert parse_levels(["2,10", "5,25"]) == ((2.0, 0.10), (5.0, 0.25))
    assert parse_levels(None) == ((2.0, 0.10), (5.0, 0.25))
    assert BenchConfig(levels=parse_levels(["0,0"])).levels == ((0.0, 0.0),)  # start at the reference
    for bad in (["2"], ["a,b"], ["1,2,3"]):
        with pytest.raises(InputError, match="--levels"):
            parse_levels(bad)
    for kwargs, needle in ((dict(levels=((-1.0, 0.0),)), "--levels"), (dict(seeds=0), "--seeds"),
                           (dict(n_frames=0), "--frames"), (dict(restarts=1), "--restarts"),
                           (dict(order="x"), "--order"), (dict(rings_every=0), "--rings-every"),
                           (dict(windows=0), "--limit")):
        with pytest.raises(InputError, match=needle):
            BenchConfig(**kwargs)


def test_windows_take_consecutive_frames_of_one_truth_spread_evenly():
    frame, T = toy_frame()
    other = T_from_xyz_rpy(np.array([0.0, 0.0, 0.1]), np.zeros(3)) @ T
    truths = [T, T, T, other, other, T, T, T, T]
    src = BenchSource("r", "c", tuple(BenchItem(str(i), t, frame.camera, lambda: frame) for i, t in enumerate(truths)))
    assert windows(src, 3, None) == [(0, 1, 2), (5, 6, 7), (6, 7, 8)]  # never across the change of extrinsic
    assert windows(src, 1, 3) == [(0,), (4,), (8,)]
    assert windows(src, 3, 2) == [(0, 1, 2), (6, 7, 8)] and windows(src, 6, None) == []


def test_a_spread_window_takes_frames_spread_over_the_largest_group_of_one_truth():
    frame, T = toy_frame()
    other = T_from_xyz_rpy(np.array([0.0, 0.0, 0.1]), np.zeros(3)) @ T
    truths = [T, T, other, other, T, T, T, T, T]  # 7 frames share T (not all consecutive), 2 share the other
    src = BenchSource("r", "c", tuple(BenchItem(str(i), t, frame.camera, lambda: frame) for i, t in enumerate(truths)))
    assert spread_window(src, 3) == [(0, 5, 8)] and spread_window(src, 7) == [(0, 1, 4, 5, 6, 7, 8)]
    assert spread_window(src, 1) == [(0,)] and spread_window(src, 8) == []
    plan = plan_runs([src], BenchConfig(n_frames=3, spread=True, seeds=2, levels=((2.0, 0.1),)))
    assert [(w, seed) for _, w, _, seed in plan] == [((0, 5, 8), 0), ((0, 5, 8), 1)]
    with pytest.raises(InputError, match="--spread makes one window per camera"):
        BenchConfig(spread=True, windows=2)


# ------------------------------------------------------------------------------------------------------- runs
def test_the_benchmark_on_a_toy_frame_reduces_the_error_and_tabulates_it():
    report = run_bench([toy_source()], BenchConfig(**FAST), progress=False)
    assert len(report.runs) == 2 and report.settings["planned_runs"] == 2
    for r in report.runs:
        assert r["rot_deg"] < r["start_rot_deg"] and r["trans_cm"] < r["start_trans_cm"] and not r["worse"]
        assert r["level"] == "±2°/±10cm" and r["n_frames"] == 1 and r["method"].startswith("mafreei2p-edge")
        assert r["worse"] == (r["rot_deg"] > r["start_rot_deg"] + 0.05 or r["trans_cm"] > r["start_trans_cm"] + 0.5)
    (s,) = report.summaries
    assert s["runs"] == 2 and s["worse"] == 0 and s["rot_deg_median"] < s["start_rot_deg_median"]
    assert all(r["cpu_seconds"] > 0 for r in report.runs) and s["cpu_seconds_median"] > 0
    assert s["rot_deg_median"] <= s["rot_deg_p90"] <= s["rot_deg_max"] < 0.5
    assert np.isclose(s["trans_cm_median"], np.median([r["trans_cm"] for r in report.runs]))
    table = format_tables(report)
    assert table.count("\n") == 2 and "| toyrig | toy | 1 | ±2°/±10cm | 2 |" in table
    json.dumps(report.to_json())


def test_a_run_that_ends_worse_is_counted(monkeypatch):
    """A calibration that moves away from the truth is counted as worse (the guard's job is to prevent it)."""
    def away(frames, T_init, config, settings):
        res = type("R", (), {})()
        res.T_cam_lidar = T_from_xyz_rpy(np.array([0.0, 0.0, 0.2]), np.zeros(3)) @ T_init
        res.reverted, res.method, res.repeatability, res.evidence = False, "fake", None, None
        return res

    monkeypatch.setattr(ec, "calibrate_views", away)
    report = run_bench([toy_source()], BenchConfig(**FAST), progress=False)
    assert all(r["worse"] for r in report.runs) and report.summaries[0]["worse"] == 2


def test_no_guess_runs_once_per_window_from_calibrates_own_start(monkeypatch):
    """--no-guess: calibrate without --init (T_init None), one run per window whatever the levels and seeds; the
    start errors are those of the default start (camera along LiDAR +x) that calibrate's search begins at."""
    from calib_app.calibrate.config import T_CAM_LIDAR_AXES

    seen = []

    def fake(frames, T_init, config, settings):
        seen.append(T_init)
        res = type("R", (), {})()
        res.T_cam_lidar = toy_frame()[1]  # the truth
        res.reverted, res.method, res.repeatability, res.evidence = False, "fake", None, None
        return res

    monkeypatch.setattr(ec, "calibrate_views", fake)
    src = toy_source()
    two = BenchSource("toyrig", "toy", src.items * 2)
    config = BenchConfig(no_guess=True, n_frames=2, seeds=3, levels=((2.0, 0.1), (5.0, 0.25)), restarts=0)
    report = run_bench([two], config, progress=False)
    assert len(report.runs) == 1 and seen == [None] and report.runs[0]["level"] == "no guess"
    r, T_true = report.runs[0], src.items[0].T_true
    assert r["start_rot_deg"] == pytest.approx(rre_geodesic_deg(T_CAM_LIDAR_AXES, T_true))
    assert r["rot_deg"] < 1e-6 and not r["worse"]


def test_the_benchmark_applies_calibrates_held_out_guard_by_default():
    """As calibrate --init: the plan, then the guard; its decision is in each row and never makes a run worse."""
    report = run_bench([toy_source()], BenchConfig(**{**FAST, "guard_steps": 1}), progress=False)
    for r in report.runs:
        assert r["guard"] in ("result", "rotation", "start") and r["reverted"] == (r["guard"] == "start")
        assert not r["worse"]
    assert BenchConfig().guard_steps == 1


def test_restarts_record_each_runs_spread_and_a_table_of_it():
    report = run_bench([toy_source()], BenchConfig(**{**FAST, "restarts": 3}), progress=False)
    for r in report.runs:
        assert len(r["spread"]) == 6 and np.all(np.isfinite(r["spread"])) and r["loose_axes"] == []
    table = format_spread(report)
    assert "| toyrig | toy | 2 |" in table and table.count("\n") == 2
    assert table.endswith("| 0: 0 | 2: 0 |")  # both runs within 0.5 deg / 5 cm, none flagged


def test_firing_order_with_its_rings_calibrates_as_the_scan_order():
    from calib_app.io.rings import rings_from_scan_order

    frame, _ = toy_frame()
    fired, bare = firing_order(frame), firing_order(frame, keep_ring=False)
    assert rings_from_scan_order(fired.points) is None and bare.ring is None
    assert sorted(map(tuple, fired.points)) == sorted(map(tuple, frame.points))
    a, b = (run_bench([toy_source()], BenchConfig(**{**FAST, "seeds": 1, "order": o}), progress=False).runs[0]
            for o in ("file", "firing"))
    assert abs(a["rot_deg"] - b["rot_deg"]) < 1e-3 and abs(a["trans_cm"] - b["trans_cm"]) < 0.01


def test_every_kth_ring_keeps_those_rings_and_numbers_them_on():
    from calib_app.io.rings import rings_for

    frame, _ = toy_frame()
    rings = rings_for(frame.points, frame.ring)
    half = every_kth_ring(frame, 2)
    keep = rings % 2 == 0
    np.testing.assert_array_equal(half.points, frame.points[keep])
    np.testing.assert_array_equal(half.ring, rings[keep] // 2)
    assert 0 < len(half.points) < len(frame.points)
    r = run_bench([toy_source()], BenchConfig(**{**FAST, "seeds": 1, "rings_every": 2}), progress=False).runs[0]
    assert r["rot_deg"] < r["start_rot_deg"] and r["trans_cm"] < r["start_trans_cm"]  # a sparser scan still works
    with pytest.raises(ValueError):
        every_kth_ring(frame, 0)


# ------------------------------------------------------------------------------------------------ rig folders


def test_multi_frame_windows_score_the_static_extrinsic_on_clouds_moved_to_image_time(tmp_path):
    import dataclasses

    from calib_app.io.rig import load_view, read_rig
    from calib_app.retrieval.frames import Frame

    motions = [np.eye(4), T_from_xyz_rpy(np.array([0.4, 0.05, 0.0]), np.radians([0.0, 0.0, 0.7]))]
    root = write_toy_rig(tmp_path / "toyrig", motions)
    (src,) = bench_sources(root)
    frame, T = toy_frame()
    moved = src.items[1].load()
    np.testing.assert_allclose(moved.points, frame.points, atol=2e-4)  # back at image time: the toy's own points
    np.testing.assert_allclose(src.items[1].T_true, T, atol=1e-9)  # the unknown is the static extrinsic
    (r,) = run_bench([src], BenchConfig(**{**FAST, "seeds": 1, "n_frames": 2, "search": "fine"}), progress=False).runs
    assert r["frames"] == "000+001" and r["n_frames"] == 2
    assert r["rot_deg"] < 0.3 and r["trans_cm"] < 4.0 and not r["worse"]
    # frame 001 alone: with its motion as accurate as the still frame; with the motion ignored, degrees off
    view = read_rig(root).frames[1]

    def scan_time() -> Frame:
        lv = load_view(view, "cam")
        return Frame(points=lv.cloud.points, image=lv.image, camera=lv.view.camera, intensity=lv.cloud.intensity)

    ignored = BenchSource("toyrig", "cam", (dataclasses.replace(src.items[1], load=scan_time),))
    used = BenchSource("toyrig", "cam", (src.items[1],))
    a, b = (run_bench([s], BenchConfig(**{**FAST, "seeds": 1}), progress=False).runs[0] for s in (used, ignored))
    assert a["rot_deg"] < 0.3 and a["trans_cm"] < 4.0
    assert b["rot_deg"] > 1.0 and b["trans_cm"] > 5.0


def test_eval_command_writes_json_csv_and_tables(tmp_path, capsys):
    root = write_toy_rig(tmp_path / "data" / "toyrig", [np.eye(4)])
    out = tmp_path / "bench"
    argv = ["eval", "--protocol", "calib", "--data", str(root.parent), "--levels", "2,10", "--seeds", "2",
            "--restarts", "0", "--out", str(out), "--no-progress"]
    assert main(argv) == 0
    text = capsys.readouterr().out
    assert "| toyrig | cam | 1 | ±2°/±10cm | 2 |" in text and "2 runs in" in text
    res = json.loads((out / "calib_bench.json").read_text())
    assert len(res["runs"]) == 2 and res["summaries"][0]["runs"] == 2 and res["settings"]["restarts"] == 0
    with open(out / "calib_bench.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    assert [r["seed"] for r in rows] == ["0", "1"] and all(r["rig"] == "toyrig" for r in rows)
    assert np.isclose(np.median([float(r["rot_deg"]) for r in rows]), res["summaries"][0]["rot_deg_median"],
                      rtol=1e-5)
    assert "| toyrig | cam |" in (out / "calib_bench.md").read_text()


def test_a_run_that_raises_is_recorded_and_the_command_exits_1(tmp_path, capsys, monkeypatch):
    def boom(frames, T_init, config, settings):
        raise ValueError("cv2 said no")

    monkeypatch.setattr(ec, "calibrate_views", boom)
    root = write_toy_rig(tmp_path / "toyrig", [np.eye(4)])
    argv = ["eval", "--protocol", "calib", "--data", str(root), "--levels", "2,10", "--seeds", "2", "--restarts",
            "0", "--out", str(tmp_path / "bench"), "--no-progress"]
    assert main(argv) == 1
    err = capsys.readouterr().err
    assert err.count("calib-app eval: error: toyrig/cam frames 000 seed") == 2 and "ValueError: cv2 said no" in err
    runs = json.loads((tmp_path / "bench" / "calib_bench.json").read_text())["runs"]
    assert all(r["crashed"] and r["failed"] and r["rot_deg"] == r["start_rot_deg"] for r in runs)


def test_eval_command_bad_inputs_exit_2(tmp_path, capsys):
    root = write_toy_rig(tmp_path / "toyrig", [np.eye(4)])
    base = ["eval", "--protocol", "calib", "--no-progress"]
    cases = [(["--data", str(tmp_path / "nope")], "no such folder"),
             (["--data", str(root), "--rigs", "other"], "--rigs: no 'other' in the data"),
             (["--data", str(root), "--cameras", "rear"], "--cameras: no 'rear'"),
             (["--data", str(root), "--levels", "2"], "--levels: expected DEG,CM"),
             (["--data", str(root), "--frames", "2"], "no window of 2 consecutive frames"),
             (["--data", str(root), "--restarts", "1"], "--restarts must be 0 (off) or >= 2, got 1"),
             (["--data", str(root), "--rings-every", "0"], "--rings-every must be >= 1, got 0"),
             (["--synth", "1", "--lidar", "hdl32x"], "--lidar must be one of hdl64, os128, vlp32, got 'hdl32x'"),
             (["--synth", "1", "--data", str(root)], "give --data or --synth, not both")]
    for extra, needle in cases:
        assert main(base + extra) == 2, extra
        assert needle in capsys.readouterr().err, needle
    (root / "000" / "cam" / "T_cam_lidar.txt").unlink()
    (root / "000" / "cam" / "meta.yaml").unlink()
    assert main(base + ["--data", str(root)]) == 2
    assert "no T_cam_lidar.txt" in capsys.readouterr().err


def test_kitti_object_frames_are_a_source_with_their_truth(kitti_object):
    (src,) = bench_sources(kitti_object)
    assert [it.name for it in src.items] == ["000000", "000001", "000002"]
    for it in src.items:
        f = it.load()
        assert is_rigid(it.T_true) and f.image.shape[:2] == (it.camera.height, it.camera.width)
        assert f.points.shape[1] == 3 and f.intensity.shape == (len(f.points),)
    # two frames go together only where they share one calibration (000001 and 000002 do, 000000 does not)
    assert windows(src, 2, None) == [(1, 2)] and not np.allclose(src.items[0].T_true, src.items[1].T_true)


@pytest.mark.slow
def test_one_frame_of_each_real_rig_calibrates_without_a_traceback(real_rigs):
    """Each real rig (HD and distorted cameras, binary_compressed PCDs with ring and time, 32 and 64 beams, a 360 deg
    cloud without rings) runs through calibrate's function; the result stays within a few degrees of the truth."""
    sources = bench_sources(real_rigs)
    firsts = {}
    for s in sources:
        firsts.setdefault(s.rig, s)
    config = BenchConfig(levels=((2.0, 0.10),), seeds=1, windows=1, restarts=0)
    report = run_bench(list(firsts.values()), config, progress=False)
    assert len(report.runs) == 4 and not any(r["failed"] for r in report.runs)
    for r in report.runs:
        assert np.isfinite(r["rot_deg"]) and r["rot_deg"] < 10.0 and r["trans_cm"] < 50.0, r["rig"]


@pytest.mark.slow
def test_wide_search_runs_from_rough_starts():
    """--search wide: calibrate's wide-basin search before the edge plan, from a +-8 deg / +-30 cm start."""
    config = BenchConfig(levels=((8.0, 0.30),), seeds=1, restarts=0, search="wide")
    report = run_bench([toy_source()], config, progress=False)
    (r,) = report.runs
    assert report.settings["search"] == "wide" and r["start_rot_deg"] > 4.0 and "wide" in r["method"]
    assert r["rot_deg"] < 0.6 and r["trans_cm"] < 5.0


def test_summaries_per_camera_then_the_rig_over_all_its_cameras():
    from calib_app.eval_calib import summary_rows

    def run(camera, rot, worse=False):
        return {"rig": "r", "camera": camera, "n_frames": 1, "level": "L", "rot_deg": rot, "trans_cm": 10 * rot,
                "start_rot_deg": 2.0, "start_trans_cm": 10.0, "rx_deg": -rot, "ry_deg": 0.0, "rz_deg": 0.0,
                "tx_cm": 0.0, "ty_cm": 0.0, "tz_cm": 0.0, "worse": worse, "reverted": False, "failed": False,
                "seconds": 1.0}

    runs = [run("a", 0.1), run("b", 3.0, True), run("a", 0.3), run("b", 5.0, True), run("a", 0.2)]
    rows = summary_rows(runs)
    assert [(s["camera"], s["runs"]) for s in rows] == [("a", 3), ("b", 2), ("all", 5)]
    a, b, every = rows
    assert np.isclose(a["rot_deg_median"], 0.2) and np.isclose(a["rot_deg_max"], 0.3) and a["worse"] == 0
    assert np.isclose(b["trans_cm_median"], 40.0) and b["worse"] == 2
    assert np.isclose(every["rot_deg_median"], 0.3) and every["worse"] == 2
    assert np.isclose(a["axes_abs_median"][0], 0.2)  # |signed error| per axis
    assert np.isclose(every["rot_deg_p90"], np.percentile([0.1, 3.0, 0.3, 5.0, 0.2], 90))
