"""The control loop: one implementation for simulation and for the robot.

Every tick k, in this order:
  1. wait for tick k's start (the clock; whole periods already past are skipped);
  2. read the measurement of all joints (the driver);
  3. evaluate the reference for tick k (the trajectory);
  4. compute the torque command (the controller);
  5. check both (the watchdogs: a driver fault, a stale timestamp, joint and
     speed limits, the tracking error, a non-finite or long-saturated
     command, a non-finite controller state), and the telemetry writer's
     flag (a write that failed, e.g. a full disk), then write the command
     (the driver clamps it to the drives' limits) unless a check tripped;
  6. copy the tick into the running statistics and the timing histograms;
  7. check the deadline (overruns; an overrun fault cuts the torque at the
     end of the late tick);
  8. copy the tick into the telemetry block.

A fault from any check is latched, with its reason, tick and values, and the
loop stops the arm, by the one state machine below:

    RUNNING --fault, sto--> STOPPED        torque off in the faulting tick
    RUNNING --fault, ss1--> RAMPING        torque ramps from the last command
    RUNNING --stop request--> RAMPING      to zero over ramp_time, the loop
    RAMPING --ramp done--> STOPPED         running; then torque off
    RAMPING --driver fault--> STOPPED      (a second fault cuts the torque at once)
    RAMPING --2nd stop request--> STOPPED  (so does a second SIGTERM or SIGINT: STO)

A failed telemetry write is a fault like the others (``telemetry_failed``:
STO or SS1 as configured); during a stop already under way it is latched
only, the ramp goes on.  A stop requested before tick 0's command (e.g. a
SIGTERM during the warm-up, once the drives are enabled) has nothing to ramp
down: it cuts the torque in tick 0.

The ramp always ends: it lasts ``ramp_ticks`` periods of the loop's clock
(real time with --realtime, where periods missed while ramping count, so at
most ramp_time of wall time; simulated time otherwise), and ramp_ticks is at
most MAX_RAMP_TICKS, whatever ramp_time / period would make it.

Row k of the telemetry holds the measurement read at the start of tick k and
the torque applied from then until tick k+1, with the tick's timing and
state.  Nothing in the tick allocates: every array is made before the first
tick, and the copies are Numba kernels.
"""
from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np
from numba import njit

from rtctl.control.base import Controller
from rtctl.drivers.base import Driver, Measurement
from rtctl.model.trajectory import REF_WIDTH, Trajectory
from rtctl.runtime.states import RAMPING, RUNNING, STOPPED
from rtctl.runtime.stats import TrackingStats
from rtctl.runtime.telemetry import JOINT_FIELDS, TelemetryWriter
from rtctl.runtime.timing import TickTiming
from rtctl.runtime.watchdogs import REASONS, Fault, Watchdogs

EXTRA_COLUMNS = ("wake_us", "compute_us", "state", "fault")   # fault: 0, or 1 + index in REASONS
# How the torque came off (LoopResult and the summary's safe_stop.action; None: the run completed):
# sto at once, ss1 ramped to zero, ss1_cut a ramp cut short (a driver fault, a second stop request).
ACTIONS = ("sto", "ss1", "ss1_cut")

# A stop must end in bounded time whatever ramp_time / period comes to (a period of 1e-9 s made a 0.2 s
# ramp 2e8 ticks, hours of computation in simulated time).  20 000 ticks is 2 s at the shortest period
# the config takes (0.1 ms) and under a second of computation in simulated time (analytic plant); from
# 3 ms up, the config's own bound on ramp_time (60 s) comes first.  A longer ramp asked for is steeper
# (the runner says so at the start).
MAX_RAMP_TICKS = 20_000


def ramp_length(ramp_time: float, period: float) -> int:
    """The SS1 ramp in ticks: ``ramp_time`` (s, >= 0) over ``period`` (s, > 0), rounded, at most
    :data:`MAX_RAMP_TICKS`."""
    return int(round(min(ramp_time / period, MAX_RAMP_TICKS)))


class StopRequests:
    """Stop requests, counted; calling it adds one, so it can be a signal handler (any thread may call it).

    The loop reads ``count`` every tick: the first request asks for a controlled stop (SS1), a second
    one, while the torque ramps down, cuts it at once (STO).
    """

    def __init__(self):
        self.count = 0

    def __call__(self, *_) -> None:
        self.count += 1


def column_index(columns: list[str], n_joints: int) -> np.ndarray:
    """(len(JOINT_FIELDS), n_joints) column numbers of each per-joint quantity in ``columns``."""
    where = {name: i for i, name in enumerate(columns)}
    return np.array([[where[q.format(j + 1)] for j in range(n_joints)] for q in JOINT_FIELDS],
                    dtype=np.int64)


