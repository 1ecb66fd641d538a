"""Control laws, chosen by name from the run config (``controller.type``).

Adding a controller is one module with a
:class:`rtctl.control.base.Controller` subclass and one line here.
"""
from __future__ import annotations

import importlib

from rtctl.model.errors import ConfigError

CONTROLLERS = {
    "dnbs": "rtctl.control.dnbs:DNBS",
    "pid": "rtctl.control.pid:PID",
    "pd_gravity": "rtctl.control.pd_gravity:PDGravity",
    "computed_torque": "rtctl.control.computed_torque:ComputedTorque",
}


def controller_class(name: str):
    """The Controller subclass registered as ``name``."""
    try:
        module, cls = CONTROLLERS[name].split(":")
    except KeyError:
        raise ConfigError(f"unknown controller type {name!r}; known: {', '.join(sorted(CONTROLLERS))}") from None
    return getattr(importlib.import_module(module), cls)
