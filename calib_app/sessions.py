"""Calibration sessions on disk: one folder per session, written so that nothing shown as saved is ever lost.

Layout of ``<root>/NAME/``::

    session.json        inputs (absolute paths, or copies under inputs/), intrinsics, T_init / T_gt, method,
                        schedule, the runs, and the view state (run and iteration being viewed, the nudged
                        T_cam_lidar with its undo / redo stacks, what was accepted and saved)
    session.json.bak    the session.json before the last save (a hard link, so keeping it costs no copy)
    history.jsonl       one JSON object a line for every nudge, undo, redo, reset, accept, save and run
                        (appended and fsync'ed; a torn last line from a killed process is skipped on read)
    traces/run_XXX.*    every run's trace (calib_app.retrieval.trace.Trace.save)
    calibration.yaml    the saved calibration (calib_app.io.calibration.write_calibration)
    .lock               fcntl lock taken around every write, so two servers (or tabs) never interleave writes
    .serve.lock         held for the lifetime of a server that has the session open (``Session.claim``)

``session.json`` is replaced atomically (calib_app.io.atomic). A session.json that is damaged (unreadable, not JSON, or
failing the field-by-field check of ``calib_app.session_state``) is replaced on open by the last good copy or,
failing that, rebuilt from history.jsonl; the damaged file is kept beside it and ``Session.notes`` says so.
The root is, in order: the ``root`` argument, the
``CALIB_APP_SESSIONS`` environment variable, ``./sessions``. This module never imports viser.
"""

from __future__ import annotations

import contextlib
import copy
import datetime as _dt
import fcntl
import json
import os
import re
import shutil
import threading
from pathlib import Path
from typing import Any, Iterator

import numpy as np

from calib_app.errors import InputError
from calib_app.geometry.camera import PinholeCamera
from calib_app.io.atomic import atomic_write_text
from calib_app.io.paths import os_error
from calib_app.session_state import FORMAT_VERSION, INPUT_KINDS, check_state, rebuild_state

SESSIONS_ENV = "CALIB_APP_SESSIONS"
SESSION_FILE = "session.json"
HISTORY_FILE = "history.jsonl"
CALIBRATION_FILE = "calibration.yaml"
LAST_GOOD_FILE = "session.json.bak"
_NAME_RE = re.compile(r"[A-Za-z0-9_-]{1,64}")


class _FolderLock:
    """In-process part of a session lock: an RLock plus the re-entry depth (shared by all Session objects of a
    folder, because a second flock on a new fd would deadlock against our own first one)."""

    def __init__(self) -> None:
        self.rlock = threading.RLock()
        self.depth = 0


# One lock per session folder inside this process: fcntl locks are per process, so threads need their own.
_THREAD_LOCKS: dict[str, _FolderLock] = {}
_THREAD_LOCKS_GUARD = threading.Lock()


# --------------------------------------------------------------------------------------------------------- names
def sessions_root(root: str | Path | None = None) -> Path:
    """The folder holding all sessions: ``root``, else $CALIB_APP_SESSIONS, else ./sessions (absolute)."""
    if root is None:
        root = os.environ.get(SESSIONS_ENV) or "sessions"
    return Path(root).expanduser().resolve()


def validate_session_name(name: str) -> str:
    """Return ``name`` if it is 1-64 characters of [A-Za-z0-9_-] (so it can never leave the root); else InputError."""
    if not isinstance(name, str) or _NAME_RE.fullmatch(name) is None:
        raise InputError(None, f"session name {name!r} is not allowed: use 1-64 characters from A-Z a-z 0-9 _ -")
    return name


def list_sessions(root: str | Path | None = None) -> list[str]:
    """Names of the sessions under the root (folders with a session.json), sorted."""
    base = sessions_root(root)
    if not base.is_dir():
        return []
    return sorted(p.name for p in base.iterdir()
                  if p.is_dir() and _NAME_RE.fullmatch(p.name) and (p / SESSION_FILE).is_file())


def now_iso() -> str:
    return _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="milliseconds")


def T_to_list(T: np.ndarray | None) -> list[list[float]] | None:
    """(4, 4) -> nested list for JSON (None stays None)."""
    if T is None:
        return None
    T = np.asarray(T, dtype=np.float64)
    if T.shape != (4, 4):
        raise ValueError(f"T must be (4, 4), got {T.shape}")
    return [[float(x) for x in row] for row in T]


