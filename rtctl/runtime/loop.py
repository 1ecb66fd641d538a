"""The control loop: one implementation for simulation and for the robot.

Every tick k, in this order:
  1. wait for tick k's start (the clock; whole periods already past are skipped);
  2. read the measurement of all joints (the driver) and check it, per joint,
     before the controller sees it (the watchdogs: a driver fault, a stale or
     implausible reading, speed and joint limits);
  3. act on what came in: the first tick's start (motion.start), an operator's
     command (the mailbox), a stop request (a signal);
  4. evaluate the reference (rtctl.runtime.motion: a hold, a profile, the
     trajectory) for the motion's tick: k less the periods the loop skipped
     (``lag``), so that after a stall the reference goes on from where it was
     instead of jumping ahead by the stall (which the arm, not controlled
     meanwhile, did not follow: the controller would slam the torque to catch
     up);
  5. compute the torque command (the controller; a joint whose reading is stale,
     but not yet for watchdogs.stale_ticks, keeps its last command) and check it (the watchdogs:
     a non-finite torque, the tracking error, a long-saturated command, a
     non-finite controller state), and the telemetry writer's flag (a write
     that failed, e.g. a full disk); then write it (the driver clamps it);
  6. copy the tick into the running statistics (only a tick that began with
     the drives enabled and a measurement that passed) and the timing histograms;
  7. check the deadline (overruns);
  8. copy the tick into the telemetry block.

The lifecycle (rtctl.runtime.states), one state machine acting on every
fault, stop request and command:

    start --motion.start run---> APPROACH --at the trajectory's start--> RUN
    start --motion.start hold--> HOLD       (the measured pose)
    start --motion.start step--> RUN        (the trajectory from tick 0, wherever the arm is)
    HOLD, STOPPED --start--> APPROACH (to the trajectory's start) --> RUN
    HOLD, STOPPED --move q / play--> APPROACH --> HOLD at q / RUN the new trajectory
    APPROACH, RUN --hold--> HOLD: the reference comes to rest (the stop's profile) and is held there
    HOLD, APPROACH, RUN --stop, a signal, a fault (ss1)--> STOPPING
    STOPPING --every joint at rest for rest_time, or stop_timeout--> STOPPED (FAULT if a fault is latched)
    any enabled state --a fault (sto, or CUT_AT_ONCE), a 2nd signal--> torque off at once: FAULT (STOPPED)
    FAULT --reset, the cause gone--> STOPPED

STOPPING is the controlled stop SS1 under feedback (IEC 61800-5-2 SS1-d): the
reference decelerates from where it was to rest within
motion.max_deceleration (rtctl.model.profiles) and then holds, the
controller and the watchdogs keep running; the drives are disabled once every
joint has been slower than safe_stop.rest_speed for rest_time, or when
stop_timeout ends.  A second fault while stopping is latched (the first one
stays the run's fault); one that makes control meaningless, or a second stop
signal, cuts the torque at once.  Which stop was taken is recorded (ACTIONS).

A run with a command socket (``wait=True``) waits in STOPPED and FAULT for a
command; without one, nobody could command it, so reaching STOPPED or FAULT
ends the run.  A stop asked for by a signal always ends it.  The drives are
enabled again from STOPPED only by a driver that can (``Driver.reenable``).

A stop requested before tick 0's command (e.g. a SIGTERM during the warm-up,
once the drives are enabled) has nothing to stop: it cuts the torque in tick 0.

Row k of the telemetry holds the measurement read at the start of tick k and
the torque applied from then until tick k+1, with the tick's timing and
state.  Nothing in the tick allocates: every array is made before the first
tick, and the copies are Numba kernels.  A transition plans a profile (a few
kernel calls) and, for a fault, builds its Fault.
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np
from numba import njit

from rtctl.control.base import Controller
from rtctl.drivers.base import Driver, Measurement
from rtctl.model.errors import RtctlError
from rtctl.model.trajectory import REF_WIDTH
from rtctl.runtime import mailbox as mb
from rtctl.runtime.motion import TRAJECTORY, Motion
from rtctl.runtime.states import APPROACH, ENABLED, FAULT, HOLD, RUN, STOPPED, STOPPING
from rtctl.runtime.stats import TrackingStats
from rtctl.runtime.telemetry import JOINT_FIELDS, TelemetryWriter
from rtctl.runtime.timing import TickTiming
from rtctl.runtime.watchdogs import CUT_AT_ONCE, REASONS, Fault, Watchdogs

EXTRA_COLUMNS = ("wake_us", "compute_us", "state", "fault")   # fault: 0, or 1 + index in REASONS
# How the torque came off (LoopResult and the summary's safe_stop.action; None: the run completed):
# sto at once; ss1 the controlled stop, at rest; ss1_timeout the controlled stop, its time out;
# ss1_cut a controlled stop cut short (a fault that makes control meaningless, a second stop signal).
ACTIONS = ("sto", "ss1", "ss1_timeout", "ss1_cut")


@dataclass(frozen=True)
class Lifecycle:
    """What the state machine does (from motion.* and safe_stop.*), in ticks where it counts."""
    start: str = "run"            # motion.start: run, hold, step
    fault_ss1: bool = False       # safe_stop.on_fault == "ss1"
    rest_speed: float = 0.01      # rad/s
    rest_ticks: int = 20
    stop_ticks: int = 800         # the stop time-out
    tolerance: float = 1e-3       # rad: no approach needed within this
    wait: bool = False            # a command socket: wait in STOPPED and FAULT


def lifecycle(cfg, period: float, wait: bool) -> Lifecycle:
    """The Lifecycle of RunConfig ``cfg`` at ``period`` (s)."""
    s = cfg.safe_stop
    return Lifecycle(start=cfg.motion.start, fault_ss1=s.on_fault == "ss1", rest_speed=s.rest_speed,
                     rest_ticks=max(1, int(math.ceil(s.rest_time / period - 1e-9))),
                     stop_ticks=max(1, int(round(s.stop_timeout / period))), tolerance=cfg.motion.tolerance,
                     wait=wait)


class StopRequests:
    """Stop requests, counted; calling it adds one, so it can be a signal handler (any thread may call it).

    The loop reads ``count`` every tick: the first request asks for the controlled stop (SS1), a
    second one cuts the torque at once (STO).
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
def _record_joints(block, r, values, first):
    """values (N, m) into the row from column ``first`` on, joint by joint (telemetry.joint_columns)."""
    row = block[r]
    m = values.shape[1]
    for i in range(values.shape[0]):
        for k in range(m):
            row[first + i * m + k] = values[i, k]


