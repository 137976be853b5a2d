"""The study's JSON-lines file: one measurement a line, appended as it is made, so an interrupted run resumes.

Every record has ``mode`` ("single" or "multi"), ``item`` (what was measured: "RIG/FRAME/CAMERA" or
"LABEL/CAMERA/N10") and ``obj`` (the objective's name); (item, obj) identifies a measurement. A line is written with
one write and flushed to disk; a last line cut short by an interruption (no newline, not JSON) is ignored, and
removed before the next append.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

from calib_app.errors import InputError

KEYS = ("mode", "item", "obj")
MODES = ("single", "multi")


def read_records(path: str | Path, mode: str | None = None) -> list[dict]:
    """The records of ``path`` in file order ([] when it does not exist). A malformed line, a record without
    mode / item / obj or one of another ``mode`` is an InputError naming the file and line; a last line without
    its newline that is not JSON (a write cut short) is skipped."""
    path = Path(path)
    if not path.exists():
        return []
    if path.is_dir():
        raise InputError(path, "is a folder, not a JSON-lines file")
    text = path.read_text(encoding="utf-8", errors="replace")
    lines = text.split("\n")
    if _is_torn(lines[-1]):
        lines = lines[:-1]
    records = []
    for n, line in enumerate(lines, 1):
        if not line.strip():
            continue
        records.append(_parse(path, n, line, mode))
    return records


def completed(records: list[dict]) -> set[tuple[str, str]]:
    """The (item, obj) keys of the measurements already made."""
    return {(r["item"], r["obj"]) for r in records}


def append_record(path: str | Path, record: dict) -> None:
    """Append ``record`` as one JSON line (a torn last line of an earlier run cut off first), flushed to disk."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    line = (json.dumps(record) + "\n").encode("utf-8")
    with open(path, "ab+") as f:
        _cut_torn_line(f)
        f.write(line)
        f.flush()
        os.fsync(f.fileno())


def _is_torn(tail: str) -> bool:
    """Whether the text after a file's last newline is a write cut short (not empty, not JSON)."""
    if not tail.strip():
        return True
    try:
        json.loads(tail)
    except json.JSONDecodeError:
        return True
    return False


def _cut_torn_line(f) -> None:
    """Make a file opened "ab+" end with a newline: its unterminated last line is cut off when it is a torn write,
    else terminated."""
    end = f.seek(0, os.SEEK_END)
    if end == 0:
        return
    f.seek(0)
    data = f.read()
    if data.endswith(b"\n"):
        return
    start = data.rfind(b"\n") + 1
    if _is_torn(data[start:].decode("utf-8", errors="replace")):
        f.truncate(start)
    else:
        f.write(b"\n")


def _parse(path: Path, n: int, line: str, mode: str | None) -> dict:
    try:
        record = json.loads(line)
    except json.JSONDecodeError as e:
        raise InputError(path, f"line {n} is not JSON ({e.msg}); not a file of calib-app study") from None
    if not isinstance(record, dict) or any(k not in record for k in KEYS):
        raise InputError(path, f"line {n} is not a study record (needs {', '.join(KEYS)})")
    if record["mode"] not in MODES:
        raise InputError(path, f"line {n}: mode {record['mode']!r} is not one of {', '.join(MODES)}")
    if mode is not None and record["mode"] != mode:
        raise InputError(path, f"line {n} is a {record['mode']} record, not a {mode} one")
    problem = _shape_problem(record)
    if problem:
        raise InputError(path, f"line {n}: {problem}")
    return record


def _shape_problem(record: dict) -> str | None:
    """What is wrong with a record's measurement fields (None: nothing)."""
    if not _numbers(record.get("opt_from_ref"), 2):
        return "opt_from_ref must be [deg, cm]"
    if not _numbers(record.get("axes"), 6):
        return "axes must be 6 numbers (rx ry rz deg, tx ty tz m)"
    if record["mode"] == "single":
        ends = record.get("ends")
        if not isinstance(ends, list) or not all(isinstance(e, dict) and _numbers(e.get("end"), 2)
                                                 and isinstance(e.get("above_ref"), bool) for e in ends):
            return "ends must be a list of {start, end: [deg, cm], above_ref: true|false}"
    return None


def _numbers(value, n: int) -> bool:
    return (isinstance(value, list) and len(value) == n
            and all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in value))
