"""calib-app serve / demo: every bad input exits 2 with one line naming the problem, and no session is left behind."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]


def run(tmp_path: Path, *args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "calib_app", *args], cwd=REPO, capture_output=True, text=True,
                          timeout=120, env={**os.environ, "CALIB_APP_SESSIONS": str(tmp_path / "sessions")})


@pytest.mark.slow
def test_bad_inputs_exit_2_without_traceback(tmp_path: Path, demo_inputs) -> None:
    k = [f"--{kind}={demo_inputs.state['inputs'][kind]}" for kind in ("cloud", "image", "intrinsics")]  # valid files
    (tmp_path / "a.bin").write_bytes(b"x" * 13)  # not a multiple of 16 bytes
    (tmp_path / "b.png").write_bytes(b"not a png")
    cases = ((["serve"], "give --session"),
             (["serve", "--session", "../x"], "not allowed"),
             (["serve", "--session", "nope"], "no session 'nope'"),
             (["serve", "--cloud", str(tmp_path / "a.bin")], "missing --image, --intrinsics"),
             (["serve", "--cloud", str(tmp_path / "a.bin"), "--image", str(tmp_path / "b.png"), "--intrinsics",
               str(tmp_path / "c.yaml")], "a.bin"),
             (["serve", "--session", "x", "--init", "t.txt"], "--init only applies to a new session"),
             (["serve", "--session", "x", "--port", "70000"], "--port must be"),
             (["serve", "--session", "x", "--ego-speed", "9"], "--ego-speed only applies to a new session"),
             (["serve", *k, "--ego-speed", "auto"], "one known speed"),
             (["serve", *k, "--ego-speed", "9", "--sweep-hz", "0"], "--sweep-hz must be > 0"),
             (["demo", "--session", "a/b"], "not allowed"),
             (["serve", "--cloud", str(REPO / "nope.bin"), "--image", "x", "--intrinsics", "y"], "nope.bin"))
    for args, needle in cases:
        r = run(tmp_path, *args)
        assert r.returncode == 2, (args, r.stdout, r.stderr)
        assert needle in r.stderr and "Traceback" not in r.stderr, (args, r.stderr)
        assert len(r.stderr.strip().splitlines()) == 1, (args, r.stderr)
    assert not (tmp_path / "sessions").exists() or not any((tmp_path / "sessions").iterdir())


@pytest.mark.slow
def test_a_taken_port_exits_2_and_says_so(tmp_path: Path, demo_inputs) -> None:
    import socket

    k = [f"--{kind}={demo_inputs.state['inputs'][kind]}" for kind in ("cloud", "image", "intrinsics")]
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        port = s.getsockname()[1]
        r = run(tmp_path, "serve", "--session", "p", *k, "--port", str(port))
    assert r.returncode == 2 and "Traceback" not in r.stderr, r.stderr
    assert f"port {port} on 127.0.0.1 is in use" in r.stderr
    assert len(r.stderr.strip().splitlines()) == 1, r.stderr


def test_serve_rig_with_copy_inputs_makes_a_session_that_holds_its_files(real_rigs, tmp_path: Path,
                                                                          monkeypatch) -> None:
    """``serve --rig DIR --copy-inputs``: every frame's cloud, image and intrinsics copied into the session."""
    from calib_app.app import launch
    from calib_app.cli import main
    from calib_app.sessions import Session

    monkeypatch.setattr(launch, "start_app", lambda session, **kw: "app")
    monkeypatch.setattr(launch, "serve_forever", lambda app, what="session": 0)
    root = tmp_path / "sessions"
    assert main(["serve", "--rig", str(real_rigs / "tri_dgp_scene_01"), "--camera", "CAMERA_01", "--copy-inputs",
                 "--session", "tri", "--sessions-root", str(root)]) == 0
    rig = Session.open("tri", root).state["rig"]
    files = [f["cloud"] for f in rig["frames"]] + [v[k] for f in rig["frames"] for v in f["views"].values()
                                                   for k in ("image", "intrinsics")]
    assert len(files) == 9 and all(f.startswith(str(root / "tri" / "inputs")) and Path(f).is_file() for f in files)
