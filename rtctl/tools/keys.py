"""``rtctl keys [SECTION]``: every config key with its type, unit, range, default and description.

Everything is read from the schema itself, the :func:`rtctl.model.schema.param`
metadata of each section's dataclass, so the listing cannot drift from what
the loader accepts.  A tagged union (``driver.backend``, ``controller.type``,
``trajectory.type``) is listed once per member, under that member's name
(``rtctl keys driver.can_servo``); the ``emulator`` section, which only
``rtctl emulate`` reads, once per CAN backend that has emulated drives.

A key is printed as a run file and ``--set`` name it: ``driver.nodes``, not
``driver.can_servo.nodes``; ``[i]`` stands for a list index
(``--set robot.links.1.mass=4``).
"""
from __future__ import annotations

import dataclasses
import json
import math
import types
import typing
from collections.abc import Iterator
from dataclasses import dataclass
from typing import Any

from rtctl.model.errors import ConfigError
from rtctl.model.schema import Choice
from rtctl.runtime.config import OTHER_SECTIONS, RunConfig

# Column widths (characters) past which a long cell pushes only its own line instead of
# widening the whole table; the description always comes last, unbounded.
_WIDTH_CAP = {"key": 40, "type": 21, "unit": 12, "range": 26, "default": 20}
_TOP_LEVEL = "top-level keys"
_EMULATOR_DOC = "the emulated drives of rtctl emulate (rtctl run leaves this section out)"


@dataclass(frozen=True)
class Key:
    """One config key (or a note about a section that cannot be listed)."""
    select: tuple[str, ...]   # the SECTION path that finds it: ("driver", "can_servo", "nodes")
    key: str                  # as a run file and --set name it: "driver.nodes", "robot.links[i].mass"
    group: str                # heading of the section it is listed under
    type: str = ""
    unit: str = ""
    range: str = ""
    default: str | None = None   # as YAML would write it; None: the key is required
    doc: str = ""
    meta: dict = dataclasses.field(default_factory=dict, compare=False)

    def as_dict(self) -> dict:
        bounds = {k: self.meta[k] for k in ("ge", "gt", "le", "lt", "choices", "min_len")
                  if self.meta.get(k) is not None}
        return {"section": ".".join(self.select[:-1]), "key": self.key, "type": self.type, "unit": self.unit,
                "range": self.range, "bounds": bounds, "required": self.default is None,
                "default": self.default, "doc": self.doc}


# --------------------------------------------------------------------------- the schema, walked
def all_keys() -> list[Key]:
    """Every key of a run file (RunConfig, unions expanded), then the emulator sections."""
    keys = list(_dataclass_keys(RunConfig, (), "", _TOP_LEVEL))
    for section in OTHER_SECTIONS:
        keys.extend(_other_section(section))
    return keys


def _dataclass_keys(cls: type, select: tuple, prefix: str, group: str, skip: str = "") -> Iterator[Key]:
    """The keys of one dataclass section; ``prefix`` is the key path of the section ("" at the top)."""
    hints = typing.get_type_hints(cls)
    for f in dataclasses.fields(cls):
        if f.name == skip:        # a union member's own copy of its tag (trajectory ``type``)
            continue
        meta = dict(f.metadata)
        tp = meta.get("schema") or hints[f.name]
        key = f"{prefix}.{f.name}" if prefix else f.name
        here = select + (f.name,)
        if not prefix and (_is_dataclass(tp) or isinstance(tp, Choice)):
            yield from _section(f.name, tp, meta.get("doc", ""))
            continue
        yield _key(here, key, group, tp, meta, _default(f))
        item = _list_item(tp)
        if _is_dataclass(tp):
            yield from _dataclass_keys(tp, here, key, group)
        elif item is not None and _is_dataclass(item):
            yield from _dataclass_keys(item, here, f"{key}[i]", group)


