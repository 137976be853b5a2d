"""Session storage: names, atomic state, history, locks, reopen."""

from __future__ import annotations

import json
import multiprocessing as mp
import os
from pathlib import Path

import numpy as np
import pytest

from calib_app.errors import InputError
from calib_app.sessions import Session, list_sessions, sessions_root, validate_session_name


@pytest.fixture()
def inputs(tmp_path: Path) -> dict[str, Path]:
    d = tmp_path / "in"
    d.mkdir()
    files = {}
    for kind, name in (("cloud", "scan.bin"), ("image", "img.png"), ("intrinsics", "cam.yaml")):
        files[kind] = d / name
        files[kind].write_bytes(b"x")
    return files


def make(tmp_path: Path, inputs: dict[str, Path], name: str = "s1", **kw) -> Session:
    return Session.create(name, root=tmp_path / "sessions", **inputs, **kw)


@pytest.mark.parametrize("name", ["a", "demo", "run_01-B", "x" * 64])
def test_valid_names(name: str) -> None:
    assert validate_session_name(name) == name


@pytest.mark.parametrize("name", ["", "x" * 65, "../etc", "a/b", ".", "..", "a b", "ü", "a.b", "/abs", "a\\b"])
def test_invalid_names_rejected(name: str, tmp_path: Path) -> None:
    with pytest.raises(InputError, match="not allowed"):
        validate_session_name(name)
    with pytest.raises(InputError):
        Session.open(name, root=tmp_path)


