"""The driver interface: what the loop may ask of any joint hardware.

Lifecycle (after ros2_control): ``closed --open()--> opened`` (states are
readable, no torque) ``--enable()--> enabled`` (torque allowed)
``--disable()--> opened --close()--> closed``.  ``disable`` and ``close`` are
safe to call twice and from any state, so a safe stop can always call them.

A backend implements the underscored hooks only; this base class owns the
lifecycle, the clamping of commands to the drives' torque limits and the
latched fault, the way python-can's ``BusABC`` owns ``recv``'s time-out.
"""
from __future__ import annotations

from abc import ABC, abstractmethod
from collections import Counter

import numpy as np
from numba import njit

from rtctl.model.errors import DriverError
from rtctl.model.robot import Robot


@njit(cache=True)
def _clamp(tau, limit, out):
    """out = tau clamped to [-limit, limit]; a NaN command becomes 0 (no torque)."""
    for i in range(tau.shape[0]):
        t = tau[i]
        if not (t == t):
            t = 0.0
        out[i] = min(max(t, -limit[i]), limit[i])


class Measurement:
    """One timestamped reading of all joints, filled in place by :meth:`Driver.read`.

    ``stamp[i]`` is the time of joint i's reading in seconds (simulated time for
    plants, the monotonic clock for hardware).  ``q``/``dq`` are what the
    encoders and drives report (rad, rad/s); ``q_true``/``dq_true`` are the
    plant's exact state where a simulation knows it, NaN otherwise.
    """

    __slots__ = ("stamp", "q", "dq", "q_true", "dq_true")

    def __init__(self, n_joints: int):
        self.stamp = np.zeros(n_joints)
        self.q = np.zeros(n_joints)
        self.dq = np.zeros(n_joints)
        self.q_true = np.full(n_joints, np.nan)
        self.dq_true = np.full(n_joints, np.nan)


class Driver(ABC):
    """Joint hardware for ``robot``, read and commanded once per ``period`` seconds.

    Subclasses set ``Options`` to the dataclass of their config keys.
    """

    Options: type
    # Whether enable() may follow disable() in one session (the loop's STOPPED -> HOLD on an operator's
    # command), and read() works in between.  A backend whose disable tears its drives down says False.
    reenable: bool = True
    # What the drives report beyond q and dq, recorded beside each tick (the recording's drive channel):
    # column names, "{}" for the joint's number; the backend keeps ``feedback[i]`` (N, len(FEEDBACK)) current.
    FEEDBACK: tuple[str, ...] = ()

    def __init__(self, robot: Robot, period: float, options):
        self.robot = robot
        self.period = period
        self.options = options
        self.n_joints = robot.n_joints
        self.torque_limit = robot.torque_limits()
        self.command = np.zeros(self.n_joints)   # last command after clamping, Nm
        self.applied = np.zeros(self.n_joints)   # torque acting from now to the next tick, Nm
        self.feedback = np.zeros((self.n_joints, len(self.FEEDBACK)))
        self.state = "closed"
        self._fault: str | None = None
        self.events: list[str] = []              # what happened, in words (set-up notes, warnings): the summary's
        self.counters: Counter = Counter()       # counted occurrences (frames, misses, EMCY codes)

    # -- lifecycle -----------------------------------------------------
    def open(self) -> None:
        """Compile the clamp kernel, then open the hardware, so that the first tick compiles nothing
        (here, not in ``__init__``: ``rtctl check`` builds a driver and must compile nothing; and
        before ``_open``: once the drives are open their command time-outs run, and a compile
        there took them past a MIT motor's).  Raises DriverError if the driver is already open;
        what the backend raises passes through."""
        if self.state != "closed":
            raise DriverError(f"{type(self).__name__}.open(): driver is already {self.state}")
        _clamp(self.command, self.torque_limit, self.command)
        self._open()
        self.state = "opened"

    def enable(self) -> None:
        if self.state != "opened":
            raise DriverError(f"{type(self).__name__}.enable(): driver is {self.state}, must be opened")
        if self._fault is not None:
            raise DriverError(f"{type(self).__name__}.enable(): driver is in fault: {self._fault}")
        self._enable()
        self.state = "enabled"

    def disable(self) -> None:
        """Torque off.  Safe from any state; never raises for a driver already off."""
        if self.state == "enabled":
            self.command[:] = 0.0
            self._disable()
            self.state = "opened"

    def close(self) -> None:
        self.disable()
        if self.state == "opened":
            self._close()
            self.state = "closed"

    def __enter__(self):
        self.open()
        return self

    def __exit__(self, *exc):
        self.close()
        return False

    # -- cyclic path -----------------------------------------------------
    def read(self, out: Measurement) -> None:
        """Fill ``out`` with the newest measurement of every joint."""
        self._read(out)

    def write(self, tau: np.ndarray) -> None:
        """Command joint torques (Nm); each is clamped to its drive's limit,
        as the drive itself would, and a NaN becomes zero.  Ignored unless enabled."""
        if self.state != "enabled":
            return
        _clamp(tau, self.torque_limit, self.command)
        self._write(self.command)

    def periods_skipped(self, n: int) -> None:
        """The loop skipped n whole periods (it was late).  Hardware needs nothing:
        its time passed anyway, with the drives holding the last command.  A
        simulated plant must integrate those periods too."""

    @property
    def fault(self) -> str | None:
        """The latched fault reason, or None.  Only a new driver clears it."""
        return self._fault

    def _latch_fault(self, reason: str) -> None:
        if self._fault is None:
            self._fault = reason

    # -- backend hooks -----------------------------------------------------
    @abstractmethod
    def _open(self) -> None: ...

    def _enable(self) -> None:
        pass

    def _disable(self) -> None:
        self._write(self.command)

    def _close(self) -> None:
        pass

    @abstractmethod
    def _read(self, out: Measurement) -> None: ...

    @abstractmethod
    def _write(self, tau: np.ndarray) -> None:
        """Send the clamped command; set ``self.applied`` to the torque that
        will act from now until the next tick."""
