"""What each GUI control may carry, checked on the server before a value is used or saved.

viser casts a browser's value to the control's Python type and stores it, but it does not check that a dropdown's
value is one of its options, that a slider's value lies in its range or that a number is finite. Every control of
the app is registered here with a ``Spec``; ``Controls.check`` accepts a value only when the spec allows it, and the
app's message filter (``calib_app.app.guard.install_message_filter``) drops any update that fails before viser
touches the handle. Options that change (the runs, the sessions) come from a callable read at check time, never
from the browser.
"""

from __future__ import annotations

import math
import threading
from dataclasses import dataclass
from typing import Any, Callable, Iterable


class Rejected(ValueError):
    """A value from the browser that the control does not offer; the message says which control and why."""


@dataclass(frozen=True)
class Choice:
    """A dropdown (or a button group): the value must be one of ``options()``."""

    options: Callable[[], Iterable[str]]

    def check(self, value: Any) -> str:
        allowed = tuple(self.options())
        if not isinstance(value, str) or value not in allowed:
            raise Rejected(f"{_short(value)} is not one of its options")
        return value


@dataclass(frozen=True)
class Number:
    """A slider: a finite number in [lo(), hi()]; ``integer`` ones must be whole."""

    lo: Callable[[], float]
    hi: Callable[[], float]
    integer: bool = False

    def check(self, value: Any) -> float | int:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise Rejected(f"{_short(value)} is not a number")
        if not math.isfinite(value):
            raise Rejected(f"{value} is not a finite number")
        if self.integer and float(value) != int(value):
            raise Rejected(f"{value} is not a whole number")
        lo, hi = float(self.lo()), float(self.hi())
        if not lo <= value <= hi:
            raise Rejected(f"{value:g} is outside {lo:g}..{hi:g}")
        return int(value) if self.integer else float(value)


@dataclass(frozen=True)
class Toggle:
    """A checkbox: True or False."""

    def check(self, value: Any) -> bool:
        if not isinstance(value, bool):
            raise Rejected(f"{_short(value)} is not true or false")
        return value


@dataclass(frozen=True)
class Press:
    """A button: a press carries True."""

    def check(self, value: Any) -> bool:
        if value is not True:
            raise Rejected(f"{_short(value)} is not a button press")
        return True


@dataclass(frozen=True)
class ShowOnly:
    """A handle with a value that only the server sets (a progress bar)."""

    def check(self, value: Any) -> Any:
        raise Rejected("is set by the server only")


Spec = Choice | Number | Toggle | Press | ShowOnly


def fixed(*options: str) -> Callable[[], tuple[str, ...]]:
    """A ``Choice`` options callable for a list that never changes."""
    frozen = tuple(options)
    return lambda: frozen


def constant(x: float) -> Callable[[], float]:
    return lambda: x


def handle_id(handle: Any) -> str:
    """The id viser's messages name a GUI handle by (its uuid)."""
    return str(handle._impl.uuid)


def _short(value: Any) -> str:
    text = repr(value)
    return text if len(text) <= 40 else text[:37] + "..."


class Controls:
    """The app's controls by handle id: their label and spec (thread-safe; read by viser's event loop)."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._by_id: dict[str, tuple[str, Spec]] = {}
        self._commands: dict[str, str] = {}

    def add(self, handle: Any, spec: Spec) -> Any:
        """Register ``handle`` (a viser GUI handle) with ``spec``; returns the handle."""
        label = getattr(handle, "label", None) or type(handle).__name__
        with self._lock:
            self._by_id[handle_id(handle)] = (str(label), spec)
        return handle

    def add_command(self, handle: Any) -> Any:
        """Register a command (a hotkey; viser's CommandHandle): a browser may trigger it, nothing else."""
        with self._lock:
            self._commands[str(handle._impl.uuid)] = str(handle.label)
        return handle

    def check_command(self, uuid: Any) -> None:
        """``Rejected`` unless ``uuid`` is a registered command."""
        with self._lock:
            if not isinstance(uuid, str) or uuid not in self._commands:
                raise Rejected("not a command of this app")

    def known(self, handle_id: str) -> bool:
        with self._lock:
            return handle_id in self._by_id

    def label(self, handle_id: str) -> str:
        with self._lock:
            return self._by_id[handle_id][0]

    def check(self, handle_id: str, value: Any) -> Any:
        """The value, normalised, if the control offers it; else ``Rejected`` naming the control."""
        with self._lock:
            entry = self._by_id.get(handle_id)
        if entry is None:
            raise Rejected("not a control of this app")
        label, spec = entry
        try:
            return spec.check(value)
        except Rejected as e:
            raise Rejected(f"{label}: {e}") from None

    def value(self, handle: Any) -> Any:
        """The handle's current value, checked (``Rejected`` if something put a value there the spec refuses)."""
        return self.check(handle_id(handle), handle.value)
