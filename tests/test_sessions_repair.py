"""Sessions that survive damage: a field-by-field check of session.json with clear errors, its rebuild from the
last good copy or from history.jsonl, and (with the app's controller) a run whose trace is missing or truncated."""

from __future__ import annotations

import json
import re
from pathlib import Path

import numpy as np
import pytest

from calib_app.errors import InputError
from calib_app.session_state import check_state
from calib_app.sessions import LAST_GOOD_FILE, Session


@pytest.fixture()
def session(tmp_path: Path) -> Session:
    d = tmp_path / "in"
    d.mkdir()
    files = {kind: d / name for kind, name in (("cloud", "scan.bin"), ("image", "img.png"), ("intrinsics", "c.yaml"))}
    for f in files.values():
        f.write_bytes(b"x")
    return Session.create("s1", root=tmp_path / "sessions", method="edge", schedule="fine", **files)


def _state(session: Session) -> dict:
    return json.loads((session.path / "session.json").read_text())


@pytest.mark.parametrize("field, value, message", [
    ("view", None, "view: expected an object, got NoneType"),
    ("runs", "run_001", "runs: expected a list, got str"),
    ("runs", [{"id": "run_001", "trace": "/etc/passwd", "method": "edge", "schedule": "fine",
               "T_cam_lidar": np.eye(4).tolist()}], "runs[0].trace: expected a path inside the session folder"),
    ("runs", [{"id": "../x"}], "runs[0].id: expected run_NNN"),
    ("T_current", [[1, 0], [0, 1]], "T_current: expected a finite 4x4 matrix"),
    ("T_current", [[float("nan")] * 4] * 4, "T_current: expected a finite 4x4 matrix"),
    ("undo", [None], "undo[0]: expected a finite 4x4 matrix"),
    ("inputs", {"secret": "/etc/shadow"}, "inputs.secret: unknown input"),
    ("view", {"run": None, "iteration": -3}, "view.iteration: expected a whole number >= 0"),
    ("camera", {"width": 10, "height": 10, "K": "eye"}, "camera.K: expected a finite 3x3 matrix"),
    ("accepted", {"time": "now"}, "accepted.T_cam_lidar: expected a finite 4x4 matrix"),
    ("format", 7, "format 7, expected 1"),
])
def test_each_wrong_field_is_named(session: Session, field, value, message) -> None:
    state = _state(session)
    state[field] = value
    with pytest.raises(InputError, match="session.json: .*" + re.escape(message)):
        check_state(state, session.path / "session.json")


def test_a_good_state_passes(session: Session) -> None:
    assert check_state(_state(session), "session.json")["name"] == "s1"


def test_a_truncated_session_json_comes_back_from_the_last_good_copy(session: Session) -> None:
    session.update(method="auto")   # the second save: session.json.bak holds the first
    T = np.eye(4)
    T[0, 3] = 0.25
    session.update(T_current=T)     # bak: method auto; current: also T
    text = (session.path / "session.json").read_text()
    (session.path / "session.json").write_text(text[: len(text) // 2])
    s = Session.open("s1", session.path.parent)
    assert s.state["method"] == "auto" and s.notes and "restored the last good copy" in s.notes[0]
    assert list(session.path.glob("session.json.damaged-*"))           # the damaged file is kept
    check_state(_state(s), "session.json")                               # and a valid one written


def test_without_a_good_copy_the_state_is_rebuilt_from_the_history(session: Session) -> None:
    T = np.eye(4)
    T[1, 3] = -0.5
    session.log("nudge", T_cam_lidar=T, axis="y", amount=-0.5)
    session.log("accept", T_cam_lidar=T)
    (session.path / "traces").mkdir()
    (session.path / "traces" / "run_001.npz").write_bytes(b"")
    session.add_run("run_001", method="edge", schedule="fine", T_cam_lidar=T, seconds=1.5, n_iterations=4)
    session.log("nudge", T_cam_lidar=2 * np.eye(4) - np.eye(4), axis="x", amount=0.0)
    (session.path / "session.json").write_text('{"format": 1, "runs": "oops"}')
    (session.path / LAST_GOOD_FILE).unlink()
    s = Session.open("s1", session.path.parent)
    assert "rebuilt from history.jsonl" in s.notes[0] and "runs: expected a list" in s.notes[0]
    assert [r["id"] for r in s.state["runs"]] == ["run_001"] and s.state["runs"][0]["n_iterations"] == 4
    np.testing.assert_array_equal(s.matrix("T_estimate"), T)
    np.testing.assert_array_equal(s.matrix("T_current"), np.eye(4))     # the last edit's result
    np.testing.assert_array_equal(s.state["accepted"]["T_cam_lidar"], T)
    assert s.state["inputs"]["cloud"].endswith("scan.bin") and s.state["method"] == "edge"
    check_state(_state(s), "session.json")


def test_a_missing_session_json_is_rebuilt_too(session: Session) -> None:
    (session.path / "session.json").unlink()
    (session.path / LAST_GOOD_FILE).unlink(missing_ok=True)
    s = Session.open("s1", session.path.parent)
    assert "rebuilt" in s.notes[0] and (session.path / "session.json").is_file()


def test_a_half_created_folder_says_what_it_is(session: Session) -> None:
    half = session.path.parent / "half"
    half.mkdir()
    with pytest.raises(InputError, match="no session 'half'"):
        Session.open("half", session.path.parent)
    files = {k: v for k, v in session.state["inputs"].items()}
    with pytest.raises(InputError, match="exists but holds no session"):
        Session.create("half", root=session.path.parent, **files)


def test_a_folder_given_as_an_input_file_is_named_as_such(session: Session, tmp_path: Path) -> None:
    files = dict(session.state["inputs"], cloud=str(tmp_path))
    with pytest.raises(InputError, match="is a folder, not a file \\(given as the cloud\\)"):
        Session.create("other", root=session.path.parent, **files)


def test_a_sessions_root_that_is_a_file_is_refused(session: Session, tmp_path: Path) -> None:
    (tmp_path / "afile").write_text("x")
    with pytest.raises(InputError, match="sessions folder is a file"):
        Session.create("x", root=tmp_path / "afile", **session.state["inputs"])
