"""``can_servo``: CiA 402 servo drives in cyclic synchronous torque mode over python-can.

A CANopen master for one drive per joint on one bus, a
:class:`rtctl.drivers.can.bus.CyclicCanDriver`.  The base owns the bus
(python-can's own: ``driver.bus`` is passed to ``can.Bus(**bus)`` unchanged, so
socketcan, pcan, kvaser, virtual and udp_multicast work without code of ours),
sending, draining and collecting frames, the misses in a row, error frames (a
leaky count up to ``bus_error_limit``, bus-off), ``counters`` and ``events``.
This module adds CANopen: SYNC, the TPDOs that complete a cycle, RPDOs, NMT,
heartbeats, EMCY and the CiA 402 power state machine (frames: ``docs/can.md``).

Lifecycle (see :mod:`rtctl.drivers.base`):

- ``open``: NMT pre-operational, then the SDO set-up of every drive
  (:class:`rtctl.drivers.can.cia402.setup.DriveSetup`, through the ``canopen``
  package: profile 402, cyclic synchronous torque mode, rated and max torque,
  PDO mapping with transmission type 1, heartbeats), then NMT start.
  canopen's notifier thread is stopped before the first SYNC: the cyclic path
  below owns the bus.
- ``enable``: the CiA 402 power state machine to Operation enabled, one
  controlword step per SYNC with zero torque.  A drive in Fault is reset only
  if ``fault_reset`` is set (an explicit request), never by itself.
- each tick, ``read``: frames left from the previous cycle (late TPDOs, EMCY,
  heartbeats) are handled, SYNC is sent, and TPDO1/TPDO2 of every drive are
  collected until ``tpdo_deadline`` after the SYNC; ``write``: RPDO1 of every
  drive (controlword, target torque in per-mille of rated torque) and, when
  due, our heartbeat.  The drives actuate the RPDOs at the next SYNC, so a
  command acts one tick later than on the direct plant; ``applied`` says so.
- ``disable`` (the safe stop): zero torque, Quick stop, Disable voltage (each
  RPDO followed by a SYNC, for synchronous RPDOs), then NMT stop of every drive.

Faults, latched (the loop checks ``fault`` every tick and stops the arm): a
drive's heartbeat older than ``heartbeat_timeout``, a TPDO missing at the
deadline (late ones are missing ones) for ``tpdo_miss_limit`` cycles in a row,
an EMCY with a non-zero code, a statusword that is not Operation enabled while
enabled, a heartbeat other than Operational; and, from the base, an error
frame with the bus-off flag or too many error frames, a send that fails.
Malformed and unexpected frames are counted in ``counters``, never raised.

Units per joint (:mod:`rtctl.drivers.can.cia402.units`): ``counts_per_rev``
(default: the robot's encoders), ``velocity_per_rad_s`` (default counts/s),
``direction`` (+1 or -1) and ``zero_offset`` (counts at q = 0):
q = direction (counts - offset) 2 pi / cpr.
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass

import can
import canopen  # at the top: a missing package makes the registry say "backend unavailable"
import numpy as np

from rtctl.drivers.base import Measurement
from rtctl.drivers.can.bus import CyclicCanDriver
from rtctl.drivers.can.cia402 import codec as co
from rtctl.drivers.can.cia402.setup import DriveSetup
from rtctl.drivers.can.cia402.units import joint_scales
from rtctl.model.errors import DriverError
from rtctl.model.robot import MAX_COUNTS, Robot
from rtctl.model.schema import param


@dataclass(frozen=True)
class CanServoOptions:
    """The ``driver`` section of a ``can_servo`` run."""

    bus: dict = param(doc="keyword arguments passed to can.Bus(**bus) unchanged: interface, channel, "
                          "bitrate, port, ... (python-can checks them when the bus opens)")
    nodes: tuple[int, ...] = param(doc="CANopen node id of each joint's drive", ge=1, le=127, min_len=1)
    master_node: int = param(127, doc="our node id: the id of our heartbeat, which the drives watch", ge=1, le=127)
    counts_per_rev: tuple[float, ...] = param((), doc="encoder counts per joint revolution; empty: the "
                                                      "robot's encoder_counts", gt=0, le=MAX_COUNTS)
    # <= 1e10: counts/s of the finest encoder (2^32 counts/rev) are 6.8e8 per rad/s
    velocity_per_rad_s: tuple[float, ...] = param((), doc="drive velocity units (0x606C) per rad/s; empty: "
                                                          "counts/s", gt=0, le=1e10)
    direction: tuple[int, ...] = param((), doc="+1 or -1 per joint: the drive's positive direction against "
                                               "the joint's; empty: all +1", choices=(1, -1))
    # within int32: the position actual value 0x6064 is an INTEGER32
    zero_offset: tuple[int, ...] = param((), doc="position counts at q = 0 per joint; empty: all 0",
                                         ge=-2 ** 31, le=2 ** 31 - 1)
    heartbeat_ms: int = param(20, doc="the drives' heartbeat producer time 0x1017", unit="ms", ge=1, le=65535)
    # Set-up waits and time-outs <= 600 s: a drive silent for 10 minutes is not coming, and
    # Python's waits refuse far longer ones (OverflowError); deadlines within a cycle <= 1 s,
    # the longest period.
    heartbeat_timeout: float = param(0.1, doc="a drive whose last heartbeat is older faults", unit="s", gt=0,
                                     le=600.0)
    master_heartbeat_ms: int = param(20, doc="our heartbeat producer time", unit="ms", ge=1, le=65535)
    drive_heartbeat_timeout_ms: int = param(100, doc="consumer time 0x1016:1 the drives watch our heartbeat "
                                                     "with (0: off)", unit="ms", ge=0, le=65535)
    command_timing: str = param("next_sync", doc="on_arrival: RPDO transmission type 255, the drives act on "
                                                  "a command when it arrives; next_sync: type 1, they act on it at "
                                                  "the next SYNC (one tick later)", choices=("on_arrival", "next_sync"))
    tpdo_deadline: float = param(0.002, doc="how long after SYNC every TPDO must be in", unit="s", gt=0, le=1.0)
    tpdo_miss_limit: int = param(1, doc="cycles in a row a drive's TPDO may miss its deadline before it "
                                        "faults", ge=1)
    sdo_timeout: float = param(0.3, doc="SDO reply time-out at set-up", unit="s", gt=0, le=600.0)
    boot_timeout: float = param(5.0, doc="how long to wait for each drive's first SDO reply", unit="s", gt=0,
                                le=600.0)
    enable_timeout: float = param(1.0, doc="time for the power state machine to reach Operation enabled",
                                  unit="s", gt=0, le=600.0)
    fault_reset: bool = param(False, doc="reset drives found in Fault at enable (an explicit request)")
    bus_error_limit: int = param(10, doc="leaky count of error frames (+1 each, -1 per clean cycle) "
                                         "that faults", ge=1)


def bus_kwargs(bus: dict) -> dict:
    """The ``can.Bus`` keyword arguments of the config, as they are (a copy)."""
    return dict(bus)


class CanServo(CyclicCanDriver):
    """CiA 402 drives over CAN (see module doc).  ``bus`` may be given already open (tests)."""

    Options = CanServoOptions
    backend = "can_servo"

    def __init__(self, robot: Robot, period: float, options: CanServoOptions, bus: can.BusABC | None = None):
        super().__init__(robot, period, options, bus, bus_error_limit=options.bus_error_limit)
        self.scales = joint_scales(robot, options)
        self.nodes = tuple(options.nodes)
        n = self.n_joints
        self.rated = np.zeros(n)                 # Nm, from 0x6076 at open
        self.torque_actual = np.zeros(n)         # Nm, from TPDO2
        self.statusword = np.zeros(n, dtype=np.int64)
        self._pos = [0] * n
        self._vel = [0] * n
        self._next = np.zeros(n)                 # quantized command sent this tick, Nm
        self._tpdo = {}                          # cob id -> (joint, pdo number 0/1)
        for i, node in enumerate(self.nodes):
            self._tpdo[co.TPDO_BASE[0] + node] = (i, 0)
            self._tpdo[co.TPDO_BASE[1] + node] = (i, 1)
        self._joint_of = {node: i for i, node in enumerate(self.nodes)}
        self._own = {co.NMT_ID, co.SYNC_ID, co.HEARTBEAT_BASE + options.master_node}
        self._own.update(co.RPDO_BASE[0] + node for node in self.nodes)
        self._own.update(co.SDO_RX_BASE + node for node in self.nodes)
        self._all = (1 << (2 * n)) - 1           # bit 2 i + p: TPDO p + 1 of joint i is in
        self._next_sync = options.command_timing == "next_sync"
        self._got = 0
        self._last_heartbeat = [math.inf] * n
        self._watch_heartbeats = False
        self._next_heartbeat = 0.0
        self._started = False
        self._sync_sent = 0.0
        self.sync_to_last_tpdo = 0.0             # s, SYNC sent to the last TPDO in, last complete cycle
        self.sync_to_rpdo = 0.0                  # s, SYNC sent to the last RPDO sent, last cycle

    # ================================================================ lifecycle hooks
    def _setup(self) -> None:
        self._configure()
        self._started = True
        now = time.monotonic()
        self._last_heartbeat = [now] * self.n_joints
        self._watch_heartbeats = True

    def _configure(self) -> None:
        """SDO set-up of every drive through the canopen package, then NMT start."""
        network = canopen.Network(self.bus)
        network.NOTIFIER_CYCLE = 0.02           # so that stopping its notifier takes no longer
        network.connect()
        try:
            nodes = [network.add_node(node, canopen.ObjectDictionary()) for node in self.nodes]
            for remote in nodes:
                remote.sdo.RESPONSE_TIMEOUT = self.options.sdo_timeout
                self.send(*co.nmt(co.NMT_PRE_OPERATIONAL, remote.id))
            for i, remote in enumerate(nodes):
                self.rated[i] = DriveSetup(remote, self.options, float(self.torque_limit[i])).run()
                self.events.append(f"node {remote.id}: configured (rated torque {self.rated[i]:g} Nm)")
            for remote in nodes:
                self.send(*co.nmt(co.NMT_START, remote.id))
                self.events.append(f"node {remote.id}: NMT start")
            self._started = True
        finally:
            network.notifier.stop(1.0)          # our cyclic path owns the bus from here on
            network.notifier = None

    def _enable(self) -> None:
        """Power state machine to Operation enabled, one controlword per SYNC, torque zero."""
        deadline = time.monotonic() + self.options.enable_timeout
        meas = Measurement(self.n_joints)
        reset_sent = [False] * self.n_joints
        while True:
            self._sync_cycle(meas)
            if self.fault is not None:
                raise DriverError(f"can_servo: cannot enable: {self.fault}")
            states = [co.drive_state(int(sw)) for sw in self.statusword]
            if all(s == co.OPERATION_ENABLED for s in states) and self._complete():
                self.events.append("operation enabled")
                return
            if time.monotonic() > deadline:
                raise DriverError("can_servo: drives not in Operation enabled after "
                                  f"{self.options.enable_timeout:g} s: " +
                                  ", ".join(f"node {n}: {s}" for n, s in zip(self.nodes, states)))
            for i, (node, state) in enumerate(zip(self.nodes, states)):
                self.send(*co.rpdo1(node, self._enable_step(i, state, reset_sent), 0))
            self._heartbeat(time.monotonic(), force=True)

    def _enable_step(self, i: int, state: str, reset_sent: list) -> int:
        if state in (co.FAULT, co.FAULT_REACTION_ACTIVE):
            if not self.options.fault_reset:
                raise DriverError(f"can_servo: node {self.nodes[i]} (joint {i + 1}) is in Fault; set "
                                  "driver.fault_reset: true to reset it at enable")
            # the reset acts on bit 7's rising edge: 0x00 first, then 0x80
            reset_sent[i] = not reset_sent[i]
            return co.CW_FAULT_RESET if reset_sent[i] else co.CW_DISABLE_VOLTAGE
        cw = co.next_controlword(state)
        return co.CW_ENABLE_OPERATION if cw is None else cw

    def _disable(self) -> None:
        """Safe stop: zero torque, Quick stop, Disable voltage, NMT stop; never raises."""
        for cw in (co.CW_ENABLE_OPERATION, co.CW_QUICK_STOP, co.CW_DISABLE_VOLTAGE):
            for node in self.nodes:
                self.send(*co.rpdo1(node, cw, 0), quiet=True)
            self.send(*co.sync(), quiet=True)
        self.applied[:] = 0.0
        self._next[:] = 0.0
        self._teardown()
        self.events.append("safe stop: zero torque, quick stop, disable voltage, NMT stop")

    def _teardown(self) -> None:
        """NMT stop of every drive once started; quiet."""
        if self._started:
            for node in self.nodes:
                self.send(*co.nmt(co.NMT_STOP, node), quiet=True)
            self._started = False
            self._watch_heartbeats = False

    # ================================================================ cyclic path
    def _cycle(self, out: Measurement) -> None:
        self._sync_cycle(out)
        if self.state == "enabled":
            self._check_states()

    def _write(self, tau: np.ndarray) -> None:
        if self._next_sync:
            np.copyto(self.applied, self._next)  # the last tick's command acts from this tick's SYNC
        for i, node in enumerate(self.nodes):
            permille = int(round(self.scales[i].sign * tau[i] / self.rated[i] * 1000.0))
            permille = min(max(permille, co.INT16_MIN), co.INT16_MAX)
            self._next[i] = self.scales[i].sign * permille * self.rated[i] / 1000.0
            self.send(*co.rpdo1(node, co.CW_ENABLE_OPERATION, permille))
        now = time.monotonic()
        self.sync_to_rpdo = now - self._sync_sent
        if not self._next_sync:
            np.copyto(self.applied, self._next)  # acts on arrival, a bus round trip after the SYNC
        self._heartbeat(now)

    def _sync_cycle(self, out: Measurement) -> None:
        """Drain, SYNC, collect the TPDOs until the deadline, fill ``out`` if all came."""
        self.drain()                             # whatever came after the last deadline
        self._check_heartbeats(time.monotonic())
        self._got = 0
        self._sync_sent = time.monotonic()
        if not self.send(*co.sync()):
            return
        if self.collect(self._sync_sent + self.options.tpdo_deadline):
            self.sync_to_last_tpdo = time.monotonic() - self._sync_sent
            self._fill(out)
        else:
            self.count_misses("tpdo_missed", self.options.tpdo_miss_limit)

    def _fill(self, out: Measurement) -> None:
        for i, s in enumerate(self.scales):
            out.q[i] = s.angle(self._pos[i])
            out.dq[i] = s.velocity(self._vel[i])
        self.clean_cycle()
        out.stamp[:] = self._sync_sent

    # ================================================================ what completes a cycle
    def _complete(self) -> bool:
        return self._got == self._all

    def _joint_in(self, i: int) -> bool:
        return self._got >> (2 * i) & 3 == 3

    def _miss_fault(self, i: int, misses: int) -> str:
        missing = [p + 1 for p in (0, 1) if not self._got >> (2 * i + p) & 1]
        return (f"TPDO{'/'.join(map(str, missing))} of node {self.nodes[i]} (joint {i + 1}) missing or late: "
                f"not in within {self.options.tpdo_deadline * 1e3:g} ms of SYNC for {misses} cycle(s)")

    # ================================================================ received frames
    def _on_frame(self, can_id: int, data: bytearray, late: bool) -> None:
        pdo = self._tpdo.get(can_id)
        if pdo is not None:
            self._on_tpdo(can_id, data, pdo, late)
            return
        if can_id in self._own:                  # our own frames, echoed by udp_multicast
            self.counters["own"] += 1
            return
        fn, node = co.function_of(can_id)
        i = self._joint_of.get(node)
        if i is None:
            self.counters["unexpected"] += 1
        elif fn == "emcy":
            e = co.parse_emcy(can_id, data)
            self.counters["emcy"] += 1
            if e.code != co.EMCY_NO_ERROR:
                self._latch_fault(f"EMCY from node {node} (joint {i + 1}): {e}")
        elif fn == "heartbeat":
            self._on_heartbeat(i, node, co.parse_heartbeat(can_id, data))
        else:
            self.counters["unexpected"] += 1     # e.g. a stray SDO reply, another PDO

    def _on_tpdo(self, can_id: int, data: bytearray, pdo: tuple[int, int], late: bool) -> None:
        i, number = pdo
        if number == 0:
            sw, pos = co.parse_tpdo1(can_id, data)
        else:
            vel, torque = co.parse_tpdo2(can_id, data)
        if late:
            self.counters["tpdo_late"] += 1      # its cycle counted it missing already
            return
        if number == 0:
            self.statusword[i] = sw
            self._pos[i] = pos
        else:
            self._vel[i] = vel
            self.torque_actual[i] = self.scales[i].sign * torque * self.rated[i] / 1000.0
        self._got |= 1 << (2 * i + number)

    def _on_heartbeat(self, i: int, node: int, state: int) -> None:
        self._last_heartbeat[i] = time.monotonic()
        if self._started and state != co.OPERATIONAL:
            self._latch_fault(f"node {node} (joint {i + 1}) left Operational: its heartbeat reports "
                              f"{co.NMT_STATE_NAMES[state]}")

    # ================================================================ checks
    def _check_heartbeats(self, now: float) -> None:
        if not self._watch_heartbeats:
            return
        limit = self.options.heartbeat_timeout
        for i, last in enumerate(self._last_heartbeat):
            if now - last > limit:
                self._latch_fault(f"heartbeat of node {self.nodes[i]} (joint {i + 1}) lost: none for "
                                  f"{(now - last) * 1e3:.0f} ms (time-out {limit * 1e3:g} ms)")

    def _check_states(self) -> None:
        for i, sw in enumerate(self.statusword):
            state = co.drive_state(int(sw))
            if state != co.OPERATION_ENABLED:
                what = "statusword fault" if state in (co.FAULT, co.FAULT_REACTION_ACTIVE) else "drive left " \
                    "Operation enabled"
                self._latch_fault(f"{what}: node {self.nodes[i]} (joint {i + 1}) statusword 0x{int(sw):04X} "
                                  f"({state})")

    # ================================================================ sending
    def _heartbeat(self, now: float, force: bool = False) -> None:
        if force or now >= self._next_heartbeat:
            self.send(*co.heartbeat(self.options.master_node, co.OPERATIONAL))
            self._next_heartbeat = now + self.options.master_heartbeat_ms / 1000.0
