"""The targetless measurement: frames, perturbations, the report and its table, the entry point's errors."""

import json
import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent / "edges"))
from edge_toy import toy_frame  # noqa: E402

from calib_app.geometry.se3 import is_rigid  # noqa: E402
from calib_app.targetless_eval import (  # noqa: E402
    EvalFrame,
    camera_axis_errors,
    evaluate,
    every_kth_ring,
    firing_order,
    format_spread,
    format_table,
    kitti_object_frames,
    main,
    perturbations,
)


def test_perturbations_are_seeded_and_bounded():
    a = perturbations(10, 0, 1, 2.0, 0.1)
    np.testing.assert_array_equal(a, perturbations(10, 0, 1, 2.0, 0.1))
    assert not np.array_equal(a, perturbations(10, 0, 2, 2.0, 0.1))
    assert np.all(np.abs(a[:, :3]) <= np.radians(2.0)) and np.all(np.abs(a[:, 3:]) <= 0.1)


def test_camera_axis_errors():
    from calib_app.retrieval.sampling import offsets_to_T

    T_gt = np.eye(4)
    T = offsets_to_T(np.array([[0.0, np.radians(0.5), 0.0, 0.0, 0.0, 0.03]]))[0] @ T_gt
    np.testing.assert_allclose(camera_axis_errors(T, T_gt), [0, 0.5, 0, 0, 0, 3.0], atol=1e-9)


def test_evaluate_on_a_toy_frame_prints_a_table():
    frame, T = toy_frame()
    ef = EvalFrame("toy", frame.points, frame.intensity, frame.image, frame.camera, T)
    report = evaluate([ef], n_perturbations=2, seed=0)
    assert report["all"]["n"] == 2 and len(report["runs"]) == 2 and report["frames"][0]["frame"] == "toy"
    s = report["all"]
    assert s["rot_after_med"] < s["rot_before_med"] and s["trans_after_med"] < s["trans_before_med"]
    for r in report["runs"]:
        assert r["worse"] == (r["rot_after_deg"] > r["rot_before_deg"] or r["trans_after_cm"] > r["trans_before_cm"])
    table = format_table(report)
    assert table.count("\n") == 3 and "| toy | 2 |" in table and "| all | 2 |" in table
    json.dumps(report)  # the report is JSON-serialisable as written by --json


def test_restarts_add_each_runs_spread_and_a_table_of_it():
    frame, T = toy_frame()
    ef = EvalFrame("toy", frame.points, frame.intensity, frame.image, frame.camera, T)
    plain = evaluate([ef], n_perturbations=2, seed=0)
    report = evaluate([ef], n_perturbations=2, seed=0, restarts=3)
    for a, b in zip(plain["runs"], report["runs"]):  # a run changes only where a restart was kept (calibrate's rule)
        if b["kept_restart"] == 0:
            assert a["trans_after_cm"] == b["trans_after_cm"] and a["rot_after_deg"] == b["rot_after_deg"]
        assert 0 <= b["kept_restart"] <= 3 and "kept_restart" not in a
        assert len(b["spread"]) == 6 and np.all(np.isfinite(b["spread"])) and "spread" not in a
        assert b["loose_axes"] == []  # the toy's near and far outlines pin every axis
    table = format_spread(report)
    assert "| toy | 2 |" in table and "| all | 2 |" in table and table.count("\n") == 3
    assert table.splitlines()[-1].endswith("| 0: 0 | 2: 0 |")  # both runs within 0.5 deg / 5 cm, none flagged
    json.dumps(report)


def test_firing_order_with_its_rings_runs_as_the_scan_order():
    from calib_app.io.rings import rings_from_scan_order

    frame, T = toy_frame()
    ef = EvalFrame("toy", frame.points, frame.intensity, frame.image, frame.camera, T)
    fired, bare = firing_order(ef), firing_order(ef, keep_ring=False)
    assert rings_from_scan_order(fired.points) is None and bare.ring is None
    assert sorted(map(tuple, fired.points)) == sorted(map(tuple, ef.points))
    a, b = (evaluate([f], n_perturbations=1, seed=0)["runs"][0] for f in (ef, fired))
    assert abs(a["rot_after_deg"] - b["rot_after_deg"]) < 1e-3 and abs(a["trans_after_cm"] - b["trans_after_cm"]) < 0.01