def _first_column(telemetry: TelemetryWriter | None, formats: tuple[str, ...]) -> int:
    """The column of joint 1's first value of ``formats`` (a driver's FEEDBACK, a controller's PROBES),
    or -1: none recorded."""
    if telemetry is None or not formats or formats[0].format(1) not in telemetry.columns:
        return -1
    return telemetry.columns.index(formats[0].format(1))


@njit(cache=True)
def _at_rest(dq, rest_speed):
    for i in range(dq.shape[0]):
        if not abs(dq[i]) < rest_speed:
            return False
    return True


@njit(cache=True)
def _hold_stale(tau_cmd, last, stale):
    """A joint whose reading is stale keeps its last command: the controller's answer to data that is
    not fresh is not written (the reading itself faults at watchdogs.stale_ticks)."""
    for i in range(tau_cmd.shape[0]):
        if stale[i] > 0:
            tau_cmd[i] = last[i]


@njit(cache=True)
def _moved(q, q0, bound):
    """True if any joint moved farther than ``bound`` (rad) from ``q0``."""
    for i in range(q.shape[0]):
        if abs(q[i] - q0[i]) > bound:
            return True
    return False


@njit(cache=True)
def _offset(q, ref, tolerance):
    """True if any joint is farther than ``tolerance`` from ``ref``'s angle, or ``ref`` moves."""
    for i in range(q.shape[0]):
        if abs(q[i] - ref[i, 0]) > tolerance or ref[i, 1] != 0.0 or ref[i, 2] != 0.0:
            return True
    return False


