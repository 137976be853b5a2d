"""`calib-app synth` from the command line: output, progress bar, and exit code 2 on bad input."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest

from calib_app.cli import main


def test_synth_command_writes_a_dataset(tmp_path, capsys):
    rc = main(["synth", "--out", str(tmp_path / "ds"), "--frames-per-sequence", "1", "--seed", "2",
               "--lidar", "vlp32", "--camera", "wide", "--layout", "parking"])
    assert rc == 0
    out, err = capsys.readouterr()
    assert "wrote 1 frames" in out and "frames/s" in out
    assert "synth" in err  # the tqdm bar goes to stderr
    scan = np.fromfile(tmp_path / "ds" / "sequences" / "00" / "velodyne" / "000000.bin", dtype="<f4").reshape(-1, 4)
    assert 10_000 < scan.shape[0] <= 32 * 1800
    assert "layouts:\n  '00': parking" in (tmp_path / "ds" / "synth.yaml").read_text()


@pytest.mark.parametrize("make_args, needle", [
    (lambda d: ["--out", str(d / "file.txt")], "is not a folder"),
    (lambda d: ["--out", str(d / "full")], "not empty"),
    (lambda d: ["--out", str(d / "new"), "--sequences", "0"], "--sequences"),
    (lambda d: ["--out", str(d / "new"), "--frames-per-sequence", "-3"], "--frames-per-sequence"),
    (lambda d: ["--out", str(d / "new"), "--workers", "0"], "--workers"),
])
def test_bad_input_exits_2_with_one_line(tmp_path, capsys, make_args, needle):
    (tmp_path / "file.txt").write_text("not a folder")
    (tmp_path / "full").mkdir()
    (tmp_path / "full" / "keep.txt").write_text("user data")
    rc = main(["synth", *make_args(tmp_path)])
    assert rc == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("calib-app synth: error:") and needle in err[0]
    assert not (tmp_path / "new").exists()
    assert (tmp_path / "full" / "keep.txt").read_text() == "user data"
    assert sorted(p.name for p in (tmp_path / "full").iterdir()) == ["keep.txt"]


def test_unknown_lidar_is_an_argparse_error_exit_2(tmp_path):
    r = subprocess.run([sys.executable, "-m", "calib_app", "synth", "--out", str(tmp_path / "x"), "--lidar", "hdl32"],
                       capture_output=True, text=True)
    assert r.returncode == 2 and "invalid choice" in r.stderr
