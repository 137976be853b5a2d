"""The app's server as an attacker's websocket client sees it: connection checks (Host, Origin, token), values the
controls do not offer (the dropdown attack, NaN and huge numbers, extra properties), and the notifications that
tell the user what failed. A real CalibApp on a free port; a raw websocket client (tests/app/raw_ws.py)."""

from __future__ import annotations

import json
import time
import urllib.request

import numpy as np
import pytest
import websockets.exceptions
from raw_ws import RawClient, connect, notification

from calib_app.app.controller import SessionController
from calib_app.app.controls import handle_id
from calib_app.errors import InputError


def _app(session, **kw):
    from calib_app.app.server import CalibApp

    session.claim()
    return CalibApp(SessionController.open(session), host="127.0.0.1", port=0, **kw)


@pytest.fixture
def app(new_session, oracle):
    a = _app(new_session())
    yield a
    a.stop()


@pytest.fixture
def client(app):
    c = RawClient(app.port)
    end = time.monotonic() + 10
    while not app.server.get_clients() and time.monotonic() < end:
        c.receive(0.1)
    assert app.server.get_clients(), "the raw client was never counted as connected"
    yield c
    c.close()


def _refused(port: int, **kw) -> int:
    with pytest.raises(websockets.exceptions.InvalidStatus) as e:
        connect(port, **kw).close()
    return e.value.response.status_code


# ------------------------------------------------------------------------------------------------- connections
def test_a_foreign_origin_or_host_is_refused_and_the_served_address_accepted(app) -> None:
    port = app.port
    assert _refused(port, origin="http://evil.example") == 403
    assert _refused(port, origin=f"http://evil.example:{port}", host=f"evil.example:{port}") == 403  # DNS rebinding
    assert _refused(port, origin=f"http://localhost:{port + 1}") == 403
    assert _refused(port, origin=f"http://127.0.0.1:{port}") == 403  # the Host says localhost: not the same
    for host in ("localhost", "127.0.0.1"):
        connect(port, origin=f"http://{host}:{port}", host=f"{host}:{port}").close()
    connect(port, origin=None).close()  # not a browser (browsers always send one)
    with pytest.raises(urllib.error.HTTPError) as e:  # the page itself too
        urllib.request.urlopen(urllib.request.Request(f"http://127.0.0.1:{port}/",
                                                      headers={"Host": "evil.example"}), timeout=10)
    assert e.value.code == 403


def test_allow_origin_adds_one_origin(new_session, oracle) -> None:
    a = _app(new_session(), allow_origins=("http://localhost:9000",))
    try:
        connect(a.port, origin="http://localhost:9000", host="localhost:9000").close()
        assert _refused(a.port, origin="http://localhost:9001") == 403
    finally:
        a.stop()
    with pytest.raises(InputError, match="--allow-origin"):
        _app(new_session("t"), allow_origins=("localhost:9000/path",))


def test_a_token_is_required_when_one_is_set_and_compared_exactly(new_session, oracle) -> None:
    from calib_app.app.guard import Access

    assert Access.for_host("0.0.0.0").token and Access.for_host("192.168.1.5").token
    assert Access.for_host("127.0.0.1").token is None
    a = _app(new_session(), token="s3cret-token")
    try:
        port = a.port
        assert a.url.endswith("/?token=s3cret-token")
        assert _refused(port) == 403
        assert _refused(port, path="/?token=s3cret-tokem") == 403
        assert _refused(port, cookie="calib_app_token=wrong") == 403
        connect(port, path="/?token=s3cret-token").close()
        connect(port, cookie="calib_app_token=s3cret-token").close()
        with urllib.request.urlopen(a.url, timeout=10) as r:  # the page sets the cookie the websocket then carries
            cookie = r.headers["Set-Cookie"]
        assert cookie.startswith("calib_app_token=s3cret-token") and "HttpOnly" in cookie and "Strict" in cookie
        with pytest.raises(urllib.error.HTTPError):
            urllib.request.urlopen(f"http://localhost:{port}/", timeout=10)
    finally:
        a.stop()


def test_a_taken_port_is_a_clear_error(app, new_session) -> None:
    from calib_app.app.server import CalibApp

    other = new_session("other")
    other.claim()
    with pytest.raises(InputError, match=f"port {app.port} on 127.0.0.1 is in use"):
        CalibApp(SessionController.open(other), host="127.0.0.1", port=app.port)
    other.release()


# ------------------------------------------------------------------------------------------------------ values
def test_every_input_is_registered_with_a_spec(app) -> None:
    inputs = set(app.server.gui._gui_input_handle_from_uuid)
    assert inputs and all(app.gui.controls.known(uuid) for uuid in inputs)


def test_the_dropdown_attack_reads_nothing_and_changes_nothing(app, client, monkeypatch) -> None:
    import calib_app.retrieval.schedule as schedule

    opened = []
    real = schedule.load_schedule
    monkeypatch.setattr(schedule, "load_schedule", lambda s, *a, **k: (opened.append(s), real(s, *a, **k))[1])
    g = app.gui
    before = json.loads((app.ctl.session.path / "session.json").read_text())["schedule"]
    client.set_value(handle_id(g.dd_schedule), "/etc/shadow")
    assert client.wait_for(notification("Refused", "Schedule: '/etc/shadow' is not one of its options"))
    client.set_value(handle_id(g.btn_run), True)
    end = time.monotonic() + 60
    while (app.running or not app.ctl.runs()) and time.monotonic() < end:
        time.sleep(0.05)
    assert app.wait_idle(30)
    assert g.dd_schedule.value == before and app.ctl.schedule == before and "/etc/shadow" not in opened
    assert json.loads((app.ctl.session.path / "session.json").read_text())["schedule"] == before
    assert app.ctl.session.state["runs"][-1]["schedule"] == before  # the run used the offered schedule
    assert "/etc/shadow" not in (app.ctl.session.path / "history.jsonl").read_text()


