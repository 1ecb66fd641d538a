"""CubeMars AK-style motors speaking the MIT protocol on a python-can bus, moving a simulated arm.

:class:`MitEmulator` puts one motor per joint on a bus (any python-can
interface) and runs the arm on the pymunk physics
(:class:`rtctl.drivers.sim.pymunk_arm.PymunkArm`), the same physics as the direct
``pymunk`` backend.  Each motor (:class:`AkMotor`) answers the special
frames (enter / exit motor mode, set zero) and every command with a reply
(:mod:`rtctl.drivers.can.mit.codec`), and applies the MIT law
``t = kp (p_des - p) + kd (v_des - v) + t_ff`` clamped to its ``t_max``
while in motor mode, zero torque otherwise.

Timing: a command set is one command to every motor in motor mode.  When
the last of a set arrives, the plant advances one period with the set's
torques held, then every motor of the set samples its joint and replies.
So the reply to the command written at tick k is the state at tick k + 1,
as the direct backend's read at tick k + 1: the bus adds no delay.  A
motor commanded twice before the set is complete completes it early (the
others hold their torques).  A motor without a command for
``command_timeout`` (wall clock) holds zero torque and is not waited for.

Measurements as the direct backend makes them: the encoder is the robot's
(``encoder_counts``, rounded down), the velocity its backward difference
over one period; both then go through the reply's 16 and 12 bits.

Fault injection (``emulator.faults``, at a time of the plant, or
:meth:`MitEmulator.inject`): ``stop_replying`` (the motor still acts on
commands, so the safe stop can be checked), ``garbage_reply`` (a frame of
the wrong length with the reply's CAN id instead of each reply), both for
``duration`` seconds of plant time (0: for ever).  From another process also
through ``rtctl emulate --control`` (rtctl.tools.emulator_control), which
reads each motor's record (:class:`rtctl.emulators.bus.DriveRecord`: frames
received and sent per kind, motor mode entered and left, commands asking for
torque while not in motor mode).

When every motor has left motor mode after the arm moved (the master's safe
stop), the arm goes back to its initial state and the schedule re-arms.
Frames the emulator cannot parse are counted in ``counters``, never raised.
"""
from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

import can
import numpy as np

from rtctl.drivers.can.mit import codec as mit
from rtctl.drivers.can.mit.master import joint_setup
from rtctl.drivers.sim.driver import MAX_SUBSTEPS
from rtctl.emulators.bus import BusEmulator, DriveRecord, check_fault_joints
from rtctl.model.errors import ConfigError
from rtctl.model.robot import MAX_ANGLE, Robot
from rtctl.model.schema import param

TWO_PI = 2.0 * math.pi
FAULT_KINDS = ("stop_replying", "garbage_reply")
MOTOR_MODE, IDLE = "motor mode", "idle"      # a motor's power states in its record
# the counter key of a frame to a motor: its special kind by payload, else a command (the master's names)
_RECEIVED_SPECIAL = {data: f"received_{kind}" for data, kind in mit.SPECIAL.items()}


@dataclass(frozen=True)
class MitInjectedFault:
    """One fault the emulator injects on its own, at a time of the plant."""

    kind: str = param(doc="what goes wrong", choices=FAULT_KINDS)
    joint: int = param(1, doc="the joint whose motor misbehaves, from 1", ge=1, le=255)   # the motors' CAN ids
    # times <= 1e7 s, loop.duration's bound
    at: float = param(0.0, doc="when, in plant time since the first step", unit="s", ge=0, le=1e7)
    duration: float = param(0.0, doc="how long, in plant time (0: for ever)", unit="s", ge=0, le=1e7)


@dataclass(frozen=True)
class MitEmulatorOptions:
    """The ``emulator`` section of a ``mit_servo`` run file: the motors' side, used only by ``rtctl emulate``."""

    command_timeout: float = param(0.05, doc="a motor without a command for this long (wall clock) holds "
                                             "zero torque", unit="s", gt=0,
                                   le=60.0)   # a minute without commands is a dead master, not a slow one
    substeps: int = param(10, doc="pymunk steps per period", ge=1, le=MAX_SUBSTEPS)
    initial_q: tuple[float, ...] = param((), doc="initial joint angles; empty: all zero", unit="rad",
                                         ge=-MAX_ANGLE, le=MAX_ANGLE)
    faults: tuple[MitInjectedFault, ...] = param((), doc="faults injected on schedule")


