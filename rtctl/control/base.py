"""The controller interface: a control law and its own memory, nothing else.

A controller is a pure function of the measurement, the reference and its
own state (weights, integrators): no I/O, no clock, no logging.  Its
``step`` is called once per tick with preallocated arrays and must allocate
nothing; the arithmetic lives in Numba kernels compiled by :meth:`warmup`,
before the first tick.

``decentralized`` controllers compute joint i's torque from joint i's
angle, velocity and reference alone (one kernel call per joint, each seeing
only its own slice); the others are centralized and say so.
"""
from __future__ import annotations

from abc import ABC, abstractmethod
from typing import ClassVar

import numpy as np
from numba import njit

from rtctl.model.robot import Robot
from rtctl.model.trajectory import REF_WIDTH


@njit(cache=True)
def all_finite(a) -> bool:
    """True if no entry of ``a`` is NaN or infinite; allocates nothing."""
    for x in a.ravel():
        if not np.isfinite(x):
            return False
    return True


class Controller(ABC):
    name: ClassVar[str]
    decentralized: ClassVar[bool]
    model_based: ClassVar[bool]
    Params: ClassVar[type]
    # Internals recorded beside each tick (the recording's controller channel): column names, "{}" for the
    # joint's number; :meth:`probe` fills them.
    PROBES: ClassVar[tuple[str, ...]] = ()

    def __init__(self, robot: Robot, params, period: float):
        self.robot = robot
        self.params = params
        self.period = period
        self.n_joints = robot.n_joints

    @abstractmethod
    def reset(self) -> None:
        """Return to the initial memory (for DNBS: the seeded random weights)."""

    @abstractmethod
    def step(self, q: np.ndarray, dq: np.ndarray, ref: np.ndarray, tau: np.ndarray) -> None:
        """Write the torque command (Nm) for every joint into ``tau``.

        ``q``, ``dq``: measured angles (rad) and velocities (rad/s), shape (N,).
        ``ref``: the reference, shape (N, REF_WIDTH), columns of :mod:`rtctl.model.trajectory`.
        """

    def probe(self, q: np.ndarray, dq: np.ndarray, ref: np.ndarray, out: np.ndarray) -> None:
        """After :meth:`step` with the same arguments: write joint i's internals (PROBES) into
        ``out[i]``, shape (N, len(PROBES)).  Reads the controller's memory, changes nothing, allocates
        nothing."""

    def warmup(self) -> None:
        """Compile every kernel by running one step on zeros, a probe and a health check, then reset."""
        n = self.n_joints
        q, ref = np.zeros(n), np.zeros((n, REF_WIDTH))
        self.step(q, q, ref, np.zeros(n))
        self.probe(q, q, ref, np.zeros((n, len(self.PROBES))))
        self.is_finite()
        self.reset()

    def state_dict(self) -> dict[str, np.ndarray]:
        """The learned memory as named arrays (weights, covariances); empty if none."""
        return {}

    def load_state(self, state: dict[str, np.ndarray]) -> None:
        """Restore what :meth:`state_dict` returned."""

    def optional_state(self) -> frozenset[str]:
        """Keys of :meth:`state_dict` a weights file may lack (files written before the key was
        kept): :meth:`load_state` restores a default for them.  Default: none, every key is needed."""
        return frozenset()

    def start_warm(self) -> None:
        """Called after :meth:`load_state` on a warm start (``--load-weights``): adapt the
        restored memory to a start at rest.  Default: keep it as it is."""

    def is_finite(self) -> bool:
        """False once any internal state (weights, covariances) is NaN or infinite."""
        return True

    def velocity_limits(self) -> np.ndarray | None:
        """Per joint, the fastest joint speed (rad/s) the law can ask for (inf: no limit), or None if
        it has no such limit.  A law whose velocity command is clipped cannot follow a reference
        faster than that: ``rtctl check`` compares the trajectory's peak speed with it."""
        return None

    def limit_counts(self) -> dict[str, list[int]]:
        """The law's own limits that can bind, each by its config key (below ``controller.joints[i]``):
        per joint, the steps since the last :meth:`reset` at that limit (the run's summary reports
        them).  Counted by the kernels, read after the run.  Default: no such limit."""
        return {}
