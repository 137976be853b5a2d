"""OS errors as one clear line and exit code 2, checked before any work, as an unprivileged user where root would
pass (tests/unprivileged.py): unreadable inputs, unwritable outputs, a folder where a file is expected, a file
where a folder is expected, a sessions root that is not writable; nothing half-written."""

from __future__ import annotations

import time
from pathlib import Path

import cv2
import numpy as np
import pytest
from unprivileged import as_root, locked, preload_package, run_cli, shared_dir, world_readable

from calib_app.cli import main

CAMERA_INFO = """image_width: 64
image_height: 48
camera_matrix: {rows: 3, cols: 3, data: [50.0, 0.0, 31.5, 0.0, 50.0, 23.5, 0.0, 0.0, 1.0]}
distortion_model: plumb_bob
distortion_coefficients: {rows: 1, cols: 5, data: [0.0, 0.0, 0.0, 0.0, 0.0]}
"""
T_TEXT = "0 -1 0 0\n0 0 -1 0\n1 0 0 0\n0 0 0 1\n"


@pytest.fixture(scope="module")
def work():
    """Inputs of a tiny frame in a folder ``nobody`` can read, and one overlay run as ourselves (which also loads
    every module the commands need before the forked children drop privileges)."""
    with shared_dir() as d:
        rng = np.random.default_rng(0)
        pts = np.c_[rng.uniform(5, 20, 2000), rng.uniform(-5, 5, 2000), rng.uniform(-1, 2, 2000)].astype(np.float32)
        np.save(d / "cloud.npy", pts)
        cv2.imwrite(str(d / "image.png"), rng.integers(0, 255, (48, 64, 3), dtype=np.uint8))
        (d / "cam.yaml").write_text(CAMERA_INFO)
        (d / "T.txt").write_text(T_TEXT)
        world_readable(*d.iterdir())
        (d / "w").mkdir()
        (d / "w").chmod(0o777)  # where nobody may write
        assert main(_overlay(d, d / "warm.png")) == 0
        assert preload_package() > 50  # every module a command may import later, before the children fork
        yield d


def _overlay(d: Path, out: Path, cloud: str = "cloud.npy") -> list[str]:
    return ["overlay", "--cloud", str(d / cloud), "--image", str(d / "image.png"), "--intrinsics",
            str(d / "cam.yaml"), "--extrinsic", str(d / "T.txt"), "--out", str(out)]


def _calibrate(d: Path, out: Path, trace: Path | None = None) -> list[str]:
    return (["calibrate", "--cloud", str(d / "cloud.npy"), "--image", str(d / "image.png"), "--intrinsics",
             str(d / "cam.yaml"), "--init", str(d / "T.txt"), "--method", "edge", "--out", str(out)]
            + ([] if trace is None else ["--trace", str(trace)]))


def _one_line(err: str, *parts: str) -> None:
    lines = [line for line in err.splitlines() if line.strip()]
    assert len(lines) == 1 and "Traceback" not in err, err
    assert all(p in lines[0] for p in parts), lines[0]


def test_an_overlay_as_nobody_works_where_it_may(work: Path) -> None:
    code, stdout, err = run_cli(_overlay(work, work / "w" / "o.png"))
    assert code == 0 and (work / "w" / "o.png").is_file() and "wrote" in stdout, err


def test_an_unreadable_input_is_named(work: Path) -> None:
    locked_cloud = work / "secret.npy"
    locked_cloud.write_bytes((work / "cloud.npy").read_bytes())
    locked(locked_cloud)
    if as_root():
        assert locked_cloud.read_bytes()  # root would read it: the child below runs as nobody
    code, _, err = run_cli(_overlay(work, work / "w" / "nope.png", cloud="secret.npy"))
    assert code == 2
    _one_line(err, "calib-app overlay: error:", str(locked_cloud), "permission denied")
    assert not (work / "w" / "nope.png").exists()


def test_serve_names_an_unreadable_input(work: Path) -> None:
    secret = work / "secret.png"
    secret.write_bytes((work / "image.png").read_bytes())
    locked(secret)
    root = work / "w" / "sessions_serve"
    code, _, err = run_cli(["serve", "--port", "0", "--session", "s", "--cloud", str(work / "cloud.npy"), "--image",
                            str(secret), "--intrinsics", str(work / "cam.yaml"), "--sessions-root", str(root)])
    assert code == 2
    _one_line(err, str(secret), "permission denied")
    assert not (root / "s").exists()