def _section(name: str, tp: Any, doc: str) -> Iterator[Key]:
    """A top-level section of RunConfig: a plain dataclass, or a tagged union per member."""
    heading = f"{name}: {_plain(doc)}"
    if _is_dataclass(tp):
        yield from _dataclass_keys(tp, (name,), name, heading)
        return
    members = _members(name)
    yield Key((name, tp.tag), f"{name}.{tp.tag}", heading, "str", range=_one_of(members), default=None,
              doc=f"selects the {name}'s keys below, one set per {tp.tag}")
    for member in members:
        group = f"{name} ({tp.tag}: {member})"
        try:
            cls = tp.resolve(member)
        except ConfigError as exc:     # e.g. a backend whose optional library is not installed
            yield Key((name, member, ""), "", group, doc=f"unavailable: {exc}")
            continue
        yield from _dataclass_keys(cls, (name, member), name, group, skip=tp.tag)


def _members(section: str) -> list[str]:
    """The registered member names of a union section, in registry order."""
    if section == "driver":
        from rtctl.drivers import BACKENDS
        return list(BACKENDS)
    if section == "controller":
        from rtctl.control import CONTROLLERS
        return list(CONTROLLERS)
    if section == "trajectory":
        from rtctl.model.trajectory import TRAJECTORIES
        return list(TRAJECTORIES)
    raise TypeError(f"keys: no registry known for the union section {section!r}")


def _other_section(section: str) -> Iterator[Key]:
    """A section for programs other than the daemon; today only ``emulator``, per CAN backend."""
    if section != "emulator":
        raise TypeError(f"keys: no listing known for the section {section!r}")
    from rtctl.tools.emulate import EMULATORS, emulator_class
    for backend in EMULATORS:
        group = f"emulator (driver.backend: {backend}): {_EMULATOR_DOC}"
        yield from _dataclass_keys(emulator_class(backend).Options, ("emulator", backend), "emulator", group)


def _is_dataclass(tp: Any) -> bool:
    """A dataclass type (a section); not an instance such as a :class:`Choice`."""
    return isinstance(tp, type) and dataclasses.is_dataclass(tp)


def _key(select: tuple, key: str, group: str, tp: Any, meta: dict, default: str | None) -> Key:
    return Key(select, key, group, _type_name(tp), meta.get("unit", ""), _range(tp, meta), default,
               _plain(meta.get("doc", "")), meta)


# --------------------------------------------------------------------------- one key's columns
def _list_item(tp: Any) -> Any:
    """The item type of ``tuple[T, ...]`` (through ``| None``), else None."""
    tp = _without_none(tp)
    return typing.get_args(tp)[0] if typing.get_origin(tp) is tuple else None


def _without_none(tp: Any) -> Any:
    if typing.get_origin(tp) in (typing.Union, types.UnionType):
        return next(a for a in typing.get_args(tp) if a is not type(None))
    return tp


def _type_name(tp: Any) -> str:
    """``float``, ``list of int``, ``float or null``, ``mapping``, ``list of mappings``."""
    if typing.get_origin(tp) in (typing.Union, types.UnionType):
        return f"{_type_name(_without_none(tp))} or null"
    if typing.get_origin(tp) is tuple:
        item = typing.get_args(tp)[0]
        return "list of mappings" if _is_dataclass(item) else f"list of {_type_name(item)}"
    if _is_dataclass(tp) or tp is dict or typing.get_origin(tp) is dict:
        return "mapping"
    return getattr(tp, "__name__", str(tp))


def _range(tp: Any, meta: dict) -> str:
    """The accepted values: ``> 0, <= 1``; ``one of a, b``; bounds of a list apply to each entry."""
    parts = []
    if meta.get("choices") is not None:
        parts.append(_one_of(meta["choices"]))
    for name, word in (("gt", ">"), ("ge", ">="), ("lt", "<"), ("le", "<=")):
        if meta.get(name) is not None:
            parts.append(f"{word} {meta[name]:g}")
    text = ", ".join(parts)
    is_list = _list_item(tp) is not None
    if text and is_list:
        text = "each " + text
    if meta.get("min_len") is not None:
        n = meta["min_len"]
        text = ", ".join(filter(None, [f"at least {n} entr{'y' if n == 1 else 'ies'}", text]))
    if _without_none(tp) is float and meta.get("finite", True) is False:
        text = ", ".join(filter(None, [text, ".inf allowed"]))
    return text