@pytest.mark.parametrize("name, value, why", [
    ("dd_rstep", "nan", "not one of its options"), ("dd_tstep", "1e308", "not one of its options"),
    ("sl_blend", float("nan"), "not a finite number"), ("sl_blend", 1e308, "outside 0..1"),
    ("sl_iter", 10 ** 9, "outside 0..0"), ("sl_psize", 2.5, "not a whole number"), ("cb_edges", "yes", "true or"),
    ("dd_method", ["edge"], "not one of its options")])
def test_values_outside_a_control_are_refused(app, client, name, value, why) -> None:
    handle = getattr(app.gui, name)
    before, steps = handle.value, (app.ctl.rotation_step_deg, app.ctl.translation_step_m)
    client.set_value(handle_id(handle), value)
    assert client.wait_for(notification("Refused", why)), app.rejected
    assert app.wait_idle(30)
    assert handle.value == before and (app.ctl.rotation_step_deg, app.ctl.translation_step_m) == steps
    extra = app.ctl.session.state["extra"]
    assert all(np.isfinite(v) for k, v in extra.items() if k.endswith("_step_deg") or k.endswith("_step_m"))


def test_a_valid_value_still_works_and_other_properties_cannot_be_set(app, client) -> None:
    g = app.gui
    client.set_value(handle_id(g.dd_rstep), "0.5", options=["0.5", "/etc/shadow"])
    assert client.wait_for(notification("Refused", "only a control's value may be set"))
    client.send("GuiUpdateMessage", uuid=handle_id(g.btn_run), updates={"update_cb": 1})
    assert client.wait_for(notification("Refused", "only a control's value may be set"))
    client.set_value(handle_id(g.dd_rstep), "0.5")
    end = time.monotonic() + 20
    while app.ctl.rotation_step_deg != 0.5 and time.monotonic() < end:
        time.sleep(0.05)
    assert app.ctl.rotation_step_deg == 0.5 and g.dd_rstep.options[-1] != "/etc/shadow"
    client.send("TransformControlsUpdateMessage", name="/estimate", wxyz=[float("nan"), 0, 0, 0],
                position=[0.0, 0.0, 0.0], owner="")
    assert client.wait_for(notification("Refused", "gizmo"))
    assert np.all(np.isfinite(app.ctl.T_current))


def test_the_controller_refuses_what_the_gui_would_not_offer(app) -> None:
    with pytest.raises(ValueError, match="rotation step"):
        app.ctl.set_steps(float("nan"), None)
    with pytest.raises(ValueError, match="translation step"):
        app.ctl.set_steps(None, 1e308)
    with pytest.raises(ValueError, match="unknown schedule"):
        app.ctl.set_method(None, "/etc/passwd")
    with pytest.raises(ValueError, match="unknown schedule"):
        app.ctl.run_retrieval("oracle", "/etc/passwd")


# ------------------------------------------------------------------------------------------------ notifications
def test_a_failed_save_is_shown_and_a_good_one_reported(app, client) -> None:
    blocker = app.ctl.session.calibration_path
    blocker.mkdir()  # the path is a folder: the write must fail
    (blocker / "x").write_text("x")
    client.set_value(handle_id(app.gui.btn_save), True)
    assert client.wait_for(notification("Save failed", "calibration.yaml"))
    assert app.wait_idle(30)
    assert "**save failed**" in app.gui.md_saved.content and app.ctl.session.state["saved"] is None
    (blocker / "x").unlink()
    blocker.rmdir()
    client.set_value(handle_id(app.gui.btn_save), True)
    assert client.wait_for(notification("Saved", "calibration.yaml"))
    assert app.wait_idle(30)
    assert blocker.is_file() and "saved to" in app.gui.md_saved.content


def test_failures_of_run_open_and_nudge_reach_the_client(app, client, new_session, monkeypatch) -> None:
    from calib_app.app import engine

    monkeypatch.setattr(engine, "run", lambda *a, **k: (_ for _ in ()).throw(RuntimeError("scorer exploded")))
    client.set_value(handle_id(app.gui.btn_run), True)
    assert client.wait_for(notification("Run failed", "scorer exploded"))

    broken = new_session("broken")
    broken.state["inputs"]["cloud"] = str(broken.path / "gone.bin")
    broken.save()
    app.gui.dd_session.options = ("s", "broken")
    client.set_value(handle_id(app.gui.dd_session), "broken")
    client.set_value(handle_id(app.gui.btn_open), True)
    assert client.wait_for(notification("Open session failed", "gone.bin"))
    assert app.wait_idle(30) and app.ctl.session.name == "s"

    monkeypatch.setattr(app.ctl, "nudge", lambda *a: (_ for _ in ()).throw(ValueError("cannot nudge")))
    client.set_value(handle_id(app.gui.nudge_buttons["yaw"]), "Yaw +")
    assert client.wait_for(notification("Error", "cannot nudge"))


def test_without_its_hook_the_server_refuses_to_start(new_session, oracle, monkeypatch) -> None:
    from types import SimpleNamespace

    from calib_app.app import guard

    monkeypatch.setattr(guard, "ws_server", SimpleNamespace(serve=object))  # viser would open it unwrapped
    with pytest.raises(guard.GuardNotInstalled):
        _app(new_session())
