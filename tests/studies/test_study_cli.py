"""``calib-app study``: every bad input exits 2 with one line naming the problem and writes nothing; on the real
rigs the default single-frame command reproduces the docs' KITTI edge4px row (slow; skipped without the data)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from calib_app.cli import main

REPO = Path(__file__).resolve().parents[2]


def _one_line_error(capsys, argv: list[str], *fragments: str) -> str:
    assert main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("calib-app study: error:"), err
    for f in fragments:
        assert f in err[0], err[0]
    return err[0]


@pytest.mark.parametrize("extra, fragments", [
    (["--mode", "double"], ["--mode must be single or multi, got 'double'"]),
    ([], ["--mode must be single or multi"]),
    (["--mode", "single", "--objectives", "edge4px", "sift"], ["unknown objective 'sift'", "edge4px"]),
    (["--mode", "single", "--frames", "3"], ["--frames and --no-motion are for --mode multi"]),
    (["--mode", "multi", "--frames", "0"], ["--frames must be at least 1"]),
    (["--mode", "single", "--rigs", "waymo"], ["select none of the single-frame study's rigs"]),
])
def test_bad_options_exit_2_with_one_line_and_write_nothing(tmp_path, capsys, extra, fragments):
    out = tmp_path / "study.jsonl"
    _one_line_error(capsys, ["study", "objectives", "--data", str(tmp_path), "--out", str(out), *extra], *fragments)
    assert not out.exists()


def test_a_missing_data_folder_or_rig_exits_2(tmp_path, capsys):
    out = tmp_path / "study.jsonl"
    line = _one_line_error(capsys, ["study", "objectives", "--data", str(tmp_path / "nowhere"), "--mode", "single",
                                    "--out", str(out)], "no such folder")
    assert str(tmp_path / "nowhere") in line
    _one_line_error(capsys, ["study", "objectives", "--data", str(tmp_path), "--mode", "multi", "--rigs", "tri",
                             "--out", str(out)], "tri_dgp_scene_01: no such rig folder")
    assert not out.exists()


def test_bad_output_files_exit_2(tmp_path, capsys):
    base = ["study", "objectives", "--data", str(tmp_path), "--mode", "single"]
    _one_line_error(capsys, base + ["--out", str(tmp_path / "study.csv")], "--out must end in .jsonl")
    _one_line_error(capsys, base, "--out FILE.jsonl is required")
    other = tmp_path / "multi.jsonl"
    other.write_text(json.dumps({"mode": "multi", "item": "kitti/image_02/N10", "obj": "nid",
                                 "opt_from_ref": [0.0, 7.5], "axes": [0.0] * 6}) + "\n")
    _one_line_error(capsys, base + ["--out", str(other)], "multi.jsonl: line 1 is a multi record, not a single one")
    assert other.read_text().count("\n") == 1


def test_summarise_bad_inputs_exit_2(tmp_path, capsys):
    _one_line_error(capsys, ["study", "summarise", "single", str(tmp_path / "none.jsonl")], "no such file")
    bad = tmp_path / "bad.jsonl"
    bad.write_text("{\"mode\": \"single\"\n")
    _one_line_error(capsys, ["study", "summarise", "single", str(bad)], "bad.jsonl: line 1 is not JSON")
    empty = tmp_path / "empty.jsonl"
    empty.write_text("")
    _one_line_error(capsys, ["study", "summarise", "multi", str(empty)], "no multi records")
    _one_line_error(capsys, ["study", "summarise", "triple", str(empty)], "the study must be single or multi")
    _one_line_error(capsys, ["study"], "give a study: objectives or summarise")


def test_no_traceback_from_the_installed_command(tmp_path):
    r = subprocess.run([sys.executable, "-m", "calib_app", "study", "objectives", "--data", str(tmp_path / "x"),
                        "--mode", "single", "--out", str(tmp_path / "o.jsonl")], capture_output=True, text=True,
                       cwd=REPO, timeout=120)
    assert r.returncode == 2 and len(r.stderr.strip().splitlines()) == 1 and "Traceback" not in r.stderr


@pytest.mark.slow
def test_the_default_single_study_reproduces_the_docs_kitti_edge4px_row(real_rigs, tmp_path, capsys):
    out = tmp_path / "single.jsonl"
    argv = ["study", "objectives", "--data", str(real_rigs), "--mode", "single", "--rigs", "kitti",
            "--objectives", "edge4px", "--out", str(out)]
    assert main(argv) == 0
    assert main(argv) == 0  # resumed: nothing left to measure
    assert "wrote 0 measurements" in capsys.readouterr().out
    assert main(["study", "summarise", "single", str(out)]) == 0
    rows = capsys.readouterr().out.splitlines()
    assert rows[2:] == ["| edge4px | kitti | 3 | 0.09 / 5.7 | 1.14 / 9.2 | 2/6 |"]  # docs/objective-study.md
