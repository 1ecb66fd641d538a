"""``mit_servo``: CubeMars AK-series (mini-cheetah) motors in pure torque mode over python-can.

One motor per joint on one bus, speaking the MIT protocol (:mod:`rtctl.drivers.can.mit.codec`).
The bus is python-can's own: ``driver.bus`` is passed to ``can.Bus(**bus)``
unchanged.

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

Faults, latched through :meth:`Driver._latch_fault`: a motor's reply missing
(or late) for ``miss_limit`` ticks in a row, a reply naming a driver id
that is none of ours, an error frame with the bus-off flag, a send that
fails.  Malformed frames (wrong DLC, on the reply id) and unexpected ones
(other ids, remote, extended) are counted in ``counters``, never raised.

Units per joint: q = direction (p - zero_offset), dq = direction v, where p
and v are the motor's output-side position (rad) and velocity (rad/s);
model ranges ``p_max``, ``v_max``, ``t_max`` per joint (empty ``t_max``: the
robot's torque limits).
"""
from __future__ import annotations

import time
from collections import Counter
from dataclasses import dataclass

import can
import numpy as np

from rtctl.drivers.can.cia402 import codec as co
from rtctl.drivers.can.mit import codec as mit
from rtctl.drivers.base import Driver, Measurement
from rtctl.drivers.can.bus import open_bus, send
from rtctl.model.errors import ConfigError, DriverError
from rtctl.model.robot import Robot
from rtctl.model.schema import param


@dataclass(frozen=True)
class MitServoOptions:
    """The ``driver`` section of a ``mit_servo`` run."""

    bus: dict = param(doc="keyword arguments passed to can.Bus(**bus) unchanged: interface, channel, "
                          "bitrate, port, ... (python-can checks them when the bus opens)")
    motors: tuple[int, ...] = param(doc="CAN id of each joint's motor (its driver id)", ge=1, le=255, min_len=1)
    master_id: int = param(0, doc="CAN id the motors reply on", ge=0, le=0x7FF)
    p_max: tuple[float, ...] = param((12.5,), doc="position range +-p_max of each joint's motor model (one "
                                               "value: every joint)", unit="rad", gt=0)
    v_max: tuple[float, ...] = param((50.0,), doc="velocity range +-v_max per joint (one value: every joint)",
                                     unit="rad/s", gt=0)
    t_max: tuple[float, ...] = param((), doc="torque range +-t_max per joint (one value: every joint); "
                                             "empty: the robot's torque limits", unit="Nm", gt=0)
    direction: tuple[int, ...] = param((), doc="+1 or -1 per joint: the motor's positive direction against "
                                               "the joint's; empty: all +1", choices=(1, -1))
    zero_offset: tuple[float, ...] = param((), doc="motor position at q = 0 per joint; empty: all 0", unit="rad")
    reply_deadline: float = param(0.002, doc="how long after the commands every reply must be in", unit="s",
                                  gt=0)
    miss_limit: int = param(1, doc="ticks in a row a motor's reply may miss its deadline before it faults",
                            ge=1)
    open_timeout: float = param(2.0, doc="how long open waits for every motor to answer enter motor mode",
                                unit="s", gt=0)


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


