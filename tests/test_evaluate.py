"""calib_app.evaluate and ``calib-app eval``: metrics over a tiny synthetic KITTI-layout set, per-iteration rows,
the ablation switches, the JSON/CSV outputs, and bad inputs (exit 2, nothing written)."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np
import pytest

from calib_app.calibrate import default_fine_schedule
from calib_app.cli import main
from calib_app.evaluate import ABLATION, group_summaries, iteration_rows, summarize
from calib_app.geometry.se3 import T_from_xyz_rpy


@pytest.fixture(scope="module")
def toy(tmp_path_factory) -> Path:
    """One sequence (00) of two frames, both colour cameras: four pairs."""
    from calib_app.data.kitti import write_toy_dataset

    return write_toy_dataset(tmp_path_factory.mktemp("toy"), sequences=1, frames=2, n_points=4000)


def _csv(path: Path) -> list[dict]:
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


# ------------------------------------------------------------------------------------------------------ metrics
def test_summaries_count_successes_and_take_medians_over_all_pairs():
    T_gt = np.repeat(np.eye(4)[None], 3, axis=0)
    T_pred = np.stack([T_from_xyz_rpy(np.array([0.01, 0, 0]), np.zeros(3)),
                       T_from_xyz_rpy(np.array([0.03, 0, 0]), np.radians([0, 2.0, 0])),
                       T_from_xyz_rpy(np.array([6.0, 0, 0]), np.zeros(3))])  # fails the 5 m threshold
    s = summarize(T_pred, T_gt)
    assert s["n"] == 3 and np.isclose(s["rr"], 2 / 3)
    assert np.isclose(s["rte_m_mean"], 0.02) and np.isclose(s["rte_m_std"], 0.01)
    assert np.isclose(s["rte_cm_median"], 3.0) and np.isclose(s["rte_cm_max"], 600.0)
    assert np.isclose(s["rre_geodesic_deg_median"], 0.0) and np.isclose(s["rre_geodesic_deg_max"], 2.0)
    after = np.repeat(T_pred[:, None], 12, axis=1)  # (B, K, 4, 4)
    assert [r["iteration"] for r in iteration_rows(after, T_gt, [12])] == [1, 3, 5, 7, 9, 12]
    assert [r["iteration"] for r in iteration_rows(after[:, :4], T_gt, [4])] == [1, 3, 4]


# -------------------------------------------------------------------------------------------------- end to end
def test_group_summaries_per_rig_and_camera():
    T_gt = np.repeat(np.eye(4)[None], 3, axis=0)
    T_pred = np.stack([np.eye(4), T_from_xyz_rpy(np.array([6.0, 0, 0]), np.zeros(3)), np.eye(4)])
    rows = [{"sequence": "kitti", "camera": "image_02"}, {"sequence": "nusc", "camera": "CAM_BACK"},
            {"sequence": "nusc", "camera": "CAM_FRONT"}]
    g = group_summaries(rows, T_pred, T_gt)
    assert list(g) == ["kitti", "kitti/image_02", "nusc", "nusc/CAM_BACK", "nusc/CAM_FRONT"]
    assert g["nusc"]["n"] == 2 and g["nusc"]["rr"] == 0.5 and g["nusc/CAM_BACK"]["rr"] == 0.0
    assert group_summaries(rows[:1], T_pred[:1], T_gt[:1]) == {}  # one rig and camera: no breakdown


@pytest.mark.slow
def test_eval_paper_protocol_on_real_rig_test_frames(real_rigs, checkpoint, tmp_path, capsys):
    out = tmp_path / "real.json"
    assert main(["eval", "--data", str(real_rigs), "--protocol", "paper", "--method", "learned", "--checkpoint",
                 str(checkpoint), "--limit", "11", "--hypotheses", "1", "--tail-restarts", "0", "--iterations", "2",
                 "--no-progress", "--json", str(out)]) == 0
    text = capsys.readouterr().out
    assert "per rig and camera (result)" in text and "kitti_raw_2011_09_26/image_02" in text
    res = json.loads(out.read_text())["summaries"]["result"]
    assert res["groups"]["kitti_raw_2011_09_26"]["n"] == 10 and res["groups"]["nuscenes_scene-0523"]["n"] == 1
    rows = _csv(tmp_path / "real.csv")
    assert rows[0]["sequence"] == "kitti_raw_2011_09_26" and rows[0]["frame"] == "0000000020"  # test frames only


def test_eval_calib_protocol_prints_metrics_and_writes_json_and_csv(toy, tmp_path, capsys):
    out = tmp_path / "res" / "eval.json"
    argv = ["eval", "--data", str(toy), "--split", "all", "--protocol", "calib", "--method", "edge", "--limit", "3",
            "--iterations", "2", "--rotation-deg", "2", "--translation-m", "0.1", "--json", str(out), "--no-progress"]
    assert main(argv) == 0
    text = capsys.readouterr().out
    for needle in ("protocol calib", "RR", "RTE (m)", "RRE (°, Euler sum)", "RRE geodesic (°)", "median rot (°)",
                   "after iteration (result)", "start perturbation ±2° / ±0.1 m", "over all pairs"):
        assert needle in text, needle
    res = json.loads(out.read_text())
    assert res["settings"]["pairs"] == 3 and res["settings"]["stages"] == [
        {"scorer": "edge", "role": "fine", "schedule": default_fine_schedule("edge").name}]
    start, result = res["summaries"]["start"], res["summaries"]["result"]
    assert start["n"] == result["n"] == 3
    # starts within 2 deg / 0.1 m of the truth; a fine stage stays well inside the 5 m / 10 deg success test
    assert start["rr"] == 1.0 and result["rr"] == 1.0
    assert [r["iteration"] for r in result["per_iteration"]] == [1, 2]
    assert 0 < start["rre_geodesic_deg_median"] <= np.degrees(np.sqrt(3) * np.radians(2)) + 1e-9
    rows = _csv(out.with_suffix(".csv"))
    assert len(rows) == 3 and [r["variant"] for r in rows] == ["result"] * 3
    assert all(r["success"] == str(float(r["rte_m"]) < 5 and float(r["rre_deg"]) < 10) for r in rows)
    assert [r["camera"] for r in rows] == ["2", "3", "2"] and all(r["iterations"] == "2" for r in rows)
    assert all(r["heading"] == "" for r in rows)  # only auto after a global stage tries the camera turned round
    # the CSV's errors are the ones the summary was computed from
    assert np.isclose(np.median([float(r["rre_geodesic_deg"]) for r in rows]), result["rre_geodesic_deg_median"])
    assert np.isclose(np.median([float(r["init_rte_m"]) for r in rows]) * 100, start["rte_cm_median"])
    assert sorted(p.name for p in out.parent.iterdir()) == ["eval.csv", "eval.json", "eval.state.npz"]
    with np.load(out.with_suffix(".state.npz"), allow_pickle=False) as z:  # the per-pair poses, plain arrays
        assert z["pred/result"].shape == (3, 4, 4) and z["after/result"].shape == (3, 2, 4, 4)


def test_eval_restarts_run_calibrates_restarts_on_every_pair(toy, tmp_path, capsys, monkeypatch):
    """--restarts N: each pair goes through calibrate.apply_restarts (as calibrate --restarts N) after its stages."""
    import calib_app.calibrate as cal

    seen = []
    real = cal.apply_restarts
    monkeypatch.setattr(cal, "apply_restarts", lambda res, cfg=None: seen.append(cfg.restarts) or real(res, cfg))
    out = tmp_path / "eval.json"
    assert main(_edge_argv(toy, out, 2, "--restarts", "2")) == 0
    res = json.loads(out.read_text())
    assert res["settings"]["restarts"] == 2 and seen == [2, 2]
    assert res["summaries"]["result"]["n"] == 2


# ------------------------------------------------------------------------------------------------------- resume
def _edge_argv(toy: Path, out: Path, limit: int, *extra: str) -> list[str]:
    return ["eval", "--data", str(toy), "--split", "all", "--protocol", "calib", "--method", "edge", "--limit",
            str(limit), "--iterations", "2", "--rotation-deg", "2", "--translation-m", "0.1", "--json", str(out),
            "--no-progress", *extra]


def _count_calls(monkeypatch, fail_at: int | None = None) -> list[int]:
    """Wrap calibrate_frame to count the pairs it runs; raise KeyboardInterrupt (a user's Ctrl-C) on call fail_at."""
    import calib_app.calibrate as cal

    real, calls = cal.calibrate_frame, []

    def counted(*args, **kwargs):
        calls.append(1)
        if fail_at is not None and len(calls) == fail_at:
            raise KeyboardInterrupt
        return real(*args, **kwargs)

    monkeypatch.setattr(cal, "calibrate_frame", counted)
    return calls


def test_eval_resume_after_an_interrupt_runs_only_the_missing_pairs(toy, tmp_path, capsys, monkeypatch):
    fresh = tmp_path / "fresh" / "eval.json"
    assert main(_edge_argv(toy, fresh, 3)) == 0
    out = tmp_path / "cut" / "eval.json"
    with monkeypatch.context() as m:
        _count_calls(m, fail_at=3)
        assert main(_edge_argv(toy, out, 3)) == 130  # interrupted in the third pair: two saved, no report
    assert not out.exists() and out.with_suffix(".state.npz").is_file()
    capsys.readouterr()
    calls = _count_calls(monkeypatch)
    assert main(_edge_argv(toy, out, 3, "--resume")) == 0
    assert len(calls) == 1  # only the third pair ran again
    res, ref = json.loads(out.read_text()), json.loads(fresh.read_text())
    assert res["settings"]["resumed_pairs"] == 2 and res["settings"]["pairs"] == 3
    for key in ("rr", "rte_cm_median", "rre_geodesic_deg_median", "rte_cm_max"):
        assert np.isclose(res["summaries"]["result"][key], ref["summaries"]["result"][key]), key
    assert res["summaries"]["result"]["per_iteration"] == ref["summaries"]["result"]["per_iteration"]
    rows, ref_rows = _csv(out.with_suffix(".csv")), _csv(fresh.with_suffix(".csv"))
    assert [r["frame"] for r in rows] == [r["frame"] for r in ref_rows]
    assert np.allclose([float(r["rte_m"]) for r in rows], [float(r["rte_m"]) for r in ref_rows])


def test_eval_resume_extends_a_finished_run_to_a_larger_limit(toy, tmp_path, monkeypatch):
    out = tmp_path / "eval.json"
    assert main(_edge_argv(toy, out, 2)) == 0
    calls = _count_calls(monkeypatch)
    assert main(_edge_argv(toy, out, 4, "--resume")) == 0
    assert len(calls) == 2
    assert len(_csv(out.with_suffix(".csv"))) == 4 and json.loads(out.read_text())["settings"]["resumed_pairs"] == 2


def test_eval_without_resume_starts_afresh_and_says_so(toy, tmp_path, capsys, monkeypatch):
    out = tmp_path / "eval.json"
    assert main(_edge_argv(toy, out, 1)) == 0
    capsys.readouterr()
    calls = _count_calls(monkeypatch)
    assert main(_edge_argv(toy, out, 1)) == 0
    assert len(calls) == 1 and "starting afresh" in capsys.readouterr().err


@pytest.mark.parametrize("case", ["other settings", "not a state", "no outputs"])
def test_eval_resume_refuses_what_it_cannot_continue(toy, tmp_path, capsys, case):
    out = tmp_path / "eval.json"
    state = out.with_suffix(".state.npz")
    if case == "other settings":
        assert main(_edge_argv(toy, out, 1)) == 0
        argv, problem = _edge_argv(toy, out, 2, "--resume", "--seed", "5"), "other settings (protocol_config, seed"
    elif case == "not a state":
        state.write_bytes(b"not a zip")
        argv, problem = _edge_argv(toy, out, 2, "--resume"), "not an eval state file"
    else:
        argv = [a for a in _edge_argv(toy, out, 2, "--resume") if a not in ("--json", str(out))]
        problem = "--resume needs --json or --csv"
    before = state.read_bytes() if state.exists() else None
    capsys.readouterr()
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1 and problem in err, err
    assert (state.read_bytes() if state.exists() else None) == before  # the saved work is untouched


@pytest.mark.slow
def test_eval_ablation_rows_switch_the_cost_volume(toy, checkpoint, tmp_path, capsys):
    sched = tmp_path / "tiny.yaml"  # 27 candidates (yaw x ground plane) keep the five runs quick
    sched.write_text("name: tiny\nlevels:\n- {rot_range_deg: [0, 40, 0], rot_counts: [1, 3, 1], "
                     "trans_range_m: [2.0, 0, 2.0], trans_counts: [3, 1, 3]}\n")
    common = ["eval", "--data", str(toy), "--split", "all", "--method", "learned", "--checkpoint", str(checkpoint),
              "--limit", "1", "--schedule", str(sched), "--no-progress"]
    abl = tmp_path / "ablation.json"
    assert main(common + ["--ablation", "--json", str(abl), "--csv", str(tmp_path / "rows.csv")]) == 0
    text = capsys.readouterr().out
    for name, _ in ABLATION:
        assert f"\n{name} " in text and f"after iteration ({name})" in text
    summaries = json.loads(abl.read_text())["summaries"]
    assert list(summaries) == ["start"] + [name for name, _ in ABLATION]
    rows = {r["variant"]: r for r in _csv(tmp_path / "rows.csv")}
    assert list(rows) == [name for name, _ in ABLATION]
    assert rows["baseline"]["score"] != rows["+W3d"]["score"]  # the switches change what F_s sees
    plain = tmp_path / "plain.json"
    assert main(common + ["--json", str(plain)]) == 0
    capsys.readouterr()
    full = _csv(plain.with_suffix(".csv"))[0]
    assert full["score"] == rows["+W3d"]["score"] and full["rte_m"] == rows["+W3d"]["rte_m"]  # +W3d = the full model


def test_eval_paper_protocol_averages_the_tail_reruns_into_the_result(toy, checkpoint, tmp_path, capsys):
    """--tail-restarts N (default 6, as calibrate): the global stage's result is the mean of its end and N reruns of
    its last levels; 0 gives the path's own end, which is then the last iteration's pose."""
    sched = tmp_path / "seven.yaml"  # 7 levels of 27 candidates: the reruns start at level 4
    levels = "".join(f"- {{rot_range_deg: [0, {40 / 2 ** k}, 0], rot_counts: [1, 3, 1], trans_range_m: "
                     f"[{2.0 / 2 ** k}, 0, {2.0 / 2 ** k}], trans_counts: [3, 1, 3]}}\n" for k in range(7))
    sched.write_text("name: seven\nlevels:\n" + levels)
    common = ["eval", "--data", str(toy), "--split", "all", "--method", "learned", "--checkpoint", str(checkpoint),
              "--limit", "1", "--schedule", str(sched), "--no-progress"]
    res = {}
    for n in (0, 2):
        out = tmp_path / f"tail{n}.json"
        assert main(common + ["--tail-restarts", str(n), "--json", str(out)]) == 0
        capsys.readouterr()
        res[n] = json.loads(out.read_text())
        assert res[n]["settings"]["tail_restarts"] == n
        assert _csv(out.with_suffix(".csv"))[0]["iterations"] == "7"  # the reruns are not the path's iterations
    last0 = res[0]["summaries"]["result"]["per_iteration"][-1]
    assert res[0]["summaries"]["result"]["rte_cm_median"] == last0["rte_cm_median"]  # no tail: the path's end
    assert res[2]["summaries"]["result"]["rte_cm_median"] != res[0]["summaries"]["result"]["rte_cm_median"]
    assert res[2]["settings"]["tail_from_level"] == 4 and res[0]["settings"]["tail_from_level"] is None
    out = tmp_path / "tail2_from6.json"  # --tail-from-level: only the last level is rerun
    assert main(common + ["--tail-restarts", "2", "--tail-from-level", "6", "--json", str(out)]) == 0
    capsys.readouterr()
    late = json.loads(out.read_text())
    assert late["settings"]["tail_from_level"] == 6
    assert late["summaries"]["result"]["rte_cm_median"] != res[2]["summaries"]["result"]["rte_cm_median"]
    out = tmp_path / "tail2_views1.json"  # the default spreads the reruns over 2 phase views; 1 = the image alone
    assert main(common + ["--tail-restarts", "2", "--tail-views", "1", "--json", str(out)]) == 0
    capsys.readouterr()
    views = json.loads(out.read_text())
    assert views["settings"]["tail_views"] == 1 and res[2]["settings"]["tail_views"] == 2
    assert res[0]["settings"]["tail_views"] is None  # no reruns, no views
    assert views["summaries"]["result"]["rte_cm_median"] != res[2]["summaries"]["result"]["rte_cm_median"]


@pytest.mark.slow
def test_eval_auto_paper_protocol_records_which_heading_was_kept(toy, checkpoint, tmp_path, capsys):
    out = tmp_path / "auto.json"
    assert main(["eval", "--data", str(toy), "--split", "all", "--method", "auto", "--checkpoint", str(checkpoint),
                 "--protocol", "paper", "--limit", "1", "--iterations", "1", "--hypotheses", "1", "--tail-restarts",
                 "0", "--json", str(out), "--no-progress"]) == 0
    capsys.readouterr()
    row = _csv(out.with_suffix(".csv"))[0]
    assert row["heading"] in ("found", "turned") and row["method"].startswith("mafreei2p-")


# --------------------------------------------------------------------------------------------------- bad inputs
def _no_sequences(t: Path) -> Path:
    (t / "empty" / "sequences").mkdir(parents=True)
    return t / "empty"


BAD = {  # name: (argv after "eval" given (toy, tmp), problem text)
    "missing folder": (lambda toy, t: ["--data", str(t / "nope")], "nope: no such folder"),
    "a file": (lambda toy, t: ["--data", str(toy / "sequences" / "00" / "calib.txt")], "not a folder"),
    "no sequences": (lambda toy, t: ["--data", str(_no_sequences(t))], "no sequences found"),
    "test split absent": (lambda toy, t: ["--data", str(toy), "--method", "edge"], "no (velodyne, image_2/3"),
    "unknown method": (lambda toy, t: ["--data", str(toy), "--method", "magic"], "unknown --method 'magic'"),
    "unknown protocol": (lambda toy, t: ["--data", str(toy), "--protocol", "kitti"], "unknown --protocol 'kitti'"),
    "ablation without network": (lambda toy, t: ["--data", str(toy), "--method", "edge", "--ablation"],
                                 "needs a checkpoint"),
    "bad limit": (lambda toy, t: ["--data", str(toy), "--method", "edge", "--limit", "0"], "--limit must be >= 1"),
    "no hypotheses": (lambda toy, t: ["--data", str(toy), "--method", "edge", "--hypotheses", "0"],
                      "--hypotheses: must be >= 1, got 0"),
    "negative tail restarts": (lambda toy, t: ["--data", str(toy), "--method", "edge", "--tail-restarts", "-1"],
                               "--tail-restarts: must be >= 0, got -1"),
    "tail from level 0": (lambda toy, t: ["--data", str(toy), "--method", "edge", "--tail-from-level", "0"],
                          "--tail-from-level: must be >= 1 (level 0 is the global first look), got 0"),
    "one restart": (lambda toy, t: ["--data", str(toy), "--method", "edge", "--restarts", "1"],
                    "--restarts: restarts must be 0 (off) or >= 2, got 1"),
    "json not json": (lambda toy, t: ["--data", str(toy), "--method", "edge", "--json", str(t / "out" / "m.txt")],
                      "--json must end in .json"),
}


@pytest.mark.parametrize("case", list(BAD))
def test_bad_input_exits_2_with_one_line_and_writes_nothing(toy, tmp_path, capsys, monkeypatch, case):
    monkeypatch.setattr("calib_app.calibrate.inputs.SHIPPED_CHECKPOINT", tmp_path / "absent.pt")
    build, problem = BAD[case]
    argv = ["eval", "--json", str(tmp_path / "out" / "metrics.json"), "--no-progress"] + build(toy, tmp_path)
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1 and err.startswith("calib-app eval: error: "), err
    assert problem in err
    assert not (tmp_path / "out").exists()