def test_an_unwritable_out_folder_is_refused_before_any_work(work: Path) -> None:
    ro = locked(_mkdir(work / "readonly"))
    code, _, err = run_cli(_overlay(work, ro / "o.png"))
    assert code == 2
    _one_line(err, str(ro / "o.png"), "is not writable")
    t0 = time.perf_counter()
    code, _, err = run_cli(_calibrate(work, ro / "calib.yaml", work / "w" / "t" / "trace.npz"))
    assert code == 2 and time.perf_counter() - t0 < 30  # nothing was computed
    _one_line(err, "calib.yaml", "is not writable")
    assert not (work / "w" / "t").exists()


def test_an_unwritable_trace_folder_is_refused_and_no_calibration_written(work: Path) -> None:
    ro = locked(_mkdir(work / "readonly2"))
    out = work / "w" / "calib_ok.yaml"
    code, _, err = run_cli(_calibrate(work, out, ro / "trace.npz"))
    assert code == 2
    _one_line(err, "trace.npz", "is not writable")
    assert not out.exists()


def test_a_folder_as_out_or_a_file_as_its_parent(work: Path) -> None:
    folder = _mkdir(work / "out.png")
    code, _, err = run_cli(_overlay(work, folder))
    assert code == 2
    _one_line(err, "--out is a folder")
    code, _, err = run_cli(_overlay(work, work / "T.txt" / "o.png"))
    assert code == 2
    _one_line(err, "T.txt is a file, not a folder")
    code, _, err = run_cli(_overlay(work, work / "w" / "x.png", cloud="."))
    assert code == 2


def test_a_folder_given_as_an_input(work: Path) -> None:
    _mkdir(work / "dir.npy")
    code, _, err = run_cli(_overlay(work, work / "w" / "x.png", cloud="dir.npy"))
    assert code == 2
    _one_line(err, "dir.npy", "is a folder, not a file")


def test_a_sessions_root_that_is_not_writable(work: Path, monkeypatch) -> None:
    # The forked child drops to nobody inside a checkout it may not be able to enter (a clone in an owner-only
    # folder): looking for the shipped checkpoint there would fail first, rightly. That is not this case, so the
    # child is told there is none before it forks.
    monkeypatch.setattr("calib_app.app.engine.checkpoint_path", lambda: None)
    root = locked(_mkdir(work / "sessions_ro"))
    serve = ["serve", "--port", "0", "--session", "s", "--cloud", str(work / "cloud.npy"),
             "--image", str(work / "image.png"), "--intrinsics", str(work / "cam.yaml"), "--sessions-root"]
    code, _, err = run_cli(serve + [str(root)])
    assert code == 2
    _one_line(err, str(root), "not writable")
    code, _, err = run_cli(serve + [str(root / "sub")])
    assert code == 2
    _one_line(err, "sessions", "permission denied")


def test_a_session_folder_that_is_not_writable(work: Path) -> None:
    from calib_app.sessions import Session

    root = _mkdir(work / "sessions_shared")
    s = Session.create("theirs", root=root, cloud=work / "cloud.npy", image=work / "image.png",
                       intrinsics=work / "cam.yaml")
    world_readable(s.path, *s.path.iterdir())
    code, _, err = run_cli(["serve", "--port", "0", "--session", "theirs", "--sessions-root", str(root)])
    assert code == 2
    _one_line(err, str(s.path), "the session folder is not writable")


def test_an_overwrite_keeps_the_mode_and_a_symlink(work: Path) -> None:
    target = work / "private.png"
    target.write_bytes(b"old")
    target.chmod(0o600)
    link = work / "link.png"
    link.symlink_to(target)
    assert main(_overlay(work, link)) == 0
    assert link.is_symlink() and target.stat().st_mode & 0o777 == 0o600 and target.read_bytes()[:4] == b"\x89PNG"


def _mkdir(p: Path) -> Path:
    p.mkdir()
    p.chmod(0o755)
    return p