class AkMotor:
    """One AK motor in MIT mode: decodes its frames, keeps its command, makes its reply."""

    def __init__(self, motor_id: int, ranges: mit.Ranges, sign: float, offset: float, cpr: float):
        self.id, self.ranges, self.sign, self.offset, self.cpr = motor_id, ranges, sign, offset, cpr
        self.record = DriveRecord(IDLE, MOTOR_MODE)   # ``motor_mode`` is its state
        # 0 Nm is no torque code (the firmware truncates): a command asks for torque above one code
        self.zero_torque = mit.quantum(2.0 * ranges.t_max, mit.T_BITS)
        self.command: mit.Command | None = None       # the last command, as decoded
        self.pending = False                          # commanded in the current set
        self.last_command_at = -math.inf              # wall clock
        self.zero = 0.0                               # set by the zero frame, rad (motor side)
        self.received: deque = deque(maxlen=256)      # ("enter"|"exit"|"zero",) or ("command", Command)
        self.p = 0.0                                  # motor-side position and velocity, last sampled
        self.v = 0.0
        self.torque = 0.0                             # motor-side torque acting now, Nm
        self.prev_q: float | None = None

    @property
    def motor_mode(self) -> bool:
        """In motor mode (entered by its frame, left by exit motor mode); every change is noted in ``record``."""
        return self.record.state == MOTOR_MODE

    @motor_mode.setter
    def motor_mode(self, on: bool) -> None:
        self.record.state = MOTOR_MODE if on else IDLE

    def asks_for_torque(self, c: mit.Command) -> bool:
        """The command would put torque on the joint in motor mode (a gain, or a torque beyond one code)."""
        return c.kp > 0.0 or c.kd > 0.0 or abs(c.t) > self.zero_torque

    def sample(self, q: float, period: float) -> None:
        """The encoder (robot's counts, rounded down) and its backward difference, motor side."""
        q_enc = math.floor(q * self.cpr / TWO_PI) * TWO_PI / self.cpr
        dq = 0.0 if self.prev_q is None else (q_enc - self.prev_q) / period
        self.prev_q = q_enc
        self.p = self.sign * q_enc + self.offset - self.zero
        self.v = self.sign * dq

    def update_torque(self, now: float, timeout: float) -> None:
        c = self.command
        if not self.motor_mode or c is None or now - self.last_command_at > timeout:
            self.torque = 0.0
            return
        t = c.kp * (c.p - self.p) + c.kd * (c.v - self.v) + c.t
        self.torque = min(max(t, -self.ranges.t_max), self.ranges.t_max)

    def joint_torque(self) -> float:
        return self.sign * self.torque

    def reply(self, master_id: int) -> tuple[int, bytes]:
        return mit.pack_reply(master_id, self.id, self.p, self.v, self.torque, self.ranges)


