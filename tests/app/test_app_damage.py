"""A damaged session still opens in the app: a run whose trace is missing or truncated is marked unavailable (the
others stay viewable), a session.json rebuilt from the history opens with a notice, a stored NaN step is replaced."""

from __future__ import annotations

import json

import numpy as np
from raw_ws import RawClient, notification

from calib_app.app.controller import SessionController
from calib_app.app.server import CalibApp
from calib_app.sessions import LAST_GOOD_FILE, Session


def _two_runs(new_session):
    ctl = SessionController.open(new_session())
    for _ in range(2):
        trace, seconds = ctl.run_retrieval("oracle", "fine")
        ctl.finish_run(trace, "oracle", "fine", seconds)
    return ctl.session


def test_a_missing_or_truncated_trace_makes_that_run_unavailable(new_session, oracle) -> None:
    session = _two_runs(new_session)
    data = (session.path / "traces" / "run_002.npz").read_bytes()
    (session.path / "traces" / "run_002.npz").write_bytes(data[: len(data) // 3])  # the viewed one
    ctl = SessionController.open(Session.open(session.name, session.path.parent))
    assert ctl.runs() == ["run_001"] and ctl.run_id == "run_001" and ctl.n_iterations > 0
    assert any("run_002 is unavailable: its trace cannot be read" in n for n in ctl.notes)
    (session.path / "traces" / "run_001.npz").unlink()
    ctl = SessionController.open(Session.open(session.name, session.path.parent))
    assert ctl.runs() == [] and ctl.trace is None and ctl.iteration == 0
    assert any("run_001 is unavailable: its trace traces/run_001.npz is missing" in n for n in ctl.notes)
    ctl.session.claim()
    app = CalibApp(ctl, host="127.0.0.1", port=0)
    try:
        assert "run_001 unavailable" in app.gui.md_session.content and app.gui.dd_trace.value == "(none)"
    finally:
        app.stop()


def test_a_session_rebuilt_from_history_opens_in_the_app(new_session, oracle) -> None:
    session = _two_runs(new_session)
    T = session.matrix("T_estimate")
    (session.path / "session.json").write_text('{"format": 1, "view": null')
    (session.path / LAST_GOOD_FILE).unlink()
    ctl = SessionController.open(Session.open(session.name, session.path.parent))
    assert ctl.runs() == ["run_001", "run_002"] and ctl.run_id == "run_002"
    assert any("rebuilt from history.jsonl" in n for n in ctl.notes)
    np.testing.assert_allclose(ctl.T_current, T)
    assert ctl.scene.camera.width > 0 and ctl.scene.T_init is None  # camera re-read from the intrinsics file
    ctl.session.claim()
    app = CalibApp(ctl, host="127.0.0.1", port=0)
    try:
        assert "note: " in app.gui.md_session.content and "rebuilt from history.jsonl" in app.gui.md_session.content
        client = RawClient(app.port)
        assert client.wait_for(notification("Session", "rebuilt from history.jsonl"))
        client.close()
    finally:
        app.stop()


def test_a_stored_nan_step_falls_back_to_the_default(new_session) -> None:
    session = new_session()
    state = json.loads((session.path / "session.json").read_text())
    state["extra"].update(rotation_step_deg=float("nan"), translation_step_m=1e308)
    (session.path / "session.json").write_text(json.dumps(state))
    ctl = SessionController.open(Session.open(session.name, session.path.parent))
    assert (ctl.rotation_step_deg, ctl.translation_step_m) == (0.1, 0.01)
    assert sum("is not one of the offered steps" in n for n in ctl.notes) == 2
    before = ctl.T_current.copy()
    ctl.nudge("yaw", +1)
    assert np.all(np.isfinite(ctl.T_current)) and not np.array_equal(ctl.T_current, before)
