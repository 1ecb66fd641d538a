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

Beside what its declaration asks, every field is checked so that a value the
schema accepts is one the code behind it can use: an ``int`` fits in 64 bits
(numpy's int64, Numba's integers); a ``float`` is finite (``.inf`` only where
``finite=False``, NaN never); a ``str`` holds no NUL character (which no path,
name or system call takes); a mapping's keys and a tagged union's tag are
strings.  Messages quote values cut short and keys printable: one line each.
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
INT_MIN, INT_MAX = -2 ** 63, 2 ** 63 - 1   # what numpy's int64 and Numba's integers hold


def param(default: Any = _MISSING, *, doc: str, unit: str = "", ge: float | None = None,
          gt: float | None = None, le: float | None = None, lt: float | None = None,
          choices: tuple | None = None, min_len: int | None = None, max_len: int | None = None,
          gt_field: str | None = None, default_factory: Any = _MISSING, schema: Any = None,
          finite: bool = True) -> Any:
    """A config field: ``doc`` describes it, ``ge/gt/le/lt`` bound numbers
    (and every number of a list), ``choices`` restricts values, ``min_len`` and
    ``max_len`` bound list lengths, ``gt_field`` names a sibling field this one
    must exceed when both are given (``q_max`` > ``q_min``), ``schema`` (a
    :class:`Choice`) replaces the type annotation for tagged unions,
    ``finite=False`` admits ``.inf`` (above any ``le``/``lt``: it means "for
    ever").  Without a default the key is required."""
    meta = dict(doc=doc, unit=unit, ge=ge, gt=gt, le=le, lt=lt, choices=choices, min_len=min_len,
                max_len=max_len, gt_field=gt_field, schema=schema, finite=finite)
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
    """``("robot", "links", 1, "mass")`` as ``robot.links[1].mass``, printable (see :func:`printable`)."""
    out = ""
    for part in path:
        out += f"[{part}]" if isinstance(part, int) else (f".{part}" if out else str(part))
    return printable(out) or "<top>"