def T_from_list(data: Any, source: str = "session.json") -> np.ndarray | None:
    """Nested list -> (4, 4) float64 (None stays None); InputError naming ``source`` when malformed."""
    if data is None:
        return None
    try:
        T = np.asarray(data, dtype=np.float64)
    except (TypeError, ValueError):
        raise InputError(source, f"expected a 4x4 matrix, got {data!r}") from None
    if T.shape != (4, 4) or not np.all(np.isfinite(T)):
        raise InputError(source, f"expected a finite 4x4 matrix, got shape {T.shape}")
    return T


# --------------------------------------------------------------------------------------------------------- state
def _default_state(name: str) -> dict[str, Any]:
    return {
        "format": FORMAT_VERSION,
        "name": name,
        "created": now_iso(),
        "inputs": {},            # kind -> absolute path (copied inputs live under inputs/)
        "camera": None,          # PinholeCamera.to_dict()
        "T_init": None,          # initial guess T_cam_lidar (4x4) or None
        "T_gt": None,            # ground truth T_cam_lidar when known
        "method": "edge",
        "schedule": "fine",
        "runs": [],              # [{"id", "trace", "method", "schedule", "T_cam_lidar", "seconds", "time"}]
        "T_estimate": None,      # result of the latest run
        "view": {"run": None, "iteration": 0},
        "T_current": None,       # the nudged T_cam_lidar being shown
        "undo": [],              # previous T_current values, oldest first
        "redo": [],
        "accepted": None,        # {"T_cam_lidar", "time"}
        "saved": None,           # {"path", "time", "T_cam_lidar"}
        "repeatability": None,   # the last check: {"T_cam_lidar", "time", restarts, rot_deg, trans_m, ..., "note"}
        "extra": {},             # free-form metadata (e.g. where a demo scene came from)
    }


