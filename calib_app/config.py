"""Frozen dataclass configs with a YAML round trip.

Every config in calib_app subclasses ``Config``: ``cfg.to_yaml()``, ``Cls.from_yaml(text)``, ``Cls.load(path)``,
``cfg.save(path)`` and ``cfg.replace(**changes)``. Nested configs and tuples round-trip exactly; unknown keys are
an error (a typo in a YAML file must not be silently ignored). Factories turn a config into keyword arguments, so
inner classes never see a config object.
"""

from __future__ import annotations

import dataclasses
import types
import typing
from pathlib import Path
from typing import Any, TypeVar

import yaml

from calib_app.errors import InputError
from calib_app.io.atomic import atomic_write_text

C = TypeVar("C", bound="Config")


@dataclasses.dataclass(frozen=True)
class Config:
    """Base class: subclass with ``@dataclasses.dataclass(frozen=True)``."""

    def to_dict(self) -> dict[str, Any]:
        return {f.name: _to_plain(getattr(self, f.name)) for f in dataclasses.fields(self)}

    @classmethod
    def from_dict(cls: type[C], data: dict[str, Any] | None, source: str = "config") -> C:
        data = {} if data is None else data
        if not isinstance(data, dict):
            raise InputError(source, f"expected a mapping for {cls.__name__}, got {type(data).__name__}")
        hints = typing.get_type_hints(cls)
        names = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(data) - names)
        if unknown:
            raise InputError(source, f"unknown key(s) for {cls.__name__}: {', '.join(unknown)}")
        kwargs = {k: _from_plain(hints[k], v, f"{source}:{k}") for k, v in data.items()}
        try:
            return cls(**kwargs)
        except (TypeError, ValueError) as e:
            raise InputError(source, str(e)) from None

    def to_yaml(self) -> str:
        return yaml.safe_dump(self.to_dict(), sort_keys=False)

    @classmethod
    def from_yaml(cls: type[C], text: str, source: str = "config") -> C:
        try:
            data = yaml.safe_load(text)
        except yaml.YAMLError as e:
            raise InputError(source, f"malformed YAML ({str(e).splitlines()[0]})") from None
        return cls.from_dict(data, source)

    @classmethod
    def load(cls: type[C], path: str | Path) -> C:
        path = Path(path)
        if not path.is_file():
            raise InputError(path, "no such file")
        return cls.from_yaml(path.read_text(), str(path))

    def save(self, path: str | Path) -> Path:
        return atomic_write_text(path, self.to_yaml())

    def replace(self: C, **changes: Any) -> C:
        return dataclasses.replace(self, **changes)


def _to_plain(v: Any) -> Any:
    if isinstance(v, Config):
        return v.to_dict()
    if isinstance(v, (tuple, list)):
        return [_to_plain(x) for x in v]
    if isinstance(v, dict):
        return {k: _to_plain(x) for k, x in v.items()}
    return v


def _from_plain(tp: Any, v: Any, source: str) -> Any:
    origin = typing.get_origin(tp)
    if isinstance(tp, type) and issubclass(tp, Config):
        return tp.from_dict(v, source)
    if origin in (typing.Union, types.UnionType):
        args = [a for a in typing.get_args(tp) if a is not type(None)]
        if v is None:
            return None
        return _from_plain(args[0], v, source) if len(args) == 1 else v
    if origin is tuple:
        if not isinstance(v, (list, tuple)):
            raise InputError(source, f"expected a list, got {v!r}")
        args = typing.get_args(tp)
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(_from_plain(args[0], x, source) for x in v)
        return tuple(_from_plain(a, x, source) for a, x in zip(args, v))
    if tp is float and isinstance(v, (int, float)) and not isinstance(v, bool):
        return float(v)
    if tp is int and isinstance(v, float) and v.is_integer():
        return int(v)
    return v
