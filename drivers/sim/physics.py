"""The physics protocol: what a simulated arm's engine must do, and nothing more.

An engine integrates the arm's equations of motion; it knows nothing of
encoders, drives, delays or the driver lifecycle.  The one simulated driver
(:class:`rtctl.drivers.sim.driver.SimulatedDriver`) adds those over any
engine, and the drive emulators (``rtctl.emulators``) step an engine of
their own through the same three calls.
"""
from __future__ import annotations

from typing import Protocol

import numpy as np


class Physics(Protocol):
    """An arm's physics engine, built as ``Engine(robot, period, options)``.

    ``period`` is the control period (s); ``options`` a dataclass holding at
    least ``substeps``, the integration steps per period.
    """

    substep: float
    """The engine's integration step, s: ``advance`` integrates whole multiples of it."""

    def reset(self, q0: np.ndarray, dq0: np.ndarray) -> None:
        """Put the arm at angles q0 (rad) moving at dq0 (rad/s), at rest in
        friction where a joint's velocity is zero and the torque allows."""

    def advance(self, tau: np.ndarray, dt: float) -> None:
        """Integrate dt seconds (rounded to whole substeps, at least one) with
        joint torques tau (Nm) held constant."""

    def state(self, q_out: np.ndarray, dq_out: np.ndarray) -> None:
        """Copy the exact joint angles (rad) and velocities (rad/s) into the arrays."""

    def warmup(self) -> None:
        """Compile the engine's kernels, if any, on scratch data (the state must not change)."""