def test_root_from_argument_env_and_default(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("CALIB_APP_SESSIONS", str(tmp_path / "env"))
    assert sessions_root() == (tmp_path / "env").resolve()
    assert sessions_root(tmp_path / "arg") == (tmp_path / "arg").resolve()
    monkeypatch.delenv("CALIB_APP_SESSIONS")
    monkeypatch.chdir(tmp_path)
    assert sessions_root() == (tmp_path / "sessions").resolve()


def test_create_records_absolute_inputs_and_reopens(tmp_path: Path, inputs: dict[str, Path]) -> None:
    T_init = np.eye(4)
    T_init[:3, 3] = (0.1, -0.2, 0.3)
    s = make(tmp_path, inputs, T_init=T_init, method="edge", schedule="fine")
    assert s.path == (tmp_path / "sessions" / "s1").resolve()
    assert all(Path(p).is_absolute() for p in s.state["inputs"].values())
    assert s.state["inputs"]["cloud"] == str(inputs["cloud"].resolve())
    s2 = Session.open("s1", root=tmp_path / "sessions")
    np.testing.assert_array_equal(s2.matrix("T_init"), T_init)
    np.testing.assert_array_equal(s2.matrix("T_current"), T_init)  # starts at the initial guess
    assert s2.state["method"] == "edge" and s2.state["schedule"] == "fine"
    assert list_sessions(tmp_path / "sessions") == ["s1"]
    assert [h["event"] for h in s2.history()] == ["create"]


def test_copy_inputs(tmp_path: Path, inputs: dict[str, Path]) -> None:
    s = make(tmp_path, inputs, copy_inputs=True)
    for kind in ("cloud", "image", "intrinsics"):
        p = Path(s.state["inputs"][kind])
        assert p.parent == s.path / "inputs" and p.read_bytes() == b"x"


def test_create_refuses_existing_and_missing_inputs(tmp_path: Path, inputs: dict[str, Path]) -> None:
    make(tmp_path, inputs)
    with pytest.raises(InputError, match="already exists"):
        make(tmp_path, inputs)
    with pytest.raises(InputError, match="no such file"):
        Session.create("s2", root=tmp_path / "sessions", cloud=tmp_path / "nope.bin", image=inputs["image"],
                       intrinsics=inputs["intrinsics"])
    assert not (tmp_path / "sessions" / "s2").exists()


def test_open_missing_and_corrupt(tmp_path: Path, inputs: dict[str, Path]) -> None:
    with pytest.raises(InputError, match="no session"):
        Session.open("ghost", root=tmp_path)
    s = make(tmp_path, inputs)
    (s.path / "session.json").write_text("{not json")
    (s.path / "history.jsonl").unlink()  # nothing to rebuild it from (tests/test_sessions_repair.py: with it)
    with pytest.raises(InputError, match="not JSON.*cannot be rebuilt"):
        Session.open("s1", root=tmp_path / "sessions")


def test_save_is_atomic_old_file_survives_failed_write(tmp_path: Path, inputs: dict[str, Path],
                                                       monkeypatch: pytest.MonkeyPatch) -> None:
    s = make(tmp_path, inputs)
    before = (s.path / "session.json").read_text()
    s.state["method"] = "changed"

    def boom(*a, **k):
        raise OSError("disk full")

    monkeypatch.setattr(os, "replace", boom)
    with pytest.raises(OSError):
        s.save()
    monkeypatch.undo()
    assert (s.path / "session.json").read_text() == before
    assert [p.name for p in s.path.iterdir() if p.name.startswith(".session.json")] == []  # temp file removed


def test_history_appends_and_skips_torn_line(tmp_path: Path, inputs: dict[str, Path]) -> None:
    s = make(tmp_path, inputs)
    T = np.eye(4)
    s.log("nudge", axis="yaw", amount=0.1, T_cam_lidar=T)
    s.log("undo", T_cam_lidar=T)
    with open(s.path / "history.jsonl", "a") as f:
        f.write('{"time": "x", "event": "nud')  # a process killed mid-write
    assert [e["event"] for e in s.history()] == ["create", "nudge", "undo"]
    s.log("redo", T_cam_lidar=T)  # the next event after a torn line is not glued onto it
    events = s.history()
    assert [e["event"] for e in events] == ["create", "nudge", "undo", "redo"]
    assert events[1]["axis"] == "yaw" and events[1]["T_cam_lidar"] == T.tolist()
    lines = (s.path / "history.jsonl").read_text().splitlines()
    assert sum(1 for line in lines if not line.startswith('{"time": "x"')) == 4


def test_update_rejects_unknown_fields(tmp_path: Path, inputs: dict[str, Path]) -> None:
    s = make(tmp_path, inputs)
    s.update(T_estimate=np.eye(4))
    np.testing.assert_array_equal(Session.open("s1", root=tmp_path / "sessions").matrix("T_estimate"), np.eye(4))
    with pytest.raises(KeyError):
        s.update(no_such_field=1)


def test_run_ids_and_add_run(tmp_path: Path, inputs: dict[str, Path]) -> None:
    s = make(tmp_path, inputs)
    assert s.next_run_id() == "run_001"
    with pytest.raises(FileNotFoundError):
        s.add_run("run_001", method="edge", schedule="fine", T_cam_lidar=np.eye(4), seconds=1.0, n_iterations=3)
    s.trace_path("run_001").parent.mkdir()
    s.trace_path("run_001").write_bytes(b"npz")
    s.add_run("run_001", method="edge", schedule="fine", T_cam_lidar=np.eye(4), seconds=1.0, n_iterations=3)
    assert s.next_run_id() == "run_002"
    (s.path / "traces" / "run_007.npz").write_bytes(b"orphan of a killed run")
    assert s.next_run_id() == "run_008"  # never overwrites a trace file
    with pytest.raises(ValueError):
        s.trace_path("../x")
    s2 = Session.open("s1", root=tmp_path / "sessions")
    assert s2.run("run_001")["n_iterations"] == 3
    np.testing.assert_array_equal(s2.matrix("T_estimate"), np.eye(4))
    assert s2.history()[-1]["event"] == "run"


def test_claim_refuses_second_server(tmp_path: Path, inputs: dict[str, Path]) -> None:
    s = make(tmp_path, inputs)
    s.claim()
    other = Session.open("s1", root=tmp_path / "sessions")
    with pytest.raises(InputError, match="another calib-app server"):
        other.claim()
    s.release()
    other.claim()  # free again once released
    other.release()


def _hammer(root: str, worker: int, n: int) -> None:
    s = Session.open("s1", root=root)
    for i in range(n):
        s.log("nudge", worker=worker, i=i)
        with s.lock():
            fresh = Session.open("s1", root=root)  # read-modify-write under the lock
            fresh.state["extra"]["count"] = fresh.state["extra"].get("count", 0) + 1
            fresh.save()


def test_two_processes_never_corrupt_files(tmp_path: Path, inputs: dict[str, Path]) -> None:
    make(tmp_path, inputs)
    root = str(tmp_path / "sessions")
    ctx = mp.get_context("fork")
    procs = [ctx.Process(target=_hammer, args=(root, w, 40)) for w in range(2)]
    for p in procs:
        p.start()
    for p in procs:
        p.join(60)
        assert p.exitcode == 0
    s = Session.open("s1", root=root)
    assert s.state["extra"]["count"] == 80  # no lost update: the lock serialises read-modify-write
    lines = (s.path / "history.jsonl").read_text().splitlines()
    events = [json.loads(line) for line in lines]  # every line is whole JSON
    assert len(events) == 81
    for w in range(2):
        assert [e["i"] for e in events if e.get("worker") == w] == list(range(40))


def test_lock_is_reentrant_in_one_thread(tmp_path: Path, inputs: dict[str, Path]) -> None:
    s = make(tmp_path, inputs)
    other = Session.open("s1", root=tmp_path / "sessions")
    with s.lock():
        with other.lock():  # the same folder through another object: must not deadlock
            s.log("nested")
    assert s.history()[-1]["event"] == "nested"
