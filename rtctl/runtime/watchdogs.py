"""Watchdogs: per-tick health checks that turn trouble into :class:`Fault` data.

Each check is cheap and allocation-free on a healthy tick.  A check that
trips returns a Fault (built only then); the loop latches the first one and
performs the safe stop.  Nothing here clears a fault.

Two checks a tick, on either side of the controller:

- :meth:`Watchdogs.check_measurement`, on what the driver read, before the
  controller sees it, per joint: a driver fault; a reading whose timestamp
  has not advanced for ``stale_ticks`` ticks (stale); a position step larger
  than ``plausibility.jump_margin`` times what dq_max allows in the loop's
  time since the last reading (its periods: a drive's own stamps may come from
  a clock the arm does not move by, e.g. an emulator stepping per SYNC), plus
  two encoder counts (implausible: one TPDO
  reading 6229 rad); a speed beyond dq_max; an angle outside [q_min, q_max].
- :meth:`Watchdogs.check_command`, on the controller's answer, before it is
  written: a non-finite torque, a tracking error beyond its bound, torque
  saturation (a warning or a fault, by config), a controller whose internal
  state went non-finite.

Torque saturation, two rules, per joint, on the command (at or beyond the
torque limit the loop's clamp applies):

- in a row: at the limit for ``saturation_time`` without a tick off it; trips
  once per such stretch;
- the window: at the limit in more than ``saturation_fraction`` of the last
  ``saturation_window`` of commands (a ring of one byte per joint and command,
  a running count: O(1) a tick), chattering included.  A torque on and off
  the limit every other tick (one tick of actuation delay: 46 % / 68 % of
  ticks at the limit for ten minutes) never trips the first rule, and trips
  this one.  Once tripped it is quiet until the joint's count falls to half
  the trip level, so a joint that stays there is one warning, not one a tick.
  The window counts commands, not periods: after skipped periods it spans a
  little more time.

The tracking error: ``|q_ref - q|`` beyond ``max_tracking_error`` faults, for a
joint once it has been within its bound (from its first tick, on the paper's
experiment and after any approach, which start on the measured pose): a step
experiment (``motion.start: step``) begins farther off than any bound that
catches a lost joint, and is watched from when it has arrived.

:data:`CUT_AT_ONCE` names the faults that make control meaningless (the loop
cuts the torque at once whatever safe_stop.on_fault says); the others may be
stopped under feedback (SS1).

Deadlines, on the realtime clock only (simulated time is never late).  What a
late tick costs the arm: the drives hold the last command until the next one
arrives, or until their own command time-out runs out (CiA 402: a real
drive's heartbeat consumer 0x1016 / abort connection option 0x6007, the
emulator's ``command_timeout``; MIT motors: their CAN time-out).  So one
wake-up 10 ms late is a command held for 10 ms, not a lost arm, and is no
fault; two things are:

- a gap: no command written for longer than ``watchdogs.max_command_gap``
  seconds.  The default, 0.05 s, is the emulated drives' command time-out,
  and short enough that a gap plus one of our 20 ms heartbeat periods stays
  under the 100 ms heartbeat consumer time we give CiA 402 drives
  (``driver.drive_heartbeat_timeout_ms``): beyond it the drives have let go
  of the arm, or are about to.  Counted on the loop's schedule, (skipped
  periods + 1) periods between two ticks' commands, so to within one
  period; at least one period, so that a loop slower than the gap faults on
  any skipped period.
- sustained overload: a leaky counter, +1 for each tick that ended after its
  deadline or came after skipped periods (however many), -1 for each on-time
  tick, that faults at ``watchdogs.overrun_threshold``: more late ticks than
  on-time ones, for long enough.

Both are an ``overrun`` fault.  ``watchdogs.max_consecutive_overruns`` is
deprecated (0, off, by default): a run file that still sets it keeps the rule
it had, that many periods in a row late or skipped fault (a late tick and
each skipped period count one), in place of ``max_command_gap``.
``overruns`` (the status socket's and the summary's count) counts late ticks
plus skipped periods, as it always did.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numba import njit

from rtctl.model.errors import ConfigError
from rtctl.runtime.config import WatchdogConfig

# Telemetry's fault column is 1 + the index here: new reasons go at the end.
REASONS = ("overrun", "saturation", "nonfinite_torque", "nonfinite_state", "joint_limit", "speed_limit",
           "tracking_error", "stale_measurement", "driver_fault", "stop_requested", "telemetry_failed",
           "implausible_measurement")
# Control means nothing after these (no measurement to trust, no torque to trust, no loop in time):
# torque off at once.  A joint past its limit, a tracking error, saturation or a lost recording leave
# a controller that can still bring the arm to rest (on a vertical arm, better than letting it fall).
CUT_AT_ONCE = frozenset(("overrun", "nonfinite_torque", "nonfinite_state", "speed_limit", "stale_measurement",
                         "driver_fault", "implausible_measurement"))


@dataclass(frozen=True)
class Fault:
    """Why, when and where the run stopped (or was warned)."""
    reason: str          # one of REASONS
    tick: int
    t: float             # s, time of the tick
    detail: str
    joint: int | None = None   # counted from 1

    def as_dict(self) -> dict:
        return {"reason": self.reason, "tick": self.tick, "t": self.t, "joint": self.joint, "detail": self.detail}

    def __str__(self) -> str:
        where = f" on joint {self.joint}" if self.joint else ""
        return f"{self.reason}{where} at tick {self.tick} (t = {self.t:.4f} s): {self.detail}"


NONFINITE, SATURATED, BELOW, ABOVE, SPEED, TRACKING, STALE, JUMP, SATURATED_WINDOW = 1, 2, 3, 4, 5, 6, 7, 8, 9
MAX_WARNINGS_KEPT = 100
# Per joint state of _check_command (an int64 row each): ticks in a row at the limit, commands at the
# limit in the window, the window rule tripped (quiet until re-armed), the tracking bound armed.
IN_ROW, IN_WINDOW, WINDOW_TRIPPED, TRACKING_ARMED = 0, 1, 2, 3
JOINT_STATE = 4
# The rules' numbers and the ring's cursor (one int64 array): ticks in a row that trip, the window's
# count that trips (more than this), the count that re-arms it, the ring's next row.
RULE_IN_ROW, RULE_WINDOW, RULE_REARM, RULE_CURSOR = 0, 1, 2, 3


@njit(cache=True)
def _check_measurement(q, dq, stamp, q_prev, stamp_prev, stale, limits, margin, quantum, first, stale_ticks,
                       elapsed):
    """0 if every joint's reading is plausible, else kind * 1000 + joint (from 1), kinds above.

    Per joint: ``stale`` counts the ticks in a row its stamp has not advanced; ``q_prev`` and
    ``stamp_prev`` are its last reading (``first``: there is none); ``elapsed`` (s) is the loop's
    time since then.  A fresh reading after stale ones may have moved over all of their ticks too.
    """
    code = 0
    for i in range(q.shape[0]):
        span = elapsed
        if not first and stamp[i] == stamp_prev[i]:
            stale[i] += 1
        else:
            span = elapsed * (1 + stale[i])
            stale[i] = 0
        if code == 0:
            if not (np.isfinite(q[i]) and np.isfinite(dq[i])):
                code = JUMP * 1000 + i + 1
            elif stale[i] >= stale_ticks:
                code = STALE * 1000 + i + 1
            elif not first and abs(q[i] - q_prev[i]) > margin * limits[i, 2] * span + quantum[i]:
                code = JUMP * 1000 + i + 1
            elif abs(dq[i]) > limits[i, 2]:
                code = SPEED * 1000 + i + 1
            elif q[i] < limits[i, 0]:
                code = BELOW * 1000 + i + 1
            elif q[i] > limits[i, 1]:
                code = ABOVE * 1000 + i + 1
    return code


@njit(cache=True)
def _check_command(q, ref, tau_cmd, e_max, limit, state, ring, rules):
    """0 if healthy, else kind * 1000 + joint (from 1), worst first (module doc).

    Per joint, ``e_max`` the tracking error bound and ``limit`` the torque limit, ``state`` (N,
    JOINT_STATE); ``ring`` (window, N) 1 where that command was at or beyond the limit; ``rules``
    (RULE_*) the trip levels and the ring's cursor.  All updated in place.  The in-a-row rule trips
    once, on the tick it reaches its count; the window rule on the first tick past its level when
    no other joint's code was taken that tick (else on a later one).
    """
    code = 0
    at = rules[RULE_CURSOR]
    for i in range(q.shape[0]):
        tau = tau_cmd[i]
        if not np.isfinite(tau):
            return NONFINITE * 1000 + i + 1
        if abs(ref[i, 0] - q[i]) > e_max[i]:
            if state[i, TRACKING_ARMED]:
                return TRACKING * 1000 + i + 1
        else:
            state[i, TRACKING_ARMED] = 1
        saturated = 1 if abs(tau) >= limit[i] else 0
        if saturated:
            state[i, IN_ROW] += 1
            if state[i, IN_ROW] == rules[RULE_IN_ROW] and code == 0:
                code = SATURATED * 1000 + i + 1
        else:
            state[i, IN_ROW] = 0
        count = state[i, IN_WINDOW] + saturated - ring[at, i]
        state[i, IN_WINDOW] = count
        ring[at, i] = saturated
        if state[i, WINDOW_TRIPPED]:
            if count <= rules[RULE_REARM]:
                state[i, WINDOW_TRIPPED] = 0
        elif count > rules[RULE_WINDOW] and code == 0:
            state[i, WINDOW_TRIPPED] = 1
            code = SATURATED_WINDOW * 1000 + i + 1
    rules[RULE_CURSOR] = at + 1 if at + 1 < ring.shape[0] else 0
    return code


class Watchdogs:
    """``joint_limits`` is :meth:`rtctl.model.robot.Robot.joint_limits` (None: no limits);
    ``encoder_counts`` per joint (counts/rev) sets the position step always allowed (two counts);
    ``jump_margin``: plausibility.jump_margin."""

    def __init__(self, cfg: WatchdogConfig, torque_limit: np.ndarray, period: float,
                 joint_limits: np.ndarray | None = None, encoder_counts: np.ndarray | None = None,
                 jump_margin: float = 2.0):
        self.cfg = cfg
        self.period = period
        self.limit = np.asarray(torque_limit, dtype=float)
        n = self.limit.shape[0]
        self.joint_limits = np.tile([-np.inf, np.inf, np.inf], (n, 1)) if joint_limits is None else joint_limits
        if cfg.max_tracking_error and len(cfg.max_tracking_error) != n:
            raise ConfigError(f"watchdogs.max_tracking_error: {len(cfg.max_tracking_error)} values given, "
                              f"the robot has {n} joints")
        self.e_max = np.array(cfg.max_tracking_error) if cfg.max_tracking_error else np.full(n, np.inf)
        counts = np.full(n, 2.0 ** 32) if encoder_counts is None else np.asarray(encoder_counts, dtype=float)
        self.quantum = 2.0 * 2.0 * np.pi / counts
        self.jump_margin = jump_margin
        self.q_prev = np.zeros(n)
        self.stamp_prev = np.zeros(n)
        self.stale = np.zeros(n, dtype=np.int64)
        self.first = True
        self.state = np.zeros((n, JOINT_STATE), dtype=np.int64)
        self.window_ticks = max(1, int(round(cfg.saturation_window / period)))
        self.ring = np.zeros((self.window_ticks, n), dtype=np.uint8)
        self.rules = np.zeros(4, dtype=np.int64)
        self.rules[RULE_IN_ROW] = max(1, int(round(cfg.saturation_time / period)))
        self.rules[RULE_WINDOW] = math.floor(cfg.saturation_fraction * self.window_ticks + 1e-9)
        self.rules[RULE_REARM] = self.rules[RULE_WINDOW] // 2
        self.gap_periods = command_gap_periods(cfg.max_command_gap, period)
        self.overrun_level = 0
        self.overruns_in_row = 0      # only for the deprecated max_consecutive_overruns
        self.overruns = 0
        self.warnings: list[Fault] = []   # the first MAX_WARNINGS_KEPT; warning_count counts all
        self.warning_count = 0

    def warmup(self) -> None:
        """Compile both checks on scratch data; changes nothing."""
        n = self.limit.shape[0]
        zeros, counts = np.zeros(n), np.zeros(n, dtype=np.int64)
        _check_measurement(zeros, zeros, zeros, zeros.copy(), zeros.copy(), counts, self.joint_limits,
                           self.jump_margin, self.quantum, True, self.cfg.stale_ticks, self.period)
        _check_command(zeros, np.zeros((n, 4)), zeros, self.e_max, self.limit, self.state.copy(), self.ring.copy(),
                       self.rules.copy())

    def resume(self) -> None:
        """The drives are enabled (again): what was counted while they were off does not carry over."""
        self.first = True
        self.stale[:] = 0
        self.state[:] = 0
        self.ring[:] = 0
        self.rules[RULE_CURSOR] = 0
        self.overrun_level = 0
        self.overruns_in_row = 0

    def check_measurement(self, k: int, t: float, meas, driver, periods: int = 1) -> Fault | None:
        """Checks on what was read, before the controller sees it (module doc); ``periods`` of the
        loop passed since the last reading (1, or more after skipped periods)."""
        if driver.fault is not None:
            return Fault("driver_fault", k, t, driver.fault)
        elapsed = periods * self.period
        code = _check_measurement(meas.q, meas.dq, meas.stamp, self.q_prev, self.stamp_prev, self.stale,
                                  self.joint_limits, self.jump_margin, self.quantum, self.first,
                                  self.cfg.stale_ticks, elapsed)
        fault = self._explain(code, k, t, meas, elapsed=elapsed) if code else None
        self.q_prev[:] = meas.q
        self.stamp_prev[:] = meas.stamp
        self.first = False
        return fault

    def check_command(self, k: int, t: float, meas, ref: np.ndarray, tau_cmd: np.ndarray,
                      controller) -> Fault | None:
        """Checks on the controller's answer, before it is written (module doc)."""
        # self.limit as the driver has it: a CiA 402 drive lowers it in place when the bus opens
        code = _check_command(meas.q, ref, tau_cmd, self.e_max, self.limit, self.state, self.ring, self.rules)
        if code:
            fault = self._explain(code, k, t, meas, ref, tau_cmd)
            if fault.reason != "saturation" or self.cfg.saturation_action == "fault":
                return fault
            self.warning_count += 1
            if len(self.warnings) < MAX_WARNINGS_KEPT:     # a long run must not grow a list forever
                self.warnings.append(fault)
        if not controller.is_finite():
            return Fault("nonfinite_state", k, t, "controller weights or covariances are not finite")
        return None

    def _explain(self, code: int, k: int, t: float, meas, ref=None, tau_cmd=None, elapsed=0.0) -> Fault:
        """The Fault for a code of the kernels (built only when something tripped)."""
        kind, j = divmod(code, 1000)
        i = j - 1
        lim = self.joint_limits[i]
        if kind == NONFINITE:
            return Fault("nonfinite_torque", k, t, f"commanded torque is {tau_cmd[i]}", j)
        if kind == SATURATED:
            return Fault("saturation", k, t, f"commanded at its {self.limit[i]:g} Nm limit for "
                         f"{self.cfg.saturation_time:g} s", j)
        if kind == SATURATED_WINDOW:
            count = self.state[i, IN_WINDOW]
            return Fault("saturation", k, t, f"commanded at its {self.limit[i]:g} Nm limit in {count} of the last "
                         f"{self.window_ticks} commands ({count / self.window_ticks:.1%} of "
                         f"{self.cfg.saturation_window:g} s), more than watchdogs.saturation_fraction "
                         f"{self.cfg.saturation_fraction:g}", j)
        if kind == BELOW:
            return Fault("joint_limit", k, t, f"angle {meas.q[i]:.4f} rad below q_min {lim[0]:g}", j)
        if kind == ABOVE:
            return Fault("joint_limit", k, t, f"angle {meas.q[i]:.4f} rad above q_max {lim[1]:g}", j)
        if kind == SPEED:
            return Fault("speed_limit", k, t, f"speed {meas.dq[i]:.4f} rad/s beyond dq_max {lim[2]:g}", j)
        if kind == STALE:
            return Fault("stale_measurement", k, t, f"reading's timestamp stuck at {meas.stamp[i]:.6f} s "
                         f"for {self.stale[i]} ticks", j)
        if kind == JUMP:
            return Fault("implausible_measurement", k, t, f"angle {meas.q[i]:.6g} rad, speed {meas.dq[i]:.6g} "
                         f"rad/s after {self.q_prev[i]:.6g} rad: a step dq_max {lim[2]:g} rad/s cannot make "
                         f"in {elapsed:.4g} s", j)
        return Fault("tracking_error", k, t, f"tracking error {ref[i, 0] - meas.q[i]:.4g} rad beyond "
                     f"{self.e_max[i]:g}", j)

    def check_deadline(self, k: int, t: float, late: bool, missed: int) -> Fault | None:
        """Checks after tick k wrote its command: ``late``, it ended after its deadline; ``missed``,
        whole periods skipped before it.  An ``overrun`` Fault (module doc), or None."""
        self.overruns += int(late) + missed
        if self.cfg.max_consecutive_overruns:
            fault = self._periods_in_row(k, t, late, missed)
        else:
            fault = self._command_gap(k, t, missed)
        return fault or self._leaky_count(k, t, late or missed > 0)

    def _command_gap(self, k: int, t: float, missed: int) -> Fault | None:
        if missed < self.gap_periods:            # missed + 1 periods since the last command: within the gap
            return None
        return Fault("overrun", k, t, f"no command for {(missed + 1) * self.period * 1e3:.1f} ms "
                     f"({missed} periods skipped), longer than watchdogs.max_command_gap "
                     f"{self.cfg.max_command_gap:g} s")

    def _leaky_count(self, k: int, t: float, troubled: bool) -> Fault | None:
        if not troubled:
            self.overrun_level = max(0, self.overrun_level - 1)
            return None
        self.overrun_level += 1
        if self.overrun_level >= self.cfg.overrun_threshold:
            return Fault("overrun", k, t, f"leaky overrun counter reached {self.overrun_level}: late ticks "
                         f"outnumber on-time ones (watchdogs.overrun_threshold)")
        return None

    def _periods_in_row(self, k: int, t: float, late: bool, missed: int) -> Fault | None:
        """The deprecated rule of ``max_consecutive_overruns``, as it was."""
        count = int(late) + missed
        if count == 0:
            self.overruns_in_row = 0
            return None
        self.overruns_in_row += count
        if self.overruns_in_row >= self.cfg.max_consecutive_overruns:
            return Fault("overrun", k, t, f"{self.overruns_in_row} deadlines missed in a row "
                         f"(watchdogs.max_consecutive_overruns, deprecated)")
        return None


def command_gap_periods(max_command_gap: float, period: float) -> float:
    """How many periods (>= 1, or inf) may pass between two commands: ``max_command_gap`` (s, > 0,
    inf for no limit) over ``period`` (s, > 0), rounded down."""
    if math.isinf(max_command_gap):
        return math.inf
    return max(1, math.floor(max_command_gap / period + 1e-9))   # 0.3 / 0.1 is 2.999..: meant as 3
