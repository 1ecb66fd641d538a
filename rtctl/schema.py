"""Declarative config schema: dataclasses whose fields carry their own checks.

A config section is a frozen dataclass.  Each field is declared with
:func:`param`, which records its range, allowed choices and a one-line
description; :mod:`rtctl.config` walks these declarations to validate a YAML
tree and to report errors with the file, key path and line.
"""
from __future__ import annotations

import dataclasses
from typing import Any

_MISSING = dataclasses.MISSING


def param(default: Any = _MISSING, *, doc: str, unit: str = "", ge: float | None = None,
          gt: float | None = None, le: float | None = None, lt: float | None = None,
          choices: tuple | None = None, min_len: int | None = None,
          default_factory: Any = _MISSING) -> Any:
    """A config field: ``doc`` describes it, ``ge/gt/le/lt`` bound numbers
    (and every number of a list), ``choices`` restricts values, ``min_len``
    bounds list lengths.  Without a default the key is required."""
    meta = dict(doc=doc, unit=unit, ge=ge, gt=gt, le=le, lt=lt, choices=choices, min_len=min_len)
    if default_factory is not _MISSING:
        return dataclasses.field(default_factory=default_factory, metadata=meta)
    return dataclasses.field(default=default, metadata=meta)