def printable(text: str) -> str:
    """``text`` with its unprintable characters (newline, NUL, ...) escaped as Python writes them,
    so that a message quoting a key, a path or a ``--set`` stays one line."""
    if text.isprintable():
        return text
    return "".join(c if c.isprintable() else repr(c)[1:-1] for c in text)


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
        if not isinstance(name, str):   # a list or a mapping would not even be hashable
            raise self.fail(path + (choice.tag,), f"expected a name, got {_kind(name)}")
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
            if not isinstance(key, str):
                raise self.fail(path, f"key {_show(key)} is not a name")
            if key not in fields:
                known = ", ".join(fields) or "none"
                raise self.fail(path + (key,), f"unknown key {_show(key)} (known keys: {known})")
        kwargs = {}
        for name, f in fields.items():
            if name in value:
                tp = f.metadata.get("schema") or hints[name]
                kwargs[name] = self.build(tp, value[name], path + (name,), dict(f.metadata))
            elif f.default is _MISSING and f.default_factory is _MISSING:
                raise self.fail(path + (name,), f"missing required key ({f.metadata.get('doc', '')})")
        for name, f in fields.items():
            if f.metadata.get("gt_field") and name in kwargs:
                self.check_order(cls, kwargs, name, f.metadata["gt_field"], path)
        return cls(**kwargs)

    def check_order(self, cls: type, kwargs: dict, name: str, lower: str, path: Path) -> None:
        """``kwargs[name]`` must exceed field ``lower``'s value (given or default) unless either is None."""
        high = kwargs[name]
        low = kwargs.get(lower, cls.__dataclass_fields__[lower].default)
        if high is not None and low is not None and low is not _MISSING and not high > low:
            raise self.fail(path + (name,), f"must be > {lower} ({low!r}), got {high!r}")

    def sequence(self, item_tp: Any, value: Any, path: Path, meta: dict) -> tuple:
        if not isinstance(value, (list, tuple)):
            raise self.fail(path, f"expected a list, got {_kind(value)}")
        min_len, max_len = meta.get("min_len"), meta.get("max_len")
        if min_len is not None and len(value) < min_len:
            raise self.fail(path, f"needs at least {min_len} entries, got {len(value)}")
        if max_len is not None and len(value) > max_len:
            raise self.fail(path, f"takes at most {max_len} entries, got {len(value)}")
        item_meta = {k: v for k, v in meta.items() if k not in ("min_len", "max_len", "schema")}
        return tuple(self.build(item_tp, v, path + (i,), item_meta) for i, v in enumerate(value))

    def mapping(self, value: Any, path: Path) -> dict:
        if not isinstance(value, dict):
            raise self.fail(path, f"expected a mapping, got {_kind(value)}")
        for key, item in value.items():
            if not isinstance(key, str):
                raise self.fail(path, f"key {_show(key)} is not a name")
            if isinstance(item, dict):
                raise self.fail(path + (key,), "expected a plain value or a list, got a mapping")
            if isinstance(item, str) and "\0" in item:
                raise self.fail(path + (key,), "must not contain a NUL character")
        return dict(value)

    def scalar(self, tp: type, value: Any, path: Path, meta: dict) -> Any:
        if tp is float:
            value = self.number(value, path, meta)
        elif tp is int:
            if isinstance(value, bool) or not isinstance(value, int):
                raise self.fail(path, f"expected an integer, got {_kind(value)}")
        elif tp is bool:
            if not isinstance(value, bool):
                raise self.fail(path, f"expected true or false, got {_kind(value)}")
        elif tp is str:
            if not isinstance(value, str):
                raise self.fail(path, f"expected a string, got {_kind(value)}")
            if "\0" in value:
                raise self.fail(path, "must not contain a NUL character")
        else:
            raise TypeError(f"schema: unsupported field type {tp!r} at {format_path(path)}")
        self.check_range(value, path, meta)
        if tp is int and not INT_MIN <= value <= INT_MAX:   # after the field's own bounds, which say more
            raise self.fail(path, f"must fit in 64 bits ({INT_MIN} .. {INT_MAX}), got {_show(value)}")
        return value

    def number(self, value: Any, path: Path, meta: dict) -> float:
        """``value`` as a float: finite, or +-inf where the field says ``finite=False``."""
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise self.fail(path, f"expected a number, got {_kind(value)}{_float_hint(value)}")
        try:
            number = float(value)
        except OverflowError:          # an integer beyond 1.8e308
            raise self.fail(path, f"must be a number a float holds (|x| < 1.8e308), got {_show(value)}") from None
        if math.isnan(number) or (math.isinf(number) and meta.get("finite", True)):
            raise self.fail(path, f"must be finite, got {number}")
        return number + 0.0    # -0.0 is 0.0: it passes ge=0, and numpy's uniform(-s, s) refused s = -0.0

    def check_range(self, value: Any, path: Path, meta: dict) -> None:
        choices = meta.get("choices")
        if choices is not None and value not in choices:
            raise self.fail(path, f"must be one of {', '.join(map(repr, choices))}, got {_show(value)}")
        if not isinstance(value, (int, float)) or isinstance(value, bool):
            return
        unit = f" {meta['unit']}" if meta.get("unit") else ""
        forever = value == math.inf and meta.get("finite", True) is False   # .inf: no upper bound
        for key, ok, word in (("gt", lambda a, b: a > b, ">"), ("ge", lambda a, b: a >= b, ">="),
                              ("lt", lambda a, b: a < b, "<"), ("le", lambda a, b: a <= b, "<=")):
            bound = meta.get(key)
            if bound is not None and not (forever and key in ("lt", "le")) and not ok(value, bound):
                raise self.fail(path, f"must be {word} {bound}{unit}, got {_show(value)}")


def _float_hint(value: Any) -> str:
    """YAML 1.1 reads 1e12 (no dot, no sign) as a string: say how to write it."""
    if isinstance(value, str):
        try:
            number = float(value)
        except ValueError:
            return ""
        if math.isnan(number):   # no spelling of NaN is accepted
            return ""
        spelled = f"{number:.1e}" if math.isfinite(number) else ("-.inf" if number < 0 else ".inf")
        return f" (YAML reads {printable(value) if len(value) <= 40 else 'it'} as text: write {spelled})"
    return ""


def _kind(value: Any) -> str:
    if value is None:
        return "nothing (null)"
    if isinstance(value, dict):
        return "a mapping"
    if isinstance(value, (list, tuple)):
        return "a list"
    return f"{type(value).__name__} {_show(value)}"


def _show(value: Any, width: int = 60) -> str:
    """``repr(value)`` cut to ``width`` characters, so a 4000-digit number or a
    megabyte of text still makes a one-line message; an int keeps its digit count."""
    text = repr(value)
    if len(text) <= width:
        return text
    if isinstance(value, int):
        return f"{text[:12]}... ({len(text.lstrip('-'))} digits)"
    return text[:width - 3] + "..."
