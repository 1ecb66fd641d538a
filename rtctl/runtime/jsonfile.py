"""Strict JSON for summaries and status snapshots: NaN as null, files written whole or not at all."""
from __future__ import annotations

import json
import math
import os
import tempfile

import numpy as np


def json_safe(value):
    """NaN and infinities are not JSON: they become null; numpy scalars become Python's."""
    if isinstance(value, np.generic):
        value = value.item()
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, dict):
        return {k: json_safe(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [json_safe(v) for v in value]
    return value


def write_json(path: str, data: dict) -> None:
    """Write ``data`` as strict JSON (NaN as null) atomically: the file is complete
    or absent, never half-written."""
    folder = os.path.dirname(os.path.abspath(path))
    fd, tmp = tempfile.mkstemp(dir=folder, prefix=".rtctl-", suffix=".json")
    try:
        with os.fdopen(fd, "w") as f:
            json.dump(json_safe(data), f, indent=2, allow_nan=False)
            f.write("\n")
        os.replace(tmp, path)
    except BaseException:
        os.unlink(tmp)
        raise
