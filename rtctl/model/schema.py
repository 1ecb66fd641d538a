"""Declarative config schema: dataclasses whose fields carry their own checks.

A config section is a frozen dataclass.  Each field is declared with
:func:`param`, which records its range, allowed choices and a one-line
description.  :func:`build` turns a plain YAML tree into those dataclasses,
checking types, ranges, required and unknown keys; every error names the key
path and, through ``where``, the file and line it came from.

Supported field types: ``float``, ``int``, ``bool``, ``str``, ``tuple[T, ...]``
of any supported T, nested dataclasses, ``X | None``, tagged unions
(:class:`Choice`), whose members are picked by a tag key such as ``type``, and
``dict``: a free mapping of names to plain values, handed on unchanged to a
library that validates it itself (python-can's ``can.Bus`` keyword arguments).
"""
from __future__ import annotations

import dataclasses
import math
import types
import typing
from dataclasses import dataclass
from typing import Any, Callable

from rtctl.model.errors import ConfigError

_MISSING = dataclasses.MISSING
Path = tuple  # a key path: ("robot", "links", 1, "mass")


def param(default: Any = _MISSING, *, doc: str, unit: str = "", ge: float | None = None,
          gt: float | None = None, le: float | None = None, lt: float | None = None,
          choices: tuple | None = None, min_len: int | None = None,
          default_factory: Any = _MISSING, schema: Any = None, finite: bool = True) -> Any:
    """A config field: ``doc`` describes it, ``ge/gt/le/lt`` bound numbers
    (and every number of a list), ``choices`` restricts values, ``min_len``
    bounds list lengths, ``schema`` (a :class:`Choice`) replaces the type
    annotation for tagged unions, ``finite=False`` admits ``.inf``.  Without a
    default the key is required."""
    meta = dict(doc=doc, unit=unit, ge=ge, gt=gt, le=le, lt=lt, choices=choices, min_len=min_len,
                schema=schema, finite=finite)
    if default_factory is not _MISSING:
        return dataclasses.field(default_factory=default_factory, metadata=meta)
    return dataclasses.field(default=default, metadata=meta)


@dataclass(frozen=True)
class Choice:
    """A tagged union: the mapping's ``tag`` key names a member, ``resolve(name)``
    returns the member's dataclass (raising ConfigError for unknown names).
    The result is a :class:`Selected`."""
    tag: str
    resolve: Callable[[str], type]


@dataclass(frozen=True)
class Selected:
    """A built tagged-union section: the member's name and its parameters."""
    name: str
    params: Any


def format_path(path: Path) -> str:
    out = ""
    for part in path:
        out += f"[{part}]" if isinstance(part, int) else (f".{part}" if out else str(part))
    return out or "<top>"


def build(tp: Any, value: Any, path: Path, where: Callable[[Path], str]) -> Any:
    """Validate ``value`` against type ``tp`` and build it.  ``where(path)``
    returns a location prefix such as ``"config/default.yaml:12: "``."""
    return _Builder(where).build(tp, value, path, {})


