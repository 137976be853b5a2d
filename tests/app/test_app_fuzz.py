"""Fuzzing the running app over raw websockets for a bounded time: random and mutated messages for every GUI
control (and the other message kinds a client can send), against a server on 127.0.0.1 in its own process. Then:
the server is still up and serving, session.json is valid and opens without repair, and the server opened or
changed no file outside the session folder except its own program files (tests/app/fuzz_server.py records them).
First every control gets each kind of bad value once, then random messages for ``CALIB_APP_FUZZ_SECONDS`` (default 15;
seed ``CALIB_APP_FUZZ_SEED``, default 0)."""

from __future__ import annotations

import json
import os
import random
import subprocess
import sys
import time
from pathlib import Path

import msgspec
import pytest
import websockets.exceptions
from raw_ws import RawClient

import calib_app
from calib_app.mafree import native
from calib_app.session_state import check_state
from calib_app.sessions import Session

HERE = Path(__file__).parent
REPO = Path(calib_app.__file__).resolve().parent.parent
NASTY_STRINGS = ["/etc/passwd", "../../../../etc/shadow", "~/.ssh/id_rsa", "", "\x00", "A" * 5000, "paper\n",
                 "fine/../../x.yaml", "%2e%2e/", "C:\\Windows", "{{7*7}}", "run_001/../../x", "demo", "0.1 "]
NASTY_VALUES = [float("nan"), float("inf"), float("-inf"), 1e308, -1e308, 2 ** 63 - 1, -(2 ** 63), 0, -1, 0.5,
                None, True, False, [], {}, [1, 2], {"value": 1}, b"\xff\xfe"]
EXTRA_KEYS = ["options", "min", "max", "update_cb", "removed", "disabled", "visible", "label", "sync_cb", "step"]
OTHER_TYPES = ["TransformControlsUpdateMessage", "FileTransferStartUpload", "FileTransferPart", "GuiFormSubmitMessage",
               "GuiButtonHoldMessage", "CommandTriggerMessage", "ViewerCameraMessage", "ScenePointerMessage",
               "GuiUpdateMessage", "NoSuchMessage", "SceneNodeClickMessage"]


def valid_value(rng: random.Random, c: dict):
    if "options" in c:
        return rng.choice(c["options"])
    if c["type"] in ("GuiButtonHandle",):
        return True
    if c["type"] == "GuiCheckboxHandle":
        return rng.random() < 0.5
    if "min" in c and "max" in c:
        v = rng.uniform(c["min"], c["max"])
        return round(v) if isinstance(c["min"], int) and isinstance(c["max"], int) else v
    return rng.choice(NASTY_VALUES)


def one_message(rng: random.Random, controls: dict) -> bytes | str:
    uuid = rng.choice(list(controls))
    c = controls[uuid]
    r = rng.random()
    if r < 0.30:  # a valid value (rarely a Run or Check press: they are slow on a busy machine)
        if c["type"] == "GuiButtonHandle" and rng.random() < 0.8:
            uuid = rng.choice([u for u, x in controls.items() if x["type"] != "GuiButtonHandle"])
        msg = {"type": "GuiUpdateMessage", "uuid": uuid, "updates": {"value": valid_value(rng, controls[uuid])}}
    elif r < 0.60:
        value = rng.choice(NASTY_STRINGS + NASTY_VALUES)
        msg = {"type": "GuiUpdateMessage", "uuid": uuid, "updates": {"value": value}}
    elif r < 0.72:
        msg = {"type": "GuiUpdateMessage", "uuid": uuid,
               "updates": {rng.choice(EXTRA_KEYS): rng.choice(NASTY_STRINGS + NASTY_VALUES)}}
    elif r < 0.80:
        msg = {"type": "GuiUpdateMessage", "uuid": rng.choice(NASTY_STRINGS), "updates": {"value": True}}
    elif r < 0.92:
        msg = {"type": rng.choice(OTHER_TYPES), "uuid": uuid, "name": rng.choice(["/estimate", "/cloud", "x"]),
               "wxyz": [rng.choice(NASTY_VALUES[:8]) for _ in range(4)],
               "position": [rng.choice(NASTY_VALUES[:8]) for _ in range(3)], "owner": "",
               "filename": rng.choice(NASTY_STRINGS), "mime_type": "text/plain", "part_count": rng.randint(0, 3),
               "size_bytes": rng.randint(0, 10 ** 6), "transfer_uuid": "t", "source_component_uuid": uuid}
    else:
        data = bytearray(msgspec.msgpack.encode({"type": "GuiUpdateMessage", "uuid": uuid,
                                                 "updates": {"value": valid_value(rng, c)}}))
        for _ in range(rng.randint(1, 4)):  # mutated bytes, or garbage, or a text frame
            data[rng.randrange(len(data))] = rng.randrange(256)
        return bytes(data) if rng.random() < 0.8 else rng.choice([os.urandom(rng.randint(1, 64)), "hello"])
    return msgspec.msgpack.encode(msg)


SWEEP = [{"value": v} for v in ("/etc/passwd", "../../../../etc/shadow", float("nan"), 1e308, None, [], True)]
SWEEP += [{"options": ["/etc/passwd"]}, {"value": 1, "update_cb": 0}]


