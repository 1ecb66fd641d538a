"""Driver backends, chosen by name from the run config (``driver.backend``).

Adding a backend is one module with a :class:`drivers.base.Driver` subclass
and one line here.  Backends are imported only when chosen, so a missing
optional library breaks only the backend that needs it.
"""
from __future__ import annotations

import importlib

from rtctl.errors import BackendUnavailable, ConfigError

BACKENDS = {
    "pymunk": "drivers.pymunk_plant:PymunkPlant",
    "analytic": "drivers.analytic_plant:AnalyticPlant",
    "can_servo": "drivers.can_servo:CanServo",
    "mit_servo": "drivers.mit_servo:MitServo",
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
