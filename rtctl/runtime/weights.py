"""A controller's learned memory on disk: ``--save-weights`` and ``--load-weights``.

The file is a NumPy ``.npz`` archive of the controller's :meth:`state_dict`
arrays (for DNBS: every joint's w1, P1, w2, P2) plus a ``__meta__`` entry
naming the controller type, the robot and the joint count, so that weights
learned on one arm are not silently loaded into another.  Writes are atomic:
a file is complete or absent.
"""
from __future__ import annotations

import json
import os
import tempfile
from pathlib import Path

import numpy as np

from rtctl.control.base import Controller
from rtctl.model.errors import ConfigError, RtctlError

META = "__meta__"


def _meta(controller: Controller) -> dict:
    return {"controller": controller.name, "robot": controller.robot.name, "n_joints": controller.n_joints}


def save_weights(path: str | os.PathLike, controller: Controller) -> None:
    """Store the controller's memory; refuses a memory that is not finite."""
    if not controller.is_finite():
        raise RtctlError(f"{path}: weights not saved: the controller's state is not finite")
    state = controller.state_dict()
    path = Path(path)
    fd, tmp = tempfile.mkstemp(dir=path.parent or ".", prefix=".rtctl-", suffix=".npz")
    try:
        with os.fdopen(fd, "wb") as f:
            np.savez(f, **state, **{META: np.array(json.dumps(_meta(controller)))})
        os.replace(tmp, path)
    except BaseException:
        os.unlink(tmp)
        raise


def load_weights(path: str | os.PathLike, controller: Controller) -> None:
    """Restore a memory saved by :func:`save_weights` into ``controller`` for a warm
    start (then :meth:`Controller.start_warm`: DNBS restarts its integrators by default)."""
    try:
        with np.load(path, allow_pickle=False) as archive:
            arrays = {key: archive[key] for key in archive.files}
    except FileNotFoundError:
        raise ConfigError(f"{path}: weights file not found") from None
    except (OSError, ValueError) as exc:
        raise ConfigError(f"{path}: not a weights file: {exc}") from None
    if META not in arrays:
        raise ConfigError(f"{path}: not a weights file (no {META} entry)")
    saved = json.loads(str(arrays.pop(META)))
    expected = _meta(controller)
    for key in ("controller", "n_joints"):
        if saved.get(key) != expected[key]:
            raise ConfigError(f"{path}: weights of a {saved.get('controller')} controller for "
                              f"{saved.get('n_joints')} joints ({saved.get('robot')}); this run has a "
                              f"{expected['controller']} controller for {expected['n_joints']} joints")
    try:
        controller.load_state(arrays)
    except ConfigError as exc:
        raise ConfigError(f"{path}: {exc}") from None
    controller.start_warm()
