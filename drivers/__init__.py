"""Driver backends, chosen by name from the run config (``driver.backend``).

Adding a backend is one module with a :class:`rtctl.drivers.base.Driver` subclass
and one line here.  Backends are imported only when chosen, so a missing
optional library breaks only the backend that needs it.
"""
from __future__ import annotations

import importlib

from rtctl.model.errors import BackendUnavailable, ConfigError

BACKENDS = {
    "pymunk": "rtctl.drivers.sim.pymunk_arm:PymunkPlant",
    "analytic": "rtctl.drivers.sim.analytic_arm:AnalyticPlant",
    "can_servo": "rtctl.drivers.can.cia402.master:CanServo",
    "mit_servo": "rtctl.drivers.can.mit.master:MitServo",
}


def driver_class(name: str):
    """The Driver subclass registered as ``name``."""
    try:
        target = BACKENDS[name]
    except KeyError:
        raise ConfigError(f"unknown driver backend {name!r}; known: {', '.join(sorted(BACKENDS))}") from None
    module, cls = target.split(":")
    try:
        return getattr(importlib.import_module(module), cls)
    except ImportError as exc:
        raise BackendUnavailable(f"driver backend {name!r} is unavailable: {exc}") from exc