def _send_all(port: int, messages, more) -> tuple[int, int]:
    """Send ``messages`` while ``more()``; reconnect when the server closes (a malformed frame ends that
    connection: viser's reader raises). Returns (sent, reconnects)."""
    sent = reconnects = 0
    client = RawClient(port)
    for data in messages:
        if not more():
            break
        try:
            client.send_raw(data)
            sent += 1
            if sent % 10 == 0:
                client.receive(0.01)
        except (websockets.exceptions.ConnectionClosed, OSError):
            reconnects += 1
            client = RawClient(port)
    client.close()
    return sent, reconnects


def _outside_allowed(line: str, session_dir: Path, inputs: list[str]) -> str | None:
    """The log line if it touched a file it must not: any write outside the session folder, or a read outside it
    that is not the program (Python, its libraries, calib_app itself) or a system pseudo-file."""
    event, mode, path = line.rstrip("\n").split("\t", 2)
    p = os.path.realpath(path)
    if p == str(session_dir) or p.startswith(str(session_dir) + os.sep):
        return None
    kernel_cache = os.path.realpath(native.cache_dir())  # the compiled projection kernel: program code too
    if p == kernel_cache and event == "os.mkdir":
        return None  # made if missing (exist_ok); nothing is written in it unless a build is needed
    if mode == "r":
        program = {sys.prefix, sys.base_prefix, sys.exec_prefix, str(REPO / "calib_app"), str(REPO / "static"),
                   kernel_cache}
        program |= {os.path.realpath(x) for x in program}
        if any(p.startswith(x + os.sep) for x in program) or p.startswith(("/proc/", "/sys/", "/dev/")):
            return None
        if p in inputs or p == str(session_dir.parent):
            return None
    if p.startswith(str(session_dir.parent.parent / "info.")):
        return None  # the test's own hand-over file, written by the harness
    return line


@pytest.mark.slow
def test_random_messages_leave_the_server_up_and_the_session_sound(demo_inputs, sessions_root, tmp_path) -> None:
    src = demo_inputs
    session = Session.create("fuzz", root=sessions_root, **{k: src.state["inputs"][k] for k in
                                                             ("cloud", "image", "intrinsics")},
                             camera=src.camera(), T_init=src.matrix("T_init"), method="edge", schedule="fine")
    info_path, log_path = tmp_path / "info.json", tmp_path / "access.log"
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(REPO), os.environ.get("PYTHONPATH", "")]))
    err_path = tmp_path / "server_stderr.txt"  # a file, not a pipe: a full pipe would stall the server's writes
    err_file = open(err_path, "wb")
    proc = subprocess.Popen([sys.executable, str(HERE / "fuzz_server.py"), str(sessions_root), "fuzz",
                             str(info_path), str(log_path)], env=env, stdout=subprocess.DEVNULL,
                            stderr=err_file)
    try:
        end = time.monotonic() + 120
        while not info_path.exists() and proc.poll() is None and time.monotonic() < end:
            time.sleep(0.2)
        assert info_path.exists(), err_path.read_text(errors="replace")[-3000:] if proc.poll() is not None else \
            "no start"
        info = json.loads(info_path.read_text())
        port, controls = info["port"], info["controls"]
        rng = random.Random(int(os.environ.get("CALIB_APP_FUZZ_SEED", "0")))
        seconds = float(os.environ.get("CALIB_APP_FUZZ_SECONDS", "15"))
        sweep = [msgspec.msgpack.encode({"type": "GuiUpdateMessage", "uuid": uuid, "updates": updates})
                 for uuid in controls for updates in SWEEP]  # every control gets every kind of bad value once
        sent, reconnects = _send_all(port, iter(sweep), lambda: True)
        stop_at = time.monotonic() + seconds  # then random messages for this long
        more, again = _send_all(port, (one_message(rng, controls) for _ in iter(int, 1)),
                                lambda: time.monotonic() < stop_at)
        sent, reconnects = sent + more, reconnects + again
        assert proc.poll() is None, "the server died"
        fresh = RawClient(port)
        types = {m["type"] for m in fresh.receive(5.0)}
        fresh.close()
        assert {"GuiDropdownMessage", "GuiButtonMessage"} <= types, types  # still serving its whole GUI
        assert sent >= len(sweep)
    finally:
        proc.terminate()
        try:
            proc.wait(timeout=60)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(10)
        err_file.close()
        err = err_path.read_text(errors="replace")
    assert proc.returncode == 0, err[-3000:]
    if os.environ.get("CALIB_APP_FUZZ_SHOW"):
        print(err[-20000:])
    state = json.loads((session.path / "session.json").read_text())
    check_state(state, session.path / "session.json")
    reopened = Session.open("fuzz", sessions_root)
    assert reopened.notes == [] and reopened.state["schedule"] in ("fine", "wide", "coupled", "paper")
    inputs = [os.path.realpath(p) for p in session.state["inputs"].values()]
    bad = [b for b in (_outside_allowed(line, session.path.resolve(), inputs)
                       for line in log_path.read_text().splitlines()) if b]
    assert not bad, bad[:20]
    print(f"fuzz: {len(sweep)} sweep + {sent - len(sweep)} random messages ({seconds:g} s), {reconnects} reconnects, "
          f"{len(log_path.read_text().splitlines())} file events, all inside the session folder or the program")
