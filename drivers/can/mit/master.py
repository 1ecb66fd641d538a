"""``mit_servo``: CubeMars AK-series (mini-cheetah) motors in pure torque mode over python-can.

One motor per joint on one bus, speaking the MIT protocol (:mod:`rtctl.drivers.can.mit.codec`).
It is a :class:`rtctl.drivers.can.bus.CyclicCanDriver`: the base owns the bus
(python-can's own: ``driver.bus`` is passed to ``can.Bus(**bus)`` unchanged),
sending, draining and collecting frames, the misses in a row, error frames
(counted; bus-off latches), ``counters`` and ``events``.  This module adds the
protocol: motor mode, one command and one reply per motor and tick, and what a
reply means (frames: ``docs/can.md``).

Lifecycle (see :mod:`rtctl.drivers.base`):

- ``open``: enter motor mode (FF..FC) on every motor, repeated every
  ``reply_deadline`` until each has replied or ``open_timeout`` passed; the
  replies are the first measurement.  Every command after that is pure
  torque: kp = kd = 0, feed-forward torque = the joint's command.
- each tick, ``read``: the replies to the previous tick's commands (the
  protocol answers each command with one reply), awaited until
  ``reply_deadline`` after the commands went out; ``write``: frames that came
  after that deadline are drained (counted ``reply_late``), then one command
  per motor.  A read with no command outstanding (before the first write,
  or while not enabled) sends one first: zero torque, or the last command
  while enabled (a motor holds its last command anyway).
- ``disable`` (the safe stop): a zero-torque command to every motor, then
  exit motor mode (FD); never raises.  ``close`` exits motor mode too.

The reply to the command written at tick k is the state at tick k + 1, so
through an emulator stepping one period per command set
(``rtctl.emulators.mit``) the bus adds no tick of delay; ``applied`` is
the torque as the motor decodes it (12 bits over [-t_max, t_max], truncated
as the firmware does).

Faults, latched (the loop checks ``fault`` every tick): a motor's reply
missing (or late) for ``miss_limit`` ticks in a row, a reply naming a driver
id that is none of ours; and, from the base, an error frame with the bus-off
flag, a send that fails.  Malformed frames (wrong DLC, on the reply id) and
unexpected ones (other ids, remote, extended) are counted in ``counters``,
never raised.  Frames sent are counted per kind: ``sent_command``,
``sent_enter`` and ``sent_exit`` (motor mode; ``sent_zero`` is never sent),
the names the emulator counts what it receives by (``received_<kind>``).

Units per joint: q = direction (p - zero_offset), dq = direction v, where p
and v are the motor's output-side position (rad) and velocity (rad/s);
model ranges ``p_max``, ``v_max``, ``t_max`` per joint (empty ``t_max``: the
robot's torque limits).
"""
from __future__ import annotations

import time
from dataclasses import dataclass

import can
import numpy as np

from rtctl.drivers.base import Measurement
from rtctl.drivers.can.bus import CyclicCanDriver
from rtctl.drivers.can.mit import codec as mit
from rtctl.model.errors import ConfigError, DriverError
from rtctl.model.robot import MAX_ANGLE, MAX_SPEED, MAX_TORQUE, Robot
from rtctl.model.schema import param

# the counter keys of the special frames, which share the motor's CAN id with its commands
SENT_ENTER, SENT_EXIT = "sent_enter", "sent_exit"


@dataclass(frozen=True)
class MitServoOptions:
    """The ``driver`` section of a ``mit_servo`` run."""

    bus: dict = param(doc="keyword arguments passed to can.Bus(**bus) unchanged: interface, channel, "
                          "bitrate, port, ... (python-can checks them when the bus opens)")
    motors: tuple[int, ...] = param(doc="CAN id of each joint's motor (its driver id)", ge=1, le=255, min_len=1)
    master_id: int = param(0, doc="CAN id the motors reply on", ge=0, le=0x7FF)
    p_max: tuple[float, ...] = param((12.5,), doc="position range +-p_max of each joint's motor model (one "
                                               "value: every joint)", unit="rad", gt=0, le=MAX_ANGLE)
    v_max: tuple[float, ...] = param((50.0,), doc="velocity range +-v_max per joint (one value: every joint)",
                                     unit="rad/s", gt=0, le=MAX_SPEED)
    t_max: tuple[float, ...] = param((), doc="torque range +-t_max per joint (one value: every joint); "
                                             "empty: the robot's torque limits", unit="Nm", gt=0, le=MAX_TORQUE)
    direction: tuple[int, ...] = param((), doc="+1 or -1 per joint: the motor's positive direction against "
                                               "the joint's; empty: all +1", choices=(1, -1))
    zero_offset: tuple[float, ...] = param((), doc="motor position at q = 0 per joint; empty: all 0", unit="rad",
                                           ge=-MAX_ANGLE, le=MAX_ANGLE)
    # a deadline within a tick <= 1 s, the longest period; open's wait <= 600 s: a motor silent for
    # 10 minutes is not coming, and Python's waits refuse far longer ones (OverflowError)
    reply_deadline: float = param(0.002, doc="how long after the commands every reply must be in", unit="s",
                                  gt=0, le=1.0)
    miss_limit: int = param(1, doc="ticks in a row a motor's reply may miss its deadline before it faults",
                            ge=1)
    open_timeout: float = param(2.0, doc="how long open waits for every motor to answer enter motor mode",
                                unit="s", gt=0, le=600.0)