class MitEmulator(BusEmulator):
    """The motors of ``drive_options.motors`` on ``bus``, moving ``robot`` (see module doc).

    ``drive_options`` is the run's ``mit_servo`` driver section
    (:class:`rtctl.drivers.can.mit.master.MitServoOptions`: motor ids, ranges, bus), ``options``
    the run's ``emulator`` section; ``bus`` is an open python-can bus, or None to open one from
    ``drive_options.bus``.
    """

    thread_name = "mit-emulator"
    Options = MitEmulatorOptions
    protocol, fault_kinds, Fault = "mit", FAULT_KINDS, MitInjectedFault

    def __init__(self, robot: Robot, period: float, drive_options,
                 options: MitEmulatorOptions = MitEmulatorOptions(), bus: can.BusABC | None = None):
        n = robot.n_joints
        self.robot, self.period, self.drive_options, self.options = robot, period, drive_options, options
        ranges, sign, offset = joint_setup(robot, drive_options)
        cpr = robot.encoder_counts().astype(float)
        self.motors = [AkMotor(m, ranges[i], sign[i], offset[i], cpr[i])
                       for i, m in enumerate(drive_options.motors)]
        self.by_id = {m.id: m for m in self.motors}
        self.master_id = drive_options.master_id
        self.q = np.zeros(n)
        self.dq = np.zeros(n)
        self.tau = np.zeros(n)                        # joint torques acting now, Nm
        super().__init__(robot, period, options.substeps, options.initial_q, drive_options.bus, bus)
        self.runs = 0
        self._schedule = sorted(options.faults, key=lambda f: f.at)
        check_fault_joints(options.faults, n)
        self._faults: dict[int, tuple[str, float]] = {}   # motor id -> (kind, until plant time)
        self._sampled = False
        self.trace: list | None = None                # set to [] to record the exact q after every step

    # -- running ---------------------------------------------------------------------
    def describe(self) -> str:
        bus = self.drive_options.bus
        return (f"{len(self.motors)} MIT-protocol motors (ids {', '.join(str(m.id) for m in self.motors)}) "
                f"on {bus.get('interface')} {bus.get('channel') or ''}")

    def drive_records(self) -> list:
        return [(m.id, m.record) for m in self.motors]

    # -- frames ------------------------------------------------------------------------
    def received_kind(self, msg: can.Message) -> str | None:
        """A frame to one of our motors is the master's: enter, exit or zero by its payload, else a
        command (rtctl.drivers.can.mit.master counts what it sends by these names)."""
        if msg.arbitration_id not in self.by_id:
            return None
        return _RECEIVED_SPECIAL.get(bytes(msg.data), "received_command")

    def on_frame(self, msg: can.Message, now: float) -> None:
        """One received base data frame; never raises for a frame's content."""
        motor = self.by_id.get(msg.arbitration_id)
        if motor is None:
            self.counters["own" if msg.arbitration_id == self.master_id else "unknown"] += 1
            return
        try:
            kind = mit.special_kind(msg.arbitration_id, msg.data)
            if kind is not None:
                motor.record.received[kind] += 1
                self._on_special(motor, kind, now)
            else:
                command = mit.unpack_command(msg.arbitration_id, msg.data, motor.ranges)
                motor.record.received["command"] += 1
                self._on_command(motor, command, now)
        except mit.FrameError:
            motor.record.received["malformed"] += 1
            self.counters["malformed"] += 1

    def _on_special(self, motor: AkMotor, kind: str, now: float) -> None:
        motor.received.append((kind,))
        self.counters[kind] += 1
        self._sample_once()
        if kind == "enter":
            motor.motor_mode = True
            motor.command = None
            motor.last_command_at = now
        elif kind == "exit":
            motor.motor_mode = False
            motor.pending = False
            motor.command = None
            self._complete_set(now)                  # the others need not wait for it
        else:
            motor.zero += motor.p
            motor.p = 0.0
        motor.update_torque(now, self.options.command_timeout)
        self._set_tau()
        self._reply(motor)
        if kind == "exit" and self.steps and not any(m.motor_mode for m in self.motors):
            self._reset_arm()

    def _on_command(self, motor: AkMotor, command: mit.Command, now: float) -> None:
        motor.received.append(("command", command))
        self.counters["command"] += 1
        if not motor.motor_mode:
            self.counters["not_in_motor_mode"] += 1   # a real AK motor ignores it
            if motor.asks_for_torque(command):
                motor.record.torque_while_disabled += 1
            return
        if motor.pending:                             # commanded again: the set was incomplete
            self.counters["early_step"] += 1
            self._step(now)
        motor.command = command
        motor.pending = True
        motor.last_command_at = now
        self._complete_set(now)

    def _complete_set(self, now: float) -> None:
        timeout = self.options.command_timeout
        waiting = [m for m in self.motors if m.motor_mode and now - m.last_command_at <= timeout]
        if any(m.pending for m in waiting) and all(m.pending for m in waiting):
            self._step(now)

    def _step(self, now: float) -> None:
        """One period with the torques the commands ask for, then a reply from every motor of the set."""
        timeout = self.options.command_timeout
        self._sample_once()
        for m in self.motors:
            m.update_torque(now, timeout)
        self._set_tau()
        self._run_schedule()
        self.arm.advance(self.tau, self.period)
        self.arm.state(self.q, self.dq)
        self.steps += 1
        if self.trace is not None:
            self.trace.append(self.q.copy())
        for i, m in enumerate(self.motors):
            m.sample(float(self.q[i]), self.period)
        for m in self.motors:
            if m.pending:
                m.pending = False
                self._reply(m)

    def _sample_once(self) -> None:
        """Before the first step, the motors report the initial state."""
        if not self._sampled:
            self.arm.state(self.q, self.dq)
            if self.trace is not None:
                self.trace.append(self.q.copy())
            for i, m in enumerate(self.motors):
                m.sample(float(self.q[i]), self.period)
            self._sampled = True

    def _set_tau(self) -> None:
        for i, m in enumerate(self.motors):
            self.tau[i] = m.joint_torque()

    def _reply(self, motor: AkMotor) -> None:
        fault = self._faults.get(motor.id)
        if fault is not None and fault[1] < self.steps * self.period:
            del self._faults[motor.id]
            fault = None
        if fault is None:
            if self._send(motor.reply(self.master_id)):
                motor.record.sent["reply"] += 1
        elif fault[0] == "stop_replying":
            self.counters["reply_dropped"] += 1
        else:
            cob_id, data = motor.reply(self.master_id)
            if self._send((cob_id, data[:3])):
                motor.record.sent["garbage"] += 1
            self.counters["garbage_sent"] += 1

    def periodic(self, now: float) -> None:
        """Command time-outs on the wall clock: a motor left out stops being waited for."""
        timeout = self.options.command_timeout
        for m in self.motors:
            if m.motor_mode and m.command is not None and now - m.last_command_at > timeout and m.torque != 0.0:
                m.torque = 0.0
                self.counters["command_timeout"] += 1
        self._set_tau()
        if any(m.pending for m in self.motors):
            self._complete_set(now)

    def _reset_arm(self) -> None:
        self.runs += 1
        self.restart_arm()
        self.steps = 0
        self.tau[:] = 0.0
        self._sampled = False
        self._schedule = sorted(self.options.faults, key=lambda f: f.at)
        self._faults.clear()
        for m in self.motors:
            m.prev_q = None
            m.torque = 0.0

    def _send(self, frame: tuple[int, bytes]) -> bool:
        """Send one frame; False (counted) if the bus refused it."""
        cob_id, data = frame
        try:
            self.bus.send(can.Message(arbitration_id=cob_id, data=data, is_extended_id=False))
            self.counters["sent"] += 1
            return True
        except can.CanError:
            self.counters["send_error"] += 1
            return False

    # -- faults ------------------------------------------------------------------------
    def inject(self, kind: str, joint: int = 1, duration: float = 0.0) -> None:
        """Inject a fault now on the motor of ``joint`` (from 1); thread-safe."""
        if kind not in FAULT_KINDS:
            raise ValueError(f"unknown fault {kind!r}; known: {', '.join(FAULT_KINDS)}")
        self.inject_fault(MitInjectedFault(kind, joint, 0.0, duration))

    def _inject(self, f: MitInjectedFault) -> None:
        if not 1 <= f.joint <= len(self.motors):
            raise ConfigError(f"emulator.faults: joint {f.joint} of {len(self.motors)}")
        until = self.steps * self.period + f.duration if f.duration > 0 else math.inf
        self._faults[self.motors[f.joint - 1].id] = (f.kind, until)

    def _run_schedule(self) -> None:
        t_step = self.steps * self.period
        while self._schedule and self._schedule[0].at <= t_step + 1e-12:
            self._inject(self._schedule.pop(0))