class Session:
    """A session folder and its state (a JSON-friendly dict in ``self.state``).

    Make one with ``Session.create`` or ``Session.open``. Every mutating call takes the session's lock (a thread
    lock plus an fcntl lock on ``.lock``), so several threads or processes can share the folder safely. A server
    additionally calls ``claim()`` so a second server on the same session is refused with a clear message.
    """

    def __init__(self, path: Path, state: dict[str, Any]):
        self.path = Path(path)
        self.name = self.path.name
        self.state = state
        self._claim_fd: int | None = None
        self.notes: list[str] = []   # what opening had to repair, for the user
        with _THREAD_LOCKS_GUARD:
            self._flock = _THREAD_LOCKS.setdefault(str(self.path.resolve()), _FolderLock())

    # ---------------------------------------------------------------------------------------- create / open
    @classmethod
    def create(cls, name: str, *, camera: Any = None, T_init: np.ndarray | None = None,
               T_gt: np.ndarray | None = None, method: str = "edge", schedule: str = "fine", copy_inputs: bool = False,
               root: str | Path | None = None, extra: dict[str, Any] | None = None,
               **inputs: str | Path | None) -> "Session":
        """Make ``<root>/name`` for these input files (checked to exist). Raises InputError if it already exists.

        ``inputs``: ``cloud``, ``image`` and ``intrinsics`` (required), ``init`` and ``gt`` (optional) file paths.
        ``camera`` (a PinholeCamera) and the 4x4 ``T_init`` / ``T_gt`` are stored in session.json, so a reopened
        session does not depend on re-parsing; the files are recorded (absolute, or copied into inputs/ when
        ``copy_inputs``) so the user can see where everything came from.
        """
        validate_session_name(name)
        path = sessions_root(root) / name
        files = _input_files(inputs)
        for kind, f in files.items():
            if f is not None and Path(f).is_dir():
                raise InputError(f, f"is a folder, not a file (given as the {kind})")
            if f is not None and not Path(f).is_file():
                raise InputError(f, f"no such file (given as the {kind})")
        _make_root(path.parent)
        try:
            path.mkdir()
        except FileExistsError:
            if (path / SESSION_FILE).is_file() or (path / HISTORY_FILE).is_file():
                raise InputError(path, f"session {name!r} already exists; open it with --session {name}") from None
            raise InputError(path, "this folder exists but holds no session (a creation that was interrupted?): "
                                   "remove it or pick another name") from None
        except OSError as e:
            raise os_error(e, path) from None
        state = _default_state(name)
        for kind, f in files.items():
            if f is None:
                continue
            src = Path(f).resolve()
            if copy_inputs:
                dst = path / "inputs" / f"{kind}{''.join(src.suffixes) or ''}"
                dst.parent.mkdir(exist_ok=True)
                shutil.copyfile(src, dst)
                src = dst
            state["inputs"][kind] = str(src)
        state.update(camera=None if camera is None else camera.to_dict(), T_init=T_to_list(T_init),
                     T_gt=T_to_list(T_gt), method=method, schedule=schedule, extra=dict(extra or {}))
        state["T_current"] = state["T_init"]  # None without an initial guess: the app then starts the search itself
        session = cls(path, state)
        session.save()
        session.log("create", inputs=state["inputs"], method=method, schedule=schedule)
        return session

    @classmethod
    def open(cls, name: str, root: str | Path | None = None) -> "Session":
        """Open ``<root>/name``; InputError when it does not exist. A damaged session.json is repaired (see the
        module docstring); InputError only when neither the last good copy nor the history can rebuild it."""
        validate_session_name(name)
        path = sessions_root(root) / name
        file = path / SESSION_FILE
        if not file.is_file() and not (path / HISTORY_FILE).is_file():
            known = ", ".join(list_sessions(root)) or "none"
            raise InputError(path, f"no session {name!r} here (sessions: {known})")
        notes: list[str] = []
        try:
            state = _read_state(file)
        except InputError as damage:
            state = _repair(path, name, damage, notes)
        merged = _default_state(name)
        merged.update(state)
        session = cls(path, merged)
        session.notes = notes
        if notes:
            session.save()
        return session

    @classmethod
    def exists(cls, name: str, root: str | Path | None = None) -> bool:
        return (sessions_root(root) / validate_session_name(name) / SESSION_FILE).is_file()

    # --------------------------------------------------------------------------------------------------- locks
    @contextlib.contextmanager
    def lock(self) -> Iterator[None]:
        """Exclusive lock over the session folder, for this thread and against other processes (re-entrant here)."""
        fl = self._flock
        with fl.rlock:
            if fl.depth > 0:  # re-entered by this thread: the fcntl lock is already ours
                fl.depth += 1
                try:
                    yield
                finally:
                    fl.depth -= 1
                return
            fd = os.open(self.path / ".lock", os.O_RDWR | os.O_CREAT, 0o644)
            try:
                fcntl.flock(fd, fcntl.LOCK_EX)
                fl.depth = 1
                yield
            finally:
                fl.depth = 0
                fcntl.flock(fd, fcntl.LOCK_UN)
                os.close(fd)

    def claim(self) -> None:
        """Hold ``.serve.lock`` until ``release()`` (or process exit); InputError if another process holds it."""
        if self._claim_fd is not None:
            return
        fd = os.open(self.path / ".serve.lock", os.O_RDWR | os.O_CREAT, 0o644)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            other = os.read(fd, 64).decode(errors="replace").strip() or "?"
            os.close(fd)
            raise InputError(self.path, f"session {self.name!r} is open in another calib-app server (pid {other}); "
                                        "stop that one first") from None
        os.ftruncate(fd, 0)
        os.write(fd, str(os.getpid()).encode())
        self._claim_fd = fd

    def release(self) -> None:
        if self._claim_fd is not None:
            fcntl.flock(self._claim_fd, fcntl.LOCK_UN)
            os.close(self._claim_fd)
            self._claim_fd = None

    # -------------------------------------------------------------------------------------------------- writes
    def save(self) -> Path:
        """Write session.json atomically (temp file, fsync, rename) under the lock."""
        with self.lock():
            self.state["updated"] = now_iso()
            text = json.dumps(self.state, indent=1) + "\n"
            _keep_last_good(self.path)
            return atomic_write_text(self.path / SESSION_FILE, text)

    def update(self, **fields: Any) -> Path:
        """Set top-level state fields (matrices may be numpy arrays) and save."""
        with self.lock():
            for k, v in fields.items():
                if k not in self.state:
                    raise KeyError(f"unknown session field {k!r}")
                self.state[k] = _jsonable(v)
            return self.save()

    def log(self, event: str, **data: Any) -> dict[str, Any]:
        """Append one event to history.jsonl (flushed and fsync'ed before returning) and return it."""
        record = {"time": now_iso(), "event": str(event), **{k: _jsonable(v) for k, v in data.items()}}
        rig = self.state.get("rig")
        if isinstance(rig, dict) and "camera" not in record:  # a rig session: each line names its camera
            record["camera"] = rig.get("camera")
        line = json.dumps(record) + "\n"
        with self.lock():
            fd = os.open(self.path / HISTORY_FILE, os.O_RDWR | os.O_APPEND | os.O_CREAT, 0o644)
            try:
                size = os.fstat(fd).st_size
                if size and os.pread(fd, 1, size - 1) != b"\n":
                    line = "\n" + line  # a torn line from a killed writer: start ours on a fresh line
                os.write(fd, line.encode("utf-8"))
                os.fsync(fd)
            finally:
                os.close(fd)
        return record

    def history(self) -> list[dict[str, Any]]:
        """All events, oldest first; a torn (partially written) line is skipped."""
        file = self.path / HISTORY_FILE
        if not file.is_file():
            return []
        out = []
        for line in file.read_text(encoding="utf-8", errors="replace").splitlines():
            try:
                rec = json.loads(line)
            except json.JSONDecodeError:
                continue
            if isinstance(rec, dict):
                out.append(rec)
        return out

    # ---------------------------------------------------------------------------------------------------- runs
    def next_run_id(self) -> str:
        """``run_XXX``, one more than the largest run id recorded or lying in traces/."""
        used = [int(r["id"][4:]) for r in self.state["runs"] if re.fullmatch(r"run_\d+", r.get("id", ""))]
        tdir = self.path / "traces"
        if tdir.is_dir():
            used += [int(m.group(1)) for p in tdir.iterdir() if (m := re.match(r"run_(\d+)\.", p.name))]
        return f"run_{max(used, default=0) + 1:03d}"

    def trace_path(self, run_id: str) -> Path:
        if re.fullmatch(r"run_\d+", run_id) is None:
            raise ValueError(f"bad run id {run_id!r}")
        return self.path / "traces" / f"{run_id}.npz"

    def add_run(self, run_id: str, *, method: str, schedule: str, T_cam_lidar: np.ndarray, seconds: float,
                n_iterations: int, **extra: Any) -> dict[str, Any]:
        """Record a run whose trace is already written at ``trace_path(run_id)``; it becomes the estimate."""
        trace = self.trace_path(run_id)
        if not trace.exists():
            raise FileNotFoundError(trace)
        run = {"id": run_id, "trace": str(trace.relative_to(self.path)), "method": method, "schedule": schedule,
               "T_cam_lidar": T_to_list(T_cam_lidar), "seconds": float(seconds), "n_iterations": int(n_iterations),
               "time": now_iso(), **{k: _jsonable(v) for k, v in extra.items()}}
        with self.lock():
            self.state["runs"].append(run)
            self.state["T_estimate"] = run["T_cam_lidar"]
            self.save()
            self.log("run", run=run_id, method=method, schedule=schedule, T_cam_lidar=run["T_cam_lidar"],
                     seconds=run["seconds"], n_iterations=run["n_iterations"])
        return run

    def run(self, run_id: str | None) -> dict[str, Any] | None:
        for r in self.state["runs"]:
            if r["id"] == run_id:
                return r
        return None

    # -------------------------------------------------------------------------------------------- accessors
    def matrix(self, key: str) -> np.ndarray | None:
        """A stored 4x4 (T_init, T_gt, T_estimate, T_current) as an array, or None."""
        return T_from_list(self.state.get(key), str(self.path / SESSION_FILE))

    def camera(self) -> Any:
        """The stored intrinsics as a PinholeCamera (None when the session has none)."""
        cam = self.state.get("camera")
        if cam is None:
            return None
        return PinholeCamera(cam["width"], cam["height"], np.asarray(cam["K"]), cam.get("distortion_model", "none"),
                             np.asarray(cam.get("dist", [])))

    @property
    def calibration_path(self) -> Path:
        """calibration.yaml; in a session of several cameras calibration_CAMERA.yaml for the shown camera."""
        rig = self.state.get("rig")
        if isinstance(rig, dict) and len(rig.get("cameras", ())) > 1:
            return self.path / f"calibration_{rig['camera']}.yaml"
        return self.path / CALIBRATION_FILE

    def snapshot(self) -> dict[str, Any]:
        """A deep copy of the state (for tests and for comparing before/after a reopen)."""
        return copy.deepcopy(self.state)