def _one_of(values) -> str:
    return "one of " + ", ".join(_yaml(v) for v in values)


def _default(f: dataclasses.Field) -> str | None:
    if f.default is not dataclasses.MISSING:
        return _yaml(f.default)
    if f.default_factory is not dataclasses.MISSING:
        return _yaml(f.default_factory())
    return None


def _yaml(value: Any) -> str:
    """``value`` as a run file would write it."""
    if value is None:
        return "null"
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        return (".inf" if value > 0 else "-.inf") if math.isinf(value) else repr(value)
    if isinstance(value, str):
        return value if value and value.strip() == value and value[0] not in "[{'\"#" else json.dumps(value)
    if isinstance(value, (tuple, list)):
        if any(dataclasses.is_dataclass(v) for v in value):
            return f"[{len(value)} entries]"
        return "[" + ", ".join(_yaml(v) for v in value) + "]"
    if isinstance(value, dict):
        return "{" + ", ".join(f"{k}: {_yaml(v)}" for k, v in value.items()) + "}"
    return str(value)


def _plain(doc: str) -> str:
    """A description as plain terminal text (the docs quote commands in backticks)."""
    return doc.replace("`", "")


# --------------------------------------------------------------------------- selecting, printing
def select(keys: list[Key], section: str | None) -> list[Key]:
    """The keys under ``section`` (a dotted path such as ``loop``, ``driver.can_servo``,
    ``robot.links``, or a key as a run file names it, ``driver.bus``); ConfigError
    naming the known sections if nothing is there."""
    if not section:
        return keys
    parts = tuple(section.split("."))
    found = [k for k in keys if k.select[:len(parts)] == parts or _key_parts(k)[:len(parts)] == parts]
    if not found:
        raise ConfigError(f"unknown section {section!r} for rtctl keys; known sections: "
                          f"{', '.join(known_sections(keys))} (or a key below one of them)")
    return found


def _key_parts(k: Key) -> tuple[str, ...]:
    return tuple(k.key.replace("[i]", "").split(".")) if k.key else ()


def known_sections(keys: list[Key]) -> list[str]:
    """Section paths of at most two parts that hold keys: ``loop``, ``driver.can_servo``, ``robot.links``."""
    out = {".".join(k.select[:n]) for k in keys for n in (1, 2) if len(k.select) > n}
    return sorted(out)


def format_keys(keys: list[Key]) -> str:
    """One key per line, columns aligned, each section under a heading line."""
    widths = {col: min(_WIDTH_CAP[col], max((len(_cell(k, col)) for k in keys), default=0)) for col in _WIDTH_CAP}
    lines, group = [], None
    for k in keys:
        if k.group != group:
            if lines:
                lines.append("")
            if k.group:
                lines.append(k.group)
            group = k.group
        if not k.key:                                  # a note: an unavailable union member
            lines.append(f"  ({k.doc})")
            continue
        row = "  " + "".join(_cell(k, col).ljust(widths[col]) + "  " for col in _WIDTH_CAP)
        lines.append((row + k.doc).rstrip())
    return "\n".join(lines)


def _cell(k: Key, col: str) -> str:
    if col == "default":
        return "required" if k.default is None else f"default {k.default}"
    return getattr(k, col)


def main(section: str | None, as_json: bool) -> str:
    """The text ``rtctl keys`` prints."""
    keys = select(all_keys(), section)
    if as_json:
        return json.dumps([k.as_dict() for k in keys if k.key], indent=2)
    return format_keys(keys)