@dataclass
class LoopResult:
    ticks: int                 # ticks executed
    fault: Fault | None        # the latched fault, None for a clean run or a requested stop
    stop: Fault | None         # what ended the run early: the fault, or the stop request
    first_tick_at: float       # perf_counter() when tick 0 started
    action: str | None = None  # how the torque came off (ACTIONS), None if the run completed
    stop_ticks: int = 0        # ticks spent in the controlled stop
    faults: tuple = ()         # every fault latched (a reset one included), oldest first


class Loop:
    """Runs ``driver`` under ``controller`` along the references of ``motion`` (module doc).

    ``life`` is what the state machine does (:class:`Lifecycle`); ``requests`` counts the stop
    signals (:class:`StopRequests`); ``mailbox`` brings the operator's commands
    (rtctl.runtime.mailbox, read once a tick).
    """

    def __init__(self, driver: Driver, controller: Controller, motion: Motion, watchdogs: Watchdogs, clock,
                 stats: TrackingStats, telemetry: TelemetryWriter | None = None, life: Lifecycle = Lifecycle(),
                 requests: StopRequests | None = None, mailbox: mb.Mailbox | None = None):
        n = driver.n_joints
        self.driver, self.controller, self.motion = driver, controller, motion
        self.watchdogs, self.clock, self.stats, self.telemetry = watchdogs, clock, stats, telemetry
        self.period = clock.period
        self.life = life
        self.requests = StopRequests() if requests is None else requests
        self.mailbox = mb.Mailbox(n) if mailbox is None else mailbox
        self.meas = Measurement(n)
        self.ref = np.zeros((n, REF_WIDTH))
        self.tau_cmd = np.zeros(n)
        self.extra = np.zeros(len(EXTRA_COLUMNS))
        self.timing = TickTiming()
        self.cols = column_index(telemetry.columns, n) if telemetry else None
        self.first_extra = telemetry.columns.index(EXTRA_COLUMNS[0]) if telemetry else 0
        self.probes = np.zeros((n, len(controller.PROBES)))
        self.feedback_at = _first_column(telemetry, driver.FEEDBACK)
        self.probes_at = _first_column(telemetry, controller.PROBES)
        self.state = HOLD
        self.started = False
        self.ref_tick = -1          # the tick self.ref was evaluated for: a transition starts from it
        self.periods = 1            # periods since the last tick (more after skipped ones)
        self.lag = 0                # periods skipped so far: the motion's tick is k - lag
        self.signals_seen = 0
        self.stop_began = 0         # tick the controlled stop began
        self.rest = 0               # ticks in a row every joint was at rest, while stopping
        self.rest_from = np.zeros(n)    # the pose at the first of them
        self.stop_ticks = 0
        self.action: str | None = None
        self.telemetry_lost = False
        self.fault: Fault | None = None
        self.faults: list[Fault] = []
        self.stop: Fault | None = None
        self.ticks = 0              # read by the supervisor thread: the loop's heartbeat

    def request_stop(self) -> None:
        """Ask for the controlled stop (SS1) at the next tick; a second request cuts the torque (STO).
        Safe from a signal handler and from another thread."""
        self.requests()

    @property
    def finished(self) -> bool:
        """The run is over: stopped or faulted with nobody to command it, or stopped on a signal."""
        return self.state in (STOPPED, FAULT) and (not self.life.wait or self.requests.count > 0)

    def warmup(self) -> None:
        """Compile the tick's kernels on scratch data, so that tick 0 compiles nothing."""
        n = self.driver.n_joints
        scratch_stats = TrackingStats(self.stats.limit, self.period, 1)
        scratch_stats.accumulate(0, self.ref, self.meas, self.tau_cmd, self.tau_cmd)
        self.motion.warmup()
        self.watchdogs.warmup()
        _at_rest(self.meas.dq, 1.0)
        _moved(self.meas.q, self.rest_from, 1.0)
        _hold_stale(self.tau_cmd, self.tau_cmd.copy(), self.watchdogs.stale)
        _offset(self.meas.q, self.ref, 1.0)
        if self.telemetry is not None:
            block = np.zeros((1, len(self.telemetry.columns)))
            _record(block, 0, 0.0, self.cols, self.ref, self.meas.q, self.meas.dq, self.meas.q_true,
                    self.meas.dq_true, self.tau_cmd, np.zeros(n), self.extra, self.first_extra)
            _record_joints(np.zeros((1, self.probes.size)), 0, self.probes, 0)

    def run(self, n_ticks: int | None) -> LoopResult:
        """Run ticks 0 .. n_ticks-1, or until finished when n_ticks is None.  The driver must be enabled."""
        clock, wd, timing = self.clock, self.watchdogs, self.timing
        clock.start()
        first = time.perf_counter()
        k = 0
        previous = None
        while (n_ticks is None or k < n_ticks) and not self.finished:
            on_time = clock.wait(k)
            skipped, k = on_time - k, on_time
            if n_ticks is not None and k >= n_ticks:
                break
            if skipped:
                self.driver.periods_skipped(skipped)
                self.lag += skipped
            self.periods = skipped + 1
            start = clock.now()
            self.tick(k)
            end = clock.now()
            timing.add(clock.latency * 1e6, (end - start) * 1e6,
                       None if previous is None else (start - previous) * 1e6)
            previous = start
            if clock.realtime and self.state in ENABLED:    # simulated time is never late
                self._on_fault(wd.check_deadline(k, k * self.period, clock.late(k), skipped), k)
            self._record(k, clock.latency * 1e6, (end - start) * 1e6)
            self.ticks += 1
            k += 1
        return LoopResult(ticks=self.ticks, fault=self.fault, stop=self.stop, first_tick_at=first,
                          action=self.action, stop_ticks=self.stop_ticks, faults=tuple(self.faults))

    # ------------------------------------------------------------------ the tick
    def tick(self, k: int) -> None:
        """Steps 2-6 of tick k (module doc); :meth:`run` adds the clock, the deadline and the record."""
        driver, meas, ref, tau_cmd, wd = self.driver, self.meas, self.ref, self.tau_cmd, self.watchdogs
        t = k * self.period
        enabled = self.state in ENABLED
        if enabled or driver.reenable:
            driver.read(meas)
        measured_ok = enabled
        if enabled:
            fault = wd.check_measurement(k, t, meas, driver, self.periods)
            measured_ok = fault is None
            self._on_fault(fault, k)
        if not self.started:
            self._start(k)
        if self.mailbox.pending():
            self._command(k, t)
        if self.requests.count > self.signals_seen:
            self._on_signal(k, t)
        m = k - self.lag
        self.motion.evaluate(m, ref)
        self.ref_tick = m
        if self.state == APPROACH and self.motion.mode == TRAJECTORY:
            self.state = RUN
        if self.state in ENABLED:
            self.controller.step(meas.q, meas.dq, ref, tau_cmd)
            _hold_stale(tau_cmd, driver.command, wd.stale)
            self._on_fault(wd.check_command(k, t, meas, ref, tau_cmd, self.controller), k)
        if self.telemetry is not None and self.telemetry.failed and not self.telemetry_lost:
            self._telemetry_failed(k, t)
        if self.state in ENABLED:
            driver.write(tau_cmd)
        if self.state == STOPPING:
            self._stopping(k)
        elif self.state == APPROACH and self.motion.at_rest():
            self.state = HOLD                 # a move to a pose has arrived
        if measured_ok:
            self.stats.accumulate(k, ref, meas, tau_cmd, driver.applied)

    # ------------------------------------------------------------------ transitions
    def _start(self, k: int) -> None:
        """Tick 0: the drives are enabled; hold where the arm is, then what motion.start says."""
        self.started = True
        if self.state not in ENABLED:          # tick 0's measurement faulted
            return
        m = k - self.lag
        self.motion.hold(self.meas.q)
        self.motion.evaluate(m, self.ref)      # the reference "before" tick 0: the measured pose
        self.ref_tick = m - 1
        if self.life.start == "step":
            self.motion.play(m)
            self.state = RUN
        elif self.life.start == "run":
            self._approach_trajectory(k, None)

    def _approach_trajectory(self, k: int, trajectory) -> bool:
        """Approach the trajectory's start from the reference held, then run it; False if the
        limits allow no approach.  Within motion.tolerance of a start at rest, no approach."""
        traj = trajectory or self.motion.trajectory
        m = k - self.lag
        traj.evaluate(0, self.ref)
        if not _offset(self.meas.q, self.ref, self.life.tolerance):
            self.motion.play(m, traj)
            self.state = RUN
            return True
        self.motion.evaluate(m - 1, self.ref)  # back to the held reference
        if self.motion.approach(m - 1, self.ref, trajectory=traj) < 0.0:
            return False
        self.state = APPROACH
        return True

    def _on_signal(self, k: int, t: float) -> None:
        self.signals_seen = self.requests.count
        if self.state not in ENABLED:
            return
        if self.ticks == 0:                    # before tick 0's write: nothing was commanded to stop from
            self._stop_now(Fault("stop_requested", k, t, "stop requested before the first command: torque "
                                 "off (STO)"), "sto")
        elif self.requests.count > 1:          # asked twice (SIGTERM, SIGINT): the operator wants it off now
            self._stop_now(Fault("stop_requested", k, t, "second stop request: torque off at once (STO)"),
                           "ss1_cut" if self.state == STOPPING else "sto")
        elif self.state != STOPPING:           # (a stop under way, an operator's or a fault's, goes on)
            self._begin_stop(k, Fault("stop_requested", k, t, "controlled stop (SS1) on request"))

    def _on_fault(self, fault: Fault | None, k: int) -> None:
        if fault is None:
            return
        self._latch(fault)
        if self.state not in ENABLED:
            return
        if fault.reason in CUT_AT_ONCE:
            self._stop_now(fault, "ss1_cut" if self.state == STOPPING else "sto")
        elif self.state != STOPPING:
            if self.life.fault_ss1:
                self._begin_stop(k, fault)
            else:
                self._stop_now(fault, "sto")

    def _latch(self, fault: Fault) -> None:
        if self.fault is None:
            self.fault = fault
        if len(self.faults) < 100:              # the record: an endless run must not grow it forever
            self.faults.append(fault)

    def _telemetry_failed(self, k: int, t: float) -> None:
        """The writer thread could not write (a full disk): a fault of its own, stopped as configured."""
        self.telemetry_lost = True
        fault = Fault("telemetry_failed", k, t, str(self.telemetry.error))
        self.telemetry.take_error()           # reported here, as the fault: close() does not raise it again
        self._on_fault(fault, k)

    def _begin_stop(self, k: int, why: Fault) -> None:
        """The controlled stop from tick k: the reference comes to rest, under feedback."""
        self.stop = self.stop or why
        self.motion.stop(self.ref_tick, self.ref)     # from the last reference evaluated (tick k - 1 or k)
        self.stop_began = k
        self.rest = 0
        self.state = STOPPING

    def _stopping(self, k: int) -> None:
        """One tick of the controlled stop (after its command is written).

        At rest: the reference holds, every joint's measured speed is below rest_speed for
        rest_ticks in a row, and over those ticks no joint moved more than rest_speed allows (a
        speed from an encoder's difference over one tick is coarse: 3.8e-3 rad/s per count on arm
        A's elbow; over the window, 2e-4 rad/s: a standstill window, as drives monitor it).
        """
        self.stop_ticks += 1
        life = self.life
        if self.motion.at_rest() and _at_rest(self.meas.dq, life.rest_speed):
            if self.rest == 0:
                self.rest_from[:] = self.meas.q
            self.rest += 1
        else:
            self.rest = 0
        if self.rest >= life.rest_ticks:
            if not _moved(self.meas.q, self.rest_from, life.rest_speed * (self.rest - 1) * self.period):
                self._torque_off("ss1")
                return
            self.rest = 0                     # crept on meanwhile: not at rest; watch a new window
        if k - self.stop_began + 1 >= life.stop_ticks:
            self._torque_off("ss1_timeout")

    def _stop_now(self, why: Fault, action: str) -> None:
        self.stop = self.stop or why
        self._torque_off(action)

    def _torque_off(self, action: str) -> None:
        """STO: torque off now; the drives are disabled.  ``action`` (ACTIONS) says how it came to this.
        (``tau_cmd`` keeps what the controller asked for in this tick, for the record.)"""
        self.driver.disable()
        self.state = FAULT if self.fault is not None else STOPPED
        self.action = action

    # ------------------------------------------------------------------ commands
    def _command(self, k: int, t: float) -> None:
        """The operator's command in the mailbox: act on it or refuse it, and answer."""
        box = self.mailbox
        kind, state = box.kind, self.state
        code = mb.WRONG_STATE
        if kind == mb.STOP:
            if state in ENABLED and state != STOPPING:
                self._begin_stop(k, Fault("stop_requested", k, t, "controlled stop (SS1) on the operator's "
                                          "command"))
            code = mb.ACCEPTED                # stopped or faulted already: nothing to do
        elif kind == mb.RESET:
            code = self._reset() if state == FAULT else mb.WRONG_STATE
        elif kind == mb.HOLD:
            if state in (APPROACH, RUN):          # the reference comes to rest, and is held there
                self.motion.stop(self.ref_tick, self.ref)
                self.state = HOLD
                code = mb.ACCEPTED
            elif state == HOLD:
                code = mb.ACCEPTED
            elif state == STOPPED:
                code = self._enable_again(k)
        elif kind in (mb.START, mb.MOVE, mb.PLAY) and (state == STOPPED or self._held(state)):
            code = mb.ACCEPTED if state == HOLD else self._enable_again(k)
            if code == mb.ACCEPTED:
                code = self._go(k, kind)
                if code != mb.ACCEPTED and state == STOPPED:    # refused: as it was, drives off
                    self.driver.disable()
                    self.state = STOPPED
        box.answer(code)

    def _held(self, state: int) -> bool:
        """In HOLD with the reference at rest (a hold from motion has come to rest)."""
        return state == HOLD and self.motion.at_rest()

    def _go(self, k: int, kind: int) -> int:
        """START, MOVE or PLAY from a hold at rest (self.ref is tick k - 1's, the held pose): approach
        the target from it."""
        if kind == mb.MOVE:
            self.motion.approach(k - self.lag - 1, self.ref, target=self.mailbox.pose)
            self.state = APPROACH
            return mb.ACCEPTED
        trajectory = self.mailbox.trajectory if kind == mb.PLAY else self.motion.configured
        return mb.ACCEPTED if self._approach_trajectory(k, trajectory) else mb.WRONG_STATE

    def _enable_again(self, k: int) -> int:
        """STOPPED -> HOLD: enable the drives again and hold where the arm is."""
        if not self.driver.reenable:
            return mb.DRIVES_FAILED
        try:
            self.driver.enable()
        except RtctlError as exc:
            self._latch(Fault("driver_fault", k, k * self.period, f"enabling the drives again: {exc}"))
            self.driver.disable()
            self.state = FAULT
            return mb.DRIVES_FAILED
        self.clock.resume(k)            # enabling took time the deadlines must not count
        self.watchdogs.resume()
        self.motion.hold(self.meas.q)   # this tick's reading (a driver that can enable again reads when off)
        self.motion.evaluate(k - self.lag - 1, self.ref)
        self.ref_tick = k - self.lag - 1
        self.action = None
        self.state = HOLD
        return mb.ACCEPTED

    def _reset(self) -> int:
        """FAULT -> STOPPED when the fault's cause is gone; the fault stays in the record."""
        reason = self.fault.reason if self.fault else ""
        if reason == "driver_fault" or self.driver.fault is not None:
            return mb.CAUSE_PRESENT       # a drive's fault is latched in its driver: restart the service
        if reason == "nonfinite_state":
            self.controller.reset()       # the memory that went non-finite starts over
        if self.driver.reenable:
            self.watchdogs.resume()
            if self.watchdogs.check_measurement(-1, 0.0, self.meas, self.driver) is not None:
                return mb.CAUSE_PRESENT
        self.watchdogs.resume()
        self.fault = None
        self.state = STOPPED
        return mb.ACCEPTED

    # ------------------------------------------------------------------ telemetry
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
        if self.feedback_at >= 0:
            _record_joints(tel.block, tel.row, self.driver.feedback, self.feedback_at)
        if self.probes_at >= 0:
            self.controller.probe(m.q, m.dq, self.ref, self.probes)
            _record_joints(tel.block, tel.row, self.probes, self.probes_at)
        tel.advance()