def joint_setup(robot: Robot, options: MitServoOptions):
    """Per joint (ranges, sign, offset); raises ConfigError for lists that do not fit the robot."""
    n = robot.n_joints
    if len(options.motors) != n or len(set(options.motors)) != n:
        raise ConfigError(f"driver.motors: give {n} distinct motor ids, one per joint, got {list(options.motors)}")
    if options.master_id in options.motors:
        raise ConfigError(f"driver.master_id: {options.master_id} is also a motor's id")
    p = _per_joint(options.p_max, n, "p_max", None)
    v = _per_joint(options.v_max, n, "v_max", None)
    t = _per_joint(options.t_max, n, "t_max", robot.torque_limits())
    sign = _per_joint(options.direction, n, "direction", np.ones(n))
    offset = _per_joint(options.zero_offset, n, "zero_offset", np.zeros(n))
    for i in range(n):
        if abs(offset[i]) >= p[i]:
            raise ConfigError(f"driver.zero_offset: joint {i + 1}: {offset[i]} rad is outside +-p_max {p[i]} rad")
    ranges = [mit.Ranges(float(p[i]), float(v[i]), float(t[i])) for i in range(n)]
    return ranges, [float(s) for s in sign], [float(o) for o in offset]


def _per_joint(values, n: int, key: str, default) -> np.ndarray:
    if len(values) == 0:
        if default is None:
            raise ConfigError(f"driver.{key}: give 1 or {n} values")
        return np.asarray(default, dtype=float)
    if len(values) == 1:
        return np.full(n, float(values[0]))
    if len(values) != n:
        raise ConfigError(f"driver.{key}: {len(values)} values for {n} joints (give 1, {n} or none)")
    return np.array(values, dtype=float)