class MitServo(Driver):
    """AK motors over the MIT protocol (see module doc).  ``bus`` may be given already open (tests)."""

    Options = MitServoOptions

    def __init__(self, robot: Robot, period: float, options: MitServoOptions, bus: can.BusABC | None = None):
        super().__init__(robot, period, options)
        self.ranges, self.sign, self.offset = joint_setup(robot, options)
        self.motors = list(options.motors)
        self._joint_of = {m: i for i, m in enumerate(self.motors)}
        self.bus = bus
        self._own_bus = bus is None
        self.counters: Counter = Counter()
        self.events: list[str] = []
        self.last_malformed = ""
        n = self.n_joints
        self._p = np.zeros(n)                      # motor-side reply values of this tick
        self._v = np.zeros(n)
        self.torque_actual = np.zeros(n)           # joint side, Nm, from the replies
        self._got = [False] * n
        self._misses = [0] * n
        self._outstanding = False                  # commands sent, replies not yet collected
        self._sent_at = 0.0
        self._fresh = False                        # replies in hand not yet given out (after open)
        self._motor_mode = False
        self._frames = [mit.torque_command(m, 0.0, self.ranges[i]) for i, m in enumerate(self.motors)]
        self._zero = list(self._frames)

    # ================================================================ lifecycle
    def _open(self) -> None:
        if self.bus is None:
            self.bus = open_bus(self.options.bus, "mit_servo")
        try:
            self._enter_motor_mode()
        except BaseException:
            self._close()
            raise

    def _enter_motor_mode(self) -> None:
        self._drain()
        deadline = time.monotonic() + self.options.open_timeout
        self._got = [False] * self.n_joints
        while not all(self._got):
            for i, m in enumerate(self.motors):
                if not self._got[i]:
                    self._send(*mit.special(m, "enter"))
            self._motor_mode = True
            self._collect(time.monotonic() + self.options.reply_deadline)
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
        if self._fault is not None:
            raise DriverError(f"mit_servo: cannot enable: {self._fault}")

    def _disable(self) -> None:
        """Safe stop: zero torque to every motor, then exit motor mode; never raises."""
        for frame in self._zero:
            self._send(*frame, quiet=True)
        for m in self.motors:
            self._send(*mit.special(m, "exit"), quiet=True)
        self._motor_mode = False
        self._outstanding = False
        self._frames = list(self._zero)
        self.applied[:] = 0.0
        self.events.append("safe stop: zero torque, exit motor mode")

    def _close(self) -> None:
        if self.bus is not None and self._motor_mode:
            for m in self.motors:
                self._send(*mit.special(m, "exit"), quiet=True)
            self._motor_mode = False
        if self._own_bus and self.bus is not None:
            self.bus.shutdown()
            self.bus = None

    # ================================================================ cyclic path
    def _read(self, out: Measurement) -> None:
        if self.bus is None:
            raise DriverError("MitServo.read(): driver is closed, open it first")
        if self._fresh:                            # the replies to enter motor mode
            self._fresh = False
            self._fill(out)
            return
        if not self._outstanding:
            self._send_commands(self._frames if self.state == "enabled" else self._zero)
        self._outstanding = False
        self._collect(self._sent_at + self.options.reply_deadline)
        if all(self._got):
            self._fill(out)
        else:
            self._count_misses()

    def _write(self, tau: np.ndarray) -> None:
        for i, m in enumerate(self.motors):
            r = self.ranges[i]
            frame = mit.torque_command(m, self.sign[i] * float(tau[i]), r)
            self._frames[i] = frame
            self.applied[i] = self.sign[i] * mit.unpack_command(*frame, r).t
        self._send_commands(self._frames)

    def _send_commands(self, frames) -> None:
        self._drain()
        self._got = [False] * self.n_joints
        self._sent_at = time.monotonic()
        for frame in frames:
            self._send(*frame)
        self._outstanding = True

    def _collect(self, deadline: float) -> None:
        bus = self.bus
        while not all(self._got):
            remaining = deadline - time.monotonic()
            if remaining <= 0.0:
                break
            msg = bus.recv(remaining)
            if msg is None:
                break
            self._dispatch(msg, late=False)

    def _drain(self) -> None:
        while True:
            msg = self.bus.recv(0.0)
            if msg is None:
                return
            self._dispatch(msg, late=True)

    def _fill(self, out: Measurement) -> None:
        for i in range(self.n_joints):
            out.q[i] = self.sign[i] * (self._p[i] - self.offset[i])
            out.dq[i] = self.sign[i] * self._v[i]
        self._misses = [0] * self.n_joints
        out.stamp[0] = time.monotonic()

    def _count_misses(self) -> None:
        for i, m in enumerate(self.motors):
            if self._got[i]:
                self._misses[i] = 0
                continue
            self._misses[i] += 1
            self.counters["reply_missed"] += 1
            if self._misses[i] >= self.options.miss_limit:
                self._latch_fault(f"reply of motor {m} (joint {i + 1}) missing or late: not in within "
                                  f"{self.options.reply_deadline * 1e3:g} ms of its command for "
                                  f"{self._misses[i]} tick(s)")

    # ================================================================ received frames
    def _dispatch(self, msg: can.Message, late: bool) -> None:
        """One received frame: counted, used, or turned into a latched fault; never raises."""
        if msg.is_error_frame:
            self.counters["error_frames"] += 1
            if msg.arbitration_id & co.CAN_ERR_BUSOFF:
                self._latch_fault(f"CAN bus-off (error frame, class 0x{msg.arbitration_id:03X})")
            return
        can_id = msg.arbitration_id
        if msg.is_extended_id or msg.is_remote_frame:
            self.counters["unexpected"] += 1
            return
        if can_id != self.options.master_id:
            self.counters["own" if can_id in self._joint_of else "unexpected"] += 1
            return
        try:
            motor = mit.reply_motor(can_id, msg.data)
            i = self._joint_of.get(motor)
            if i is None:
                self.counters["unknown_motor"] += 1
                self._latch_fault(f"reply from unknown motor id {motor} on CAN id 0x{can_id:03X} "
                                  f"(ours: {self.motors})")
                return
            reply = mit.unpack_reply(can_id, msg.data, self.ranges[i])
        except mit.FrameError as exc:
            self.counters["malformed"] += 1
            self.last_malformed = str(exc)
            return
        if late or self._got[i]:
            self.counters["reply_late"] += 1
            return
        self._p[i] = reply.p
        self._v[i] = reply.v
        self.torque_actual[i] = self.sign[i] * reply.t
        self._got[i] = True

    # ================================================================ sending
    def _send(self, can_id: int, data: bytes, quiet: bool = False) -> bool:
        return send(self, can_id, data, quiet)