def test_every_kth_ring_keeps_those_rings_and_numbers_them_on():
    from calib_app.io.rings import rings_for

    frame, T = toy_frame()
    ef = EvalFrame("toy", frame.points, frame.intensity, frame.image, frame.camera, T)
    rings = rings_for(ef.points, ef.ring)
    half = every_kth_ring(ef, 2)
    keep = rings % 2 == 0
    np.testing.assert_array_equal(half.points, ef.points[keep])
    np.testing.assert_array_equal(half.intensity, ef.intensity[keep])
    np.testing.assert_array_equal(half.ring, rings[keep] // 2)
    assert 0 < len(half.points) < len(ef.points) and set(half.ring) == set(range(int(rings.max()) // 2 + 1))
    assert every_kth_ring(ef, 1).points.shape == ef.points.shape
    r = evaluate([half], n_perturbations=1, seed=0)["runs"][0]  # a sparser scan still calibrates the toy
    assert r["rot_after_deg"] < r["rot_before_deg"] and r["trans_after_cm"] < r["trans_before_cm"]
    with pytest.raises(ValueError):
        every_kth_ring(ef, 0)


def test_wide_search_runs_from_rough_starts():
    from calib_app.edges.wide import WideConfig

    frame, T = toy_frame()
    ef = EvalFrame("toy", frame.points, frame.intensity, frame.image, frame.camera, T)
    small = WideConfig(trans_counts=3, trans_range_m=0.4, top_k=2, rounds=1)
    report = evaluate([ef], n_perturbations=1, seed=0, rot_deg=8.0, trans_m=0.3, search="wide", wide_config=small)
    r = report["runs"][0]
    assert report["search"] == "wide" and r["rot_before_deg"] > 4.0
    assert r["rot_after_deg"] < 0.6 and r["trans_after_cm"] < 5.0


def test_kitti_frames_are_read_with_their_truth(kitti_object):
    frames = kitti_object_frames(kitti_object)
    assert [f.name for f in frames] == ["000000", "000001", "000002"]
    for f in frames:
        assert is_rigid(f.T_cam_lidar) and f.image.shape[:2] == (f.camera.height, f.camera.width)
        assert f.points.shape[1] == 3 and f.intensity.shape == (len(f.points),)


def test_bad_inputs_exit_2(tmp_path, capsys):
    assert main(["--frames", str(tmp_path / "missing")]) == 2
    assert "no such folder" in capsys.readouterr().err
    (tmp_path / "calib").mkdir()
    (tmp_path / "calib" / "000000.txt").write_text("P2: 1 0 0 0 0 1 0 0 0 0 1 0\n")
    assert main(["--frames", str(tmp_path)]) == 2
    assert "missing" in capsys.readouterr().err
    assert main(["--frames", str(tmp_path), "--perturbations", "0"]) == 2
    assert main(["--frames", str(tmp_path), "--restarts", "1"]) == 2
    assert "--restarts must be 0 (off) or >= 2, got 1" in capsys.readouterr().err
    assert main(["--frames", str(tmp_path), "--rings-every", "0"]) == 2
    assert "--rings-every must be >= 1, got 0" in capsys.readouterr().err
    assert main(["--synth", "1", "--lidar", "hdl32x"]) == 2
    assert "--lidar must be one of hdl64, os128, vlp32, got 'hdl32x'" in capsys.readouterr().err
    assert main(["--frames", str(tmp_path), "--lidar", "vlp32"]) == 2
    assert "--lidar applies to --synth frames only" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main([])  # --frames or --synth is required


def test_joint_groups_frames_with_the_same_extrinsic():
    """--joint: frames sharing a true extrinsic form one row ("a+b") calibrated together; the others stay alone."""
    import dataclasses

    from calib_app.targetless_eval import evaluate, synthetic_frames

    a, b = synthetic_frames(2)
    twin = dataclasses.replace(a, name="twin")  # a's rig, same extrinsic
    rep = evaluate([a, b, twin], n_perturbations=1, seed=0, joint=True)
    assert [f["frame"] for f in rep["frames"]] == [f"{a.name}+twin", b.name]
    assert rep["joint"] and rep["all"]["n"] == 2