class MitServo(CyclicCanDriver):
    """AK motors over the MIT protocol (see module doc).  ``bus`` may be given already open (tests)."""

    Options = MitServoOptions
    FEEDBACK = ("tau{}_drive",)          # the torque each reply reports, Nm at the joint
    backend = "mit_servo"

    def __init__(self, robot: Robot, period: float, options: MitServoOptions, bus: can.BusABC | None = None):
        super().__init__(robot, period, options, bus)   # no error limit: error frames are only counted
        self.ranges, self.sign, self.offset = joint_setup(robot, options)
        self.motors = list(options.motors)
        self._joint_of = {m: i for i, m in enumerate(self.motors)}
        n = self.n_joints
        self._p = np.zeros(n)                      # motor-side reply values of this tick
        self._v = np.zeros(n)
        self.torque_actual = np.zeros(n)           # joint side, Nm, from the replies
        self._got = [False] * n
        self._outstanding = False                  # commands sent, replies not yet collected
        self._sent_at = 0.0
        self._fresh = False                        # replies in hand not yet given out (after open)
        self._motor_mode = False
        self._frames = [mit.torque_command(m, 0.0, self.ranges[i]) for i, m in enumerate(self.motors)]
        self._zero = list(self._frames)

    # ================================================================ lifecycle
    def _setup(self) -> None:
        self._enter_motor_mode()

    def _enter_motor_mode(self) -> None:
        self.drain()
        deadline = time.monotonic() + self.options.open_timeout
        self._expect_replies()
        while not all(self._got):
            for i, m in enumerate(self.motors):
                if not self._got[i]:
                    self.send(*mit.special(m, "enter"), key=SENT_ENTER)
            self._motor_mode = True
            self.collect(time.monotonic() + self.options.reply_deadline)
            if not all(self._got) and time.monotonic() > deadline:
                missing = [m for m, g in zip(self.motors, self._got) if not g]
                raise DriverError(f"mit_servo: motor(s) {missing} do not answer enter motor mode within "
                                  f"{self.options.open_timeout:g} s")
        self._fresh = True
        self._outstanding = False
        self._frames = list(self._zero)
        self.events.append("motor mode entered")

    def _enable(self) -> None:
        if not self._motor_mode:
            self._enter_motor_mode()
        if self.fault is not None:
            raise DriverError(f"mit_servo: cannot enable: {self.fault}")

    def _disable(self) -> None:
        """Safe stop: zero torque to every motor, then exit motor mode; never raises."""
        for frame in self._zero:
            self.send(*frame, quiet=True)
        for m in self.motors:
            self.send(*mit.special(m, "exit"), quiet=True, key=SENT_EXIT)
        self._motor_mode = False
        self._outstanding = False
        self._frames = list(self._zero)
        self.applied[:] = 0.0
        self.events.append("safe stop: zero torque, exit motor mode")

    def _teardown(self) -> None:
        """Exit motor mode if still in it; quiet."""
        if self._motor_mode:
            for m in self.motors:
                self.send(*mit.special(m, "exit"), quiet=True, key=SENT_EXIT)
            self._motor_mode = False

    def _sent_kinds(self) -> dict[int, str]:
        """Every frame on a motor's id is a command but the special ones, which :meth:`send` is told."""
        return {m: "command" for m in self.motors}

    # ================================================================ cyclic path
    def _cycle(self, out: Measurement) -> None:
        if self._fresh:                            # the replies to enter motor mode
            self._fresh = False
            self._fill(out)
            return
        if not self._outstanding:
            self._send_commands(self._frames if self.state == "enabled" else self._zero)
        self._outstanding = False
        if self.collect(self._sent_at + self.options.reply_deadline):
            self._fill(out)
        else:
            self.count_misses("reply_missed", self.options.miss_limit)

    def _write(self, tau: np.ndarray) -> None:
        for i, m in enumerate(self.motors):
            r = self.ranges[i]
            frame = mit.torque_command(m, self.sign[i] * float(tau[i]), r)
            self._frames[i] = frame
            self.applied[i] = self.sign[i] * mit.unpack_command(*frame, r).t
        self._send_commands(self._frames)

    def _send_commands(self, frames) -> None:
        self.drain()
        self._expect_replies()
        self._sent_at = time.monotonic()
        for frame in frames:
            self.send(*frame)
        self._outstanding = True

    def _expect_replies(self) -> None:
        got = self._got
        for i in range(self.n_joints):             # in place: nothing allocated per tick
            got[i] = False

    def _fill(self, out: Measurement) -> None:
        for i in range(self.n_joints):
            out.q[i] = self.sign[i] * (self._p[i] - self.offset[i])
            out.dq[i] = self.sign[i] * self._v[i]
        self.clean_cycle()
        out.stamp[:] = time.monotonic()

    # ================================================================ what completes a cycle
    def _complete(self) -> bool:
        return all(self._got)

    def _joint_in(self, i: int) -> bool:
        return self._got[i]

    def _miss_fault(self, i: int, misses: int) -> str:
        return (f"reply of motor {self.motors[i]} (joint {i + 1}) missing or late: not in within "
                f"{self.options.reply_deadline * 1e3:g} ms of its command for {misses} tick(s)")

    # ================================================================ received frames
    def _on_frame(self, can_id: int, data: bytearray, late: bool) -> None:
        if can_id != self.options.master_id:       # our commands echoed (udp_multicast), or another's
            self.counters["own" if can_id in self._joint_of else "unexpected"] += 1
            return
        motor = mit.reply_motor(can_id, data)
        i = self._joint_of.get(motor)
        if i is None:
            self.counters["unknown_motor"] += 1
            self._latch_fault(f"reply from unknown motor id {motor} on CAN id 0x{can_id:03X} "
                              f"(ours: {self.motors})")
            return
        reply = mit.unpack_reply(can_id, data, self.ranges[i])
        if late or self._got[i]:
            self.counters["reply_late"] += 1
            return
        self._p[i] = reply.p
        self._v[i] = reply.v
        self.torque_actual[i] = self.sign[i] * reply.t
        self.feedback[i, 0] = self.torque_actual[i]
        self._got[i] = True