def _jsonable(v: Any) -> Any:
    if isinstance(v, np.ndarray):
        return v.tolist()
    if isinstance(v, (np.floating, np.integer)):
        return v.item()
    if isinstance(v, Path):
        return str(v)
    if isinstance(v, dict):
        return {k: _jsonable(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [_jsonable(x) for x in v]
    return v


def _input_files(inputs: dict[str, Any]) -> dict[str, Any]:
    """The input files by kind (INPUT_KINDS order); TypeError for an unknown or a missing required kind."""
    unknown = set(inputs) - set(INPUT_KINDS)
    missing = [k for k in ("cloud", "image", "intrinsics") if inputs.get(k) is None]
    if unknown or missing:
        raise TypeError(f"Session.create: unknown inputs {sorted(unknown)} or missing {missing}")
    return {kind: inputs.get(kind) for kind in INPUT_KINDS}


def _make_root(root: Path) -> None:
    """Create the sessions root if needed; InputError naming it when it cannot hold sessions."""
    if root.exists() and not root.is_dir():
        raise InputError(root, "the sessions folder is a file, not a folder")
    try:
        root.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise os_error(e, root, "cannot create the sessions folder") from None
    if not os.access(root, os.W_OK | os.X_OK):
        raise InputError(root, "the sessions folder is not writable")


def _read_state(file: Path) -> dict[str, Any]:
    try:
        text = file.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise InputError(file, "missing") from None
    except (OSError, UnicodeDecodeError) as e:
        raise InputError(file, f"unreadable ({e})") from None
    try:
        state = json.loads(text)
    except json.JSONDecodeError as e:
        raise InputError(file, f"not JSON ({e})") from None
    return check_state(state, file)


def _repair(path: Path, name: str, damage: InputError, notes: list[str]) -> dict[str, Any]:
    """A state for a session whose session.json failed to read: the last good copy, else the history."""
    file = path / SESSION_FILE
    if file.exists():
        kept = path / f"{SESSION_FILE}.damaged-{_dt.datetime.now().strftime('%Y%m%d-%H%M%S')}"
        with contextlib.suppress(OSError):
            os.replace(file, kept)
        where = f"; the damaged file is kept as {kept.name}"
    else:
        where = ""
    try:
        state = _read_state(path / LAST_GOOD_FILE)
        notes.append(f"{damage.problem}: restored the last good copy ({LAST_GOOD_FILE}){where}")
        return state
    except InputError:
        pass
    probe = Session(path, _default_state(name))
    try:
        state = rebuild_state(name, probe.history(), _default_state(name))
    except ValueError as e:
        raise InputError(file, f"{damage.problem}, and it cannot be rebuilt: {e}") from None
    notes.append(f"{damage.problem}: rebuilt from {HISTORY_FILE} (the undo history starts afresh){where}")
    return state


def _keep_last_good(path: Path) -> None:
    """Make session.json.bak the current session.json (a hard link; the file itself is replaced next)."""
    current, bak = path / SESSION_FILE, path / LAST_GOOD_FILE
    if not current.is_file():
        return
    tmp = path / f".{LAST_GOOD_FILE}.{os.getpid()}.{threading.get_ident()}"
    try:
        with contextlib.suppress(FileNotFoundError):
            tmp.unlink()
        try:
            os.link(current, tmp)
        except OSError:  # a file system without hard links: keep a copy instead
            shutil.copyfile(current, tmp)
        os.replace(tmp, bak)
    except OSError:
        pass  # the last good copy is a spare: failing to keep it must not fail the save
    finally:
        with contextlib.suppress(OSError):
            tmp.unlink()