@njit(cache=True)
def _record(block, r, t, cols, ref, q, dq, q_true, dq_true, tau_cmd, tau, extra, first_extra):
    row = block[r]
    row[0] = t
    for i in range(q.shape[0]):
        row[cols[0, i]] = ref[i, 0]
        row[cols[1, i]] = q[i]
        row[cols[2, i]] = dq[i]
        row[cols[3, i]] = q_true[i]
        row[cols[4, i]] = dq_true[i]
        row[cols[5, i]] = tau_cmd[i]
        row[cols[6, i]] = tau[i]
    for j in range(extra.shape[0]):
        row[first_extra + j] = extra[j]


@njit(cache=True)
def _ramp(start, fraction, out):
    for i in range(start.shape[0]):
        out[i] = start[i] * fraction


@dataclass
class LoopResult:
    ticks: int                 # ticks executed
    fault: Fault | None        # the latched fault, None for a clean run or a requested stop
    stop: Fault | None         # what ended the run early: the fault, or the stop request
    first_tick_at: float       # perf_counter() when tick 0 started
    action: str | None = None  # how the torque came off (ACTIONS), None if the run completed
    ramp_ticks: int = 0        # ticks spent ramping down


class Loop:
    """Runs ``driver`` under ``controller`` along ``trajectory``.

    ``ramp_ticks`` is the SS1 ramp length (at most MAX_RAMP_TICKS are
    used); ``fault_ramps`` says whether a fault ramps (SS1) or cuts the
    torque at once (STO).  A stop request (``requests``, e.g. counted by a
    signal handler, or :meth:`request_stop`) ramps; a second one cuts.
    """

    def __init__(self, driver: Driver, controller: Controller, trajectory: Trajectory,
                 watchdogs: Watchdogs, clock, stats: TrackingStats,
                 telemetry: TelemetryWriter | None = None, ramp_ticks: int = 0, fault_ramps: bool = False,
                 requests: StopRequests | None = None):
        n = driver.n_joints
        self.driver, self.controller, self.trajectory = driver, controller, trajectory
        self.watchdogs, self.clock, self.stats, self.telemetry = watchdogs, clock, stats, telemetry
        self.period = clock.period
        self.ramp_ticks, self.fault_ramps = min(ramp_ticks, MAX_RAMP_TICKS), fault_ramps
        self.requests = StopRequests() if requests is None else requests
        self.meas = Measurement(n)
        self.ref = np.zeros((n, REF_WIDTH))
        self.tau_cmd = np.zeros(n)
        self.ramp_from = np.zeros(n)
        self.extra = np.zeros(len(EXTRA_COLUMNS))
        self.timing = TickTiming()
        self.cols = column_index(telemetry.columns, n) if telemetry else None
        self.first_extra = telemetry.columns.index(EXTRA_COLUMNS[0]) if telemetry else 0
        self.state = RUNNING
        self.ramp_end = -1      # the tick whose command is zero; set by the ramp's first tick
        self.ramped = 0
        self.action: str | None = None
        self.telemetry_lost = False
        self.fault: Fault | None = None
        self.stop: Fault | None = None
        self.ticks = 0          # read by the supervisor thread: the loop's heartbeat

    def request_stop(self) -> None:
        """Ask for a controlled stop (SS1) at the next tick; a second request cuts the torque (STO).
        Safe from a signal handler and from another thread."""
        self.requests()

    def warmup(self) -> None:
        """Compile the tick's kernels on scratch data, so that tick 0 compiles nothing."""
        n = self.driver.n_joints
        scratch_stats = TrackingStats(self.stats.limit, self.period, 1)
        scratch_stats.accumulate(0, self.ref, self.meas, self.tau_cmd, self.tau_cmd)
        self.trajectory.evaluate(0, self.ref)
        self.watchdogs.warmup()
        _ramp(self.ramp_from, 1.0, np.zeros(n))
        if self.telemetry is not None:
            block = np.zeros((1, len(self.telemetry.columns)))
            _record(block, 0, 0.0, self.cols, self.ref, self.meas.q, self.meas.dq, self.meas.q_true,
                    self.meas.dq_true, self.tau_cmd, np.zeros(n), self.extra, self.first_extra)

    def run(self, n_ticks: int | None) -> LoopResult:
        """Run ticks 0 .. n_ticks-1, or until stopped when n_ticks is None.  The driver must be enabled."""
        clock, wd, timing = self.clock, self.watchdogs, self.timing
        clock.start()
        first = time.perf_counter()
        k = 0
        previous = None
        while (n_ticks is None or k < n_ticks) and self.state != STOPPED:
            on_time = clock.wait(k)
            skipped, k = on_time - k, on_time
            if n_ticks is not None and k >= n_ticks:
                break
            if skipped:
                self.driver.periods_skipped(skipped)
            start = clock.now()
            self.tick(k)
            end = clock.now()
            timing.add(clock.latency * 1e6, (end - start) * 1e6,
                       None if previous is None else (start - previous) * 1e6)
            previous = start
            if clock.realtime and self.state == RUNNING:    # simulated time is never late
                self._on_fault(wd.check_deadline(k, k * self.period, clock.late(k), skipped))
            self._record(k, clock.latency * 1e6, (end - start) * 1e6)
            self.ticks += 1
            k += 1
        return LoopResult(ticks=self.ticks, fault=self.fault, stop=self.stop, first_tick_at=first,
                          action=self.action, ramp_ticks=self.ramped)

    def tick(self, k: int) -> None:
        """Steps 2-6 of tick k (module doc); :meth:`run` adds the clock, the deadline and the record."""
        driver, meas, ref, tau_cmd, wd = self.driver, self.meas, self.ref, self.tau_cmd, self.watchdogs
        t = k * self.period
        driver.read(meas)
        self.trajectory.evaluate(k, ref)
        if self.state == RUNNING:
            self.controller.step(meas.q, meas.dq, ref, tau_cmd)
            self._on_fault(wd.check_tick(k, t, meas, ref, tau_cmd, self.controller, driver))
        if self.telemetry is not None and self.telemetry.failed and not self.telemetry_lost:
            self._telemetry_failed(k, t)
        if self.state == RUNNING and self.requests.count:
            self._stop_on_request(k, t)
        if self.state == RUNNING:
            driver.write(tau_cmd)
        elif self.state == RAMPING:
            self._ramp_tick(k, t)
        self.stats.accumulate(k, ref, meas, tau_cmd, driver.applied)

    def _telemetry_failed(self, k: int, t: float) -> None:
        """The writer thread could not write (a full disk): a fault of its own, stopped as configured."""
        self.telemetry_lost = True
        fault = Fault("telemetry_failed", k, t, str(self.telemetry.error))
        self.telemetry.take_error()           # reported here, as the fault: close() does not raise it again
        if self.state == RUNNING:
            self._on_fault(fault)
        else:                                 # a stop is under way already: the record is lost, the ramp goes on
            self._latch(fault)

    def _stop_on_request(self, k: int, t: float) -> None:
        if self.ticks == 0:                   # before tick 0's write: nothing was commanded to ramp down from
            self._begin_stop(Fault("stop_requested", k, t, "stop requested before the first command: torque "
                                   "off (STO)"), ramp=False)
        elif self.requests.count == 1:
            self._begin_stop(Fault("stop_requested", k, t, "controlled stop (SS1) on request"), ramp=True)
        else:                                 # two requests before a tick saw the first: as a second one
            self._begin_stop(Fault("stop_requested", k, t, "second stop request: torque off at once (STO)"),
                             ramp=False)

    def _ramp_tick(self, k: int, t: float) -> None:
        if self.driver.fault is not None:         # a fault while ramping: torque off at once
            self._latch(Fault("driver_fault", k, t, self.driver.fault))
            self._cut("ss1_cut")
            return
        if self.requests.count >= 2:              # asked twice (SIGTERM, SIGINT): the operator wants it off now
            self._cut("ss1_cut")
            return
        if self.ramp_end < 0:
            self.ramp_end = k + self.ramp_ticks - 1
        left = max(self.ramp_end - k, 0)          # by the clock's tick number: missed periods count
        _ramp(self.ramp_from, left / self.ramp_ticks, self.tau_cmd)
        self.driver.write(self.tau_cmd)
        self.ramped += 1
        if left == 0:
            self._cut("ss1")

    def _on_fault(self, fault: Fault | None) -> None:
        if fault is not None:
            self._latch(fault)
            self._begin_stop(fault, ramp=self.fault_ramps)

    def _latch(self, fault: Fault) -> None:
        if self.fault is None:
            self.fault = fault

    def _begin_stop(self, why: Fault, ramp: bool) -> None:
        self.stop = self.stop or why
        if ramp and self.ramp_ticks > 0 and self.driver.state == "enabled":
            self.ramp_from[:] = self.driver.command   # the last torque written, already clamped
            self.ramp_end = -1
            self.state = RAMPING
        else:
            self._cut("sto")

    def _cut(self, action: str) -> None:
        """STO: torque off now; the drives are disabled.  ``action`` (ACTIONS) says how it came to this.
        (``tau_cmd`` keeps what the controller asked for in this tick, for the record.)"""
        self.driver.disable()
        self.state = STOPPED
        self.action = action

    def _record(self, k: int, wake_us: float, compute_us: float) -> None:
        tel = self.telemetry
        if tel is None:
            return
        extra = self.extra
        extra[0] = wake_us
        extra[1] = compute_us
        extra[2] = self.state
        extra[3] = 0.0 if self.fault is None else 1 + REASONS.index(self.fault.reason)
        m = self.meas
        _record(tel.block, tel.row, k * self.period, self.cols, self.ref, m.q, m.dq, m.q_true, m.dq_true,
                self.tau_cmd, self.driver.applied, extra, self.first_extra)
        tel.advance()
