"""rtctl: a real-time decentralized neural backstepping joint-control daemon.

The package is layered; imports run one way, from the bottom up (checked by
the import-linter contract in pyproject.toml):

1. ``rtctl.model``     robot, dynamics, trajectory, config schema, errors
2. ``rtctl.control``   the control laws (Numba kernels and their classes)
3. ``rtctl.drivers``   the hardware: driver interface and registry, ``sim/``, ``can/``
4. ``rtctl.runtime``   loop, clock, watchdogs, safe stop, runner, supervisor, ...
5. ``rtctl.tools``, ``rtctl.cli``   the commands

``rtctl.emulators`` (emulated CAN drives for tests and ``rtctl emulate``) sits
beside the runtime; nothing below the commands imports it.
"""

# First, before any module of rtctl decorates a kernel: where numba caches them, and a damaged or
# unwritable cache made a cache miss instead of a crash (issue 10; imports no numba itself).
from rtctl import numba_cache  # noqa: F401

__version__ = "0.2.0"
