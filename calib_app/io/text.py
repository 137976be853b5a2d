"""Reading a user's text file with the one-line errors the CLI turns into exit code 2."""

from __future__ import annotations

from pathlib import Path

from calib_app.errors import InputError
from calib_app.io.paths import require_file


def read_text_file(path: str | Path, expected: str) -> str:
    """The file's text; InputError when it is missing or not text. ``expected`` names what it should be."""
    path = Path(path)
    require_file(path)
    try:
        return path.read_text()
    except UnicodeDecodeError:
        raise InputError(path, f"not a text file (expected {expected})") from None