class _Builder:
    def __init__(self, where: Callable[[Path], str]):
        self.where = where

    def fail(self, path: Path, problem: str) -> ConfigError:
        return ConfigError(f"{self.where(path)}{format_path(path)}: {problem}")

    def build(self, tp: Any, value: Any, path: Path, meta: dict) -> Any:
        if isinstance(tp, Choice):
            return self.choice(tp, value, path)
        if dataclasses.is_dataclass(tp):
            return self.dataclass(tp, value, path)
        origin = typing.get_origin(tp)
        if origin in (typing.Union, types.UnionType):
            members = [a for a in typing.get_args(tp) if a is not type(None)]
            if value is None:
                return None
            return self.build(members[0], value, path, meta)
        if origin is tuple:
            return self.sequence(typing.get_args(tp)[0], value, path, meta)
        if tp is dict or origin is dict:
            return self.mapping(value, path)
        return self.scalar(tp, value, path, meta)

    def choice(self, choice: Choice, value: Any, path: Path) -> Selected:
        if not isinstance(value, dict):
            raise self.fail(path, f"expected a mapping with a {choice.tag!r} key, got {_kind(value)}")
        if choice.tag not in value:
            raise self.fail(path, f"missing required key {choice.tag!r}")
        name = value[choice.tag]
        try:
            cls = choice.resolve(name)
        except ConfigError as exc:
            raise self.fail(path + (choice.tag,), str(exc)) from None
        rest = {k: v for k, v in value.items() if k != choice.tag}
        return Selected(name, self.dataclass(cls, rest, path))

    def dataclass(self, cls: type, value: Any, path: Path) -> Any:
        if not isinstance(value, dict):
            raise self.fail(path, f"expected a mapping, got {_kind(value)}")
        fields = {f.name: f for f in dataclasses.fields(cls)}
        hints = typing.get_type_hints(cls)
        for key in value:
            if key not in fields:
                known = ", ".join(fields) or "none"
                raise self.fail(path + (key,), f"unknown key {key!r} (known keys: {known})")
        kwargs = {}
        for name, f in fields.items():
            if name in value:
                tp = f.metadata.get("schema") or hints[name]
                kwargs[name] = self.build(tp, value[name], path + (name,), dict(f.metadata))
            elif f.default is _MISSING and f.default_factory is _MISSING:
                raise self.fail(path + (name,), f"missing required key ({f.metadata.get('doc', '')})")
        return cls(**kwargs)

    def sequence(self, item_tp: Any, value: Any, path: Path, meta: dict) -> tuple:
        if not isinstance(value, (list, tuple)):
            raise self.fail(path, f"expected a list, got {_kind(value)}")
        min_len = meta.get("min_len")
        if min_len is not None and len(value) < min_len:
            raise self.fail(path, f"needs at least {min_len} entries, got {len(value)}")
        item_meta = {k: v for k, v in meta.items() if k not in ("min_len", "schema")}
        return tuple(self.build(item_tp, v, path + (i,), item_meta) for i, v in enumerate(value))

    def mapping(self, value: Any, path: Path) -> dict:
        if not isinstance(value, dict):
            raise self.fail(path, f"expected a mapping, got {_kind(value)}")
        for key, item in value.items():
            if not isinstance(key, str):
                raise self.fail(path, f"key {key!r} is not a name")
            if isinstance(item, dict):
                raise self.fail(path + (key,), "expected a plain value or a list, got a mapping")
        return dict(value)

    def scalar(self, tp: type, value: Any, path: Path, meta: dict) -> Any:
        if tp is float:
            if isinstance(value, bool) or not isinstance(value, (int, float)):
                raise self.fail(path, f"expected a number, got {_kind(value)}{_float_hint(value)}")
            value = float(value)
            if math.isnan(value) or (math.isinf(value) and meta.get("finite", True)):
                raise self.fail(path, f"must be finite, got {value}")
        elif tp is int:
            if isinstance(value, bool) or not isinstance(value, int):
                raise self.fail(path, f"expected an integer, got {_kind(value)}")
        elif tp is bool:
            if not isinstance(value, bool):
                raise self.fail(path, f"expected true or false, got {_kind(value)}")
        elif tp is str:
            if not isinstance(value, str):
                raise self.fail(path, f"expected a string, got {_kind(value)}")
        else:
            raise TypeError(f"schema: unsupported field type {tp!r} at {format_path(path)}")
        self.check_range(value, path, meta)
        return value

    def check_range(self, value: Any, path: Path, meta: dict) -> None:
        choices = meta.get("choices")
        if choices is not None and value not in choices:
            raise self.fail(path, f"must be one of {', '.join(map(repr, choices))}, got {value!r}")
        if not isinstance(value, (int, float)) or isinstance(value, bool):
            return
        unit = f" {meta['unit']}" if meta.get("unit") else ""
        for key, ok, word in (("gt", lambda a, b: a > b, ">"), ("ge", lambda a, b: a >= b, ">="),
                              ("lt", lambda a, b: a < b, "<"), ("le", lambda a, b: a <= b, "<=")):
            bound = meta.get(key)
            if bound is not None and not ok(value, bound):
                raise self.fail(path, f"must be {word} {bound}{unit}, got {value!r}")


def _float_hint(value: Any) -> str:
    """YAML 1.1 reads 1e12 (no dot, no sign) as a string: say how to write it."""
    if isinstance(value, str):
        try:
            number = float(value)
        except ValueError:
            return ""
        spelled = f"{number:.1e}" if math.isfinite(number) else ("-.inf" if number < 0 else ".inf")
        return f" (YAML reads {value} as text: write {spelled})"
    return ""


def _kind(value: Any) -> str:
    if value is None:
        return "nothing (null)"
    if isinstance(value, dict):
        return "a mapping"
    if isinstance(value, (list, tuple)):
        return "a list"
    return f"{type(value).__name__} {value!r}"
