"""The one error type the CLI turns into a clean one-line message and exit code 2."""

from __future__ import annotations

from pathlib import Path


class InputError(Exception):
    """Bad user input: a file that is missing, malformed or inconsistent.

    The message is one line and names the file, e.g. ``scan.bin: size 13 is not a multiple of 16 bytes``.
    """

    def __init__(self, path: str | Path | None, problem: str):
        self.path = None if path is None else str(path)
        self.problem = problem
        super().__init__(problem if path is None else f"{path}: {problem}")
