"""The simulated driver: what a real arm's drives and encoders would report, over any physics.

:class:`SimulatedDriver` emulates the sensor and drive side of a physics
engine (:class:`rtctl.drivers.sim.physics.Physics`: ``reset``, ``advance``,
``state``); a backend is this driver with an engine named in ``Physics``
(:mod:`rtctl.drivers.sim.pymunk_arm`, :mod:`rtctl.drivers.sim.analytic_arm`).

Timing.  Tick k is at t_k = k * period.  ``read()`` first advances the
physics by one period with ``self.applied`` held constant, then measures, so
row k of a run's telemetry is the measurement at t_k together with the torque
applied during [t_k, t_{k+1}).  The first read after ``open()`` measures the
initial state without advancing.

Emulated hardware, per joint:
- encoder: counts = floor(q * cpr / 2 pi + noise), noise ~ N(0, sigma) counts,
  reported angle = counts * 2 pi / cpr;
- velocity: backward difference of the reported angle over the time since
  the previous reading (one period, or more when the loop skipped periods),
  the numerical differentiation the paper uses (0 at the first read);
- drive: the base class clamps commands to the torque limit; the command
  written at tick k acts from tick k + d (actuation delay, d ticks); no torque
  acts unless the driver is enabled, so a disabled arm falls under gravity.

The cyclic path (``read``/``write``) allocates no arrays: every buffer is
made in ``__init__`` and the arithmetic runs in a Numba kernel.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numba import njit

from rtctl.drivers.base import Driver, Measurement
from rtctl.model.errors import ConfigError, DriverError
from rtctl.model.robot import MAX_ANGLE, MAX_SPEED, Robot
from rtctl.model.schema import param

TWO_PI = 2.0 * math.pi
# Physics steps per control period, at most: 1000 steps of the longest period (1 s) is a 1 ms
# step, finer than any plant here needs; each tick runs every step, so more only slows the run.
MAX_SUBSTEPS = 1000


@dataclass(frozen=True)
class PlantOptions:
    """Config keys shared by every simulated plant (``driver.*``)."""

    # <= MAX_SUBSTEPS: every tick runs them all (1e9 made a run that never ends)
    substeps: int = param(doc="physics steps per control period", ge=1, le=MAX_SUBSTEPS)
    # <= 1e6 counts: noise wider than a million counts is no encoder's
    encoder_noise_counts: float = param(0.0, doc="standard deviation of the encoder noise", unit="counts", ge=0,
                                        le=1e6)
    # <= 1000 ticks: the delay line holds one command per tick (1e9 of them exhausted the memory);
    # 1000 ticks are 2.5 s at the default period, far beyond any drive bus's latency
    actuation_delay_ticks: int = param(0, doc="ticks between writing a command and its taking effect", ge=0,
                                       le=1000)
    # 0 .. 2^32-1, a seed any numpy generator takes (numpy refused a negative one with ValueError)
    seed: int = param(0, doc="seed of the encoder-noise generator", ge=0, le=2 ** 32 - 1)
    initial_q: tuple[float, ...] = param((), doc="initial joint angles; empty means all zero", unit="rad",
                                         ge=-MAX_ANGLE, le=MAX_ANGLE)
    initial_dq: tuple[float, ...] = param((), doc="initial joint velocities; empty means all zero", unit="rad/s",
                                          ge=-MAX_SPEED, le=MAX_SPEED)
    quantize: bool = param(True, doc="round encoder readings down to whole counts")


@njit(cache=True)
def _encode(q_true, noise, noise_std, cpr, quantize, period, first, q_prev, q_out, dq_out):
    """Encoder reading (rad) and its backward-difference velocity (rad/s).

    ``noise`` holds standard normal draws (ignored when noise_std is 0);
    ``q_prev`` is the previous reading and is updated in place.
    """
    for i in range(q_true.shape[0]):
        counts = q_true[i] * cpr[i] / TWO_PI
        if noise_std > 0.0:
            counts += noise_std * noise[i]
        if quantize:
            counts = math.floor(counts)
        q_out[i] = counts * TWO_PI / cpr[i]
        dq_out[i] = 0.0 if first else (q_out[i] - q_prev[i]) / period
        q_prev[i] = q_out[i]


class SimulatedDriver(Driver):
    """Drive and encoder emulation around the physics engine ``Physics`` (see module doc).

    ``period`` is the control period (s).  Raises :class:`ConfigError` when
    ``initial_q`` or ``initial_dq`` has neither 0 nor ``robot.n_joints`` entries.
    """

    Options = PlantOptions
    Physics: type      # the engine class, set by each backend

    def __init__(self, robot: Robot, period: float, options: PlantOptions):
        super().__init__(robot, period, options)
        self.physics = self.Physics(robot, period, options)
        n = self.n_joints
        self.q0 = initial_vector(options.initial_q, n, "driver.initial_q")
        self.dq0 = initial_vector(options.initial_dq, n, "driver.initial_dq")
        self._cpr = robot.encoder_counts().astype(float)
        self._noise = np.zeros(n)
        self._q_prev = np.zeros(n)
        # the last d commands, oldest at _delay_head; plain list so that
        # picking a row costs no view object
        self._delay = [np.zeros(n) for _ in range(options.actuation_delay_ticks)]
        self._delay_head = 0
        self._rng = np.random.default_rng(options.seed)
        self._tick = 0
        self._skipped = 0

    # -- lifecycle hooks -------------------------------------------------
    def _open(self) -> None:
        """Start over: initial state, tick 0, torque off, noise re-seeded."""
        self.physics.reset(self.q0.copy(), self.dq0.copy())
        self._rng = np.random.default_rng(self.options.seed)
        self._tick = 0
        self._skipped = 0
        self._torque_off()
        self._compile()

    def _compile(self) -> None:
        """Run every kernel of the cyclic path once now, so none compiles inside the loop."""
        self.physics.warmup()
        scratch = Measurement(self.n_joints)
        _encode(scratch.q, self._noise, 0.0, self._cpr, self.options.quantize, self.period, True,
                scratch.dq, scratch.q, scratch.dq)

    def _enable(self) -> None:
        self._torque_off()

    def _disable(self) -> None:
        # safe torque off acts at once, whatever is still in the delay line
        self._torque_off()

    def _torque_off(self) -> None:
        self.applied[:] = 0.0
        for row in self._delay:
            row[:] = 0.0
        self._delay_head = 0

    # -- cyclic path -----------------------------------------------------
    def _read(self, out: Measurement) -> None:
        if self.state == "closed":
            raise DriverError(f"{type(self).__name__}.read(): driver is closed, open it first")
        first = self._tick == 0
        elapsed = self.period * (1 + self._skipped)
        if not first:
            # periods the loop skipped pass too, with the last torque held, as on a real arm
            self.physics.advance(self.applied, elapsed)
            self._tick += self._skipped
        self._skipped = 0
        self.physics.state(out.q_true, out.dq_true)
        noise_std = self.options.encoder_noise_counts
        if noise_std > 0.0:
            self._rng.standard_normal(out=self._noise)
        _encode(out.q_true, self._noise, noise_std, self._cpr, self.options.quantize,
                elapsed, first, self._q_prev, out.q, out.dq)
        out.stamp[:] = self._tick * self.period
        self._tick += 1

    def periods_skipped(self, n: int) -> None:
        self._skipped += n

    def _write(self, tau: np.ndarray) -> None:
        """Put the clamped command into the delay line; ``applied`` becomes
        the command of ``actuation_delay_ticks`` writes ago (zero before)."""
        if not self._delay:
            np.copyto(self.applied, tau)
            return
        oldest = self._delay[self._delay_head]
        np.copyto(self.applied, oldest)
        np.copyto(oldest, tau)
        self._delay_head = (self._delay_head + 1) % len(self._delay)


def initial_vector(values: tuple[float, ...], n: int, key: str) -> np.ndarray:
    """``values`` as an array of n entries; empty means zeros."""
    if len(values) == 0:
        return np.zeros(n)
    if len(values) != n:
        raise ConfigError(f"{key}: has {len(values)} entries, the robot has {n} joints "
                          f"(give {n} values or none for all zero)")
    return np.array(values, dtype=float)
