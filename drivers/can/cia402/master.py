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
  package: profile 402, Disable voltage, cyclic synchronous torque mode, rated
  and max torque and what they reach at the joint, PDO mapping with
  transmission type 1, heartbeats, the cycle objects 0x1006 / 0x60C2, the
  quick stop option code), then NMT start.  canopen's notifier thread is
  stopped before the first SYNC: the cyclic path below owns the bus.  A
  failed set-up sends NMT stop to every drive.
- ``enable``: the CiA 402 power state machine to Operation enabled, one
  controlword step per SYNC with zero torque.  A drive in Fault is reset only
  if ``fault_reset`` is set (an explicit request), never by itself.  A failed
  enable powers every drive down (below) before it raises.
- each tick, ``read``: frames left from the previous cycle (late TPDOs, EMCY,
  heartbeats) are handled, SYNC is sent, and TPDO1/TPDO2 of every drive are
  collected until ``tpdo_deadline`` after the SYNC.  A joint whose TPDOs all
  came takes this cycle's reading, stamped with the SYNC's time; a joint whose
  TPDOs did not keeps its last complete reading and stamp (stale: the loop's
  watchdog sees its stamp stand still) while the others are fresh.
  ``write``: RPDO1 of every drive (controlword, target torque in per-mille of
  the motor's rated torque) and, when due, our heartbeat.  With
  ``next_sync`` the drives actuate the RPDOs at the next SYNC, so a command
  acts one tick later than on the direct plant; ``applied`` says so.
- ``disable`` (the safe stop) and a failed ``enable`` power the drives down:
  zero torque (the safe stop only), Quick stop, then Disable voltage each SYNC
  until every drive's statusword shows Switch on disabled (or Fault), for at
  most ``disable_timeout``; a drive that did not confirm is named in
  ``events``; then NMT stop of every drive.

Faults, latched (the loop checks ``fault`` every tick and stops the arm): a
drive's heartbeat older than ``heartbeat_timeout``, a drive's TPDOs missing at
the deadline (late ones are missing ones) or of the wrong length for
``tpdo_miss_limit`` cycles in a row, an EMCY whose action is ``fault``
(``emcy_actions``, then the CiA 301 classes of
:data:`rtctl.drivers.can.cia402.codec.EMCY_CLASSES`; every EMCY is counted and
noted in ``events``), a statusword that is not Operation enabled while
enabled, a heartbeat other than Operational; and, from the base, an error
frame with the bus-off flag or too many error frames, a send that fails.
Malformed and unexpected frames are counted in ``counters``, never raised.

Units per joint (:mod:`rtctl.drivers.can.cia402.units`): ``counts_per_rev``
(default: the robot's encoders), ``velocity_per_rad_s`` (default counts/s),
``direction`` (+1 or -1) and ``zero_offset`` (counts at q = 0):
q = direction (counts - offset) 2 pi / cpr; ``gear_ratio`` and
``gear_efficiency``: joint torque = ratio * efficiency * motor torque, the
torque 0x6071 / 0x6077 speak of.  The joint's torque limit is what its drive
can apply (:class:`rtctl.drivers.can.cia402.setup.DriveLimits`): ``torque_limit``,
the clamp of every command, is lowered to it in place.
"""
from __future__ import annotations

import itertools
import math
import time
from dataclasses import dataclass

import can
import canopen  # at the top: a missing package makes the registry say "backend unavailable"
import numpy as np

from rtctl.drivers.base import Measurement
from rtctl.drivers.can.bus import CyclicCanDriver
from rtctl.drivers.can.cia402 import codec as co
from rtctl.drivers.can.cia402.eds import EdsFile, check_plan, load_for_joints
from rtctl.drivers.can.cia402.setup import DriveLimits, DriveSetup
from rtctl.drivers.can.cia402.units import joint_scales
from rtctl.model.errors import DriverError
from rtctl.model.robot import MAX_COUNTS, Robot
from rtctl.model.schema import param

# the states a powered-down drive confirms by its statusword: no torque
POWERED_DOWN = (co.SWITCH_ON_DISABLED, co.FAULT)
MAX_EMCY_EVENTS = 100            # EMCYs noted in events; further ones are only counted


@dataclass(frozen=True)
class EmcyRule:
    """One entry of ``driver.emcy_actions``: what EMCYs whose ``code & mask`` match mean."""

    code: int = param(doc="EMCY error code, or the class's code with mask", ge=0, le=0xFFFF)
    mask: int = param(0xFFFF, doc="the bits of code compared: 0xFFFF one code, 0xFF00 a class such as 0x81xx",
                      ge=0, le=0xFFFF)
    action: str = param(co.EMCY_FAULT, doc="fault: the driver faults; warn and ignore: counted and noted in "
                                           "the driver's events only", choices=co.EMCY_ACTIONS)


@dataclass(frozen=True)
class CanServoOptions:
    """The ``driver`` section of a ``can_servo`` run."""

    bus: dict = param(doc="keyword arguments passed to can.Bus(**bus) unchanged: interface, channel, "
                          "bitrate, port, ... (python-can checks them when the bus opens)")
    nodes: tuple[int, ...] = param(doc="CANopen node id of each joint's drive", ge=1, le=127, min_len=1)
    master_node: int = param(127, doc="our node id: the id of our heartbeat, which the drives watch", ge=1, le=127)
    counts_per_rev: tuple[float, ...] = param((), doc="encoder counts per joint revolution (behind a gear: the "
                                                      "motor's times the ratio); empty: the robot's "
                                                      "encoder_counts", gt=0, le=MAX_COUNTS)
    # <= 1e10: counts/s of the finest encoder (2^32 counts/rev) are 6.8e8 per rad/s
    velocity_per_rad_s: tuple[float, ...] = param((), doc="drive velocity units (0x606C) per rad/s of the joint "
                                                          "(behind a gear: the motor's times the ratio); empty: "
                                                          "counts/s", gt=0, le=1e10)
    direction: tuple[int, ...] = param((), doc="+1 or -1 per joint: the drive's positive direction against "
                                               "the joint's; empty: all +1", choices=(1, -1))
    # within int32: the position actual value 0x6064 is an INTEGER32
    zero_offset: tuple[int, ...] = param((), doc="position counts at q = 0 per joint; empty: all 0",
                                         ge=-2 ** 31, le=2 ** 31 - 1)
    # <= 1e4: harmonic drives reach a few hundred, nothing a joint is built with reaches 10000; an
    # efficiency below 1 % is no gear (and the bounds keep every per-mille scale finite)
    gear_ratio: tuple[float, ...] = param((), doc="motor revolutions per joint revolution, per joint: the joint "
                                                  "feels ratio * efficiency times the motor's torque 0x6071 / "
                                                  "0x6077 speak of; empty: all 1 (direct drive)", ge=1e-3, le=1e4)
    gear_efficiency: tuple[float, ...] = param((), doc="per joint, of the gear; empty: all 1", ge=0.01, le=1.0)
    allow_lower_torque_limit: bool = param(False, doc="a drive whose 0x6071 range or 0x6072 cannot reach the "
                                                      "robot's torque limit: false, a set-up error; true, a note "
                                                      "in the driver's events and the joint's limit lowered to "
                                                      "what the drive can apply")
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
    tpdo_miss_limit: int = param(1, doc="cycles in a row a drive's TPDO may miss its deadline (or come of the "
                                        "wrong length) before it faults; in between its joint's reading is "
                                        "stale", ge=1)
    emcy_actions: tuple[EmcyRule, ...] = param((), doc="EMCY codes to fault, warn or ignore, tried in order "
                                                       "before the default table of CiA 301 classes "
                                                       "(docs/can.md, EMCY); a code no rule matches faults")
    quick_stop_option: int | None = param(None, doc="quick stop option code 0x605A written at set-up (CiA 402: "
                                                    "0 coast, 1 / 2 ramp then Switch on disabled, 5 / 6 ramp then "
                                                    "stay in Quick stop active, ...); null: the drive's own",
                                          ge=-32768, le=32767)
    sdo_timeout: float = param(0.3, doc="SDO reply time-out at set-up", unit="s", gt=0, le=600.0)
    boot_timeout: float = param(5.0, doc="how long to wait for each drive's first SDO reply", unit="s", gt=0,
                                le=600.0)
    enable_timeout: float = param(1.0, doc="time for the power state machine to reach Operation enabled",
                                  unit="s", gt=0, le=600.0)
    disable_timeout: float = param(0.1, doc="how long the safe stop and a failed enable wait for every drive's "
                                            "statusword to confirm Switch on disabled", unit="s", gt=0, le=600.0)
    fault_reset: bool = param(False, doc="reset drives found in Fault at enable (an explicit request)")
    bus_error_limit: int = param(10, doc="leaky count of error frames (+1 each, -1 per clean cycle) "
                                         "that faults", ge=1)
    eds: tuple[EdsFile, ...] = param((), doc="the drives' EDS or DCF files (CiA 306) as '- file: PATH', relative to "
                                             "the YAML file: one per joint, or one for all; the set-up's objects "
                                             "are checked against them before the bus opens, and named by them; "
                                             "empty: the fixed CiA 402 objects, unchecked")


class _CountingNetwork(canopen.Network):
    """canopen's network, each frame it sends (the set-up's SDO requests, retries included) counted in the
    master's counters as ``sent_sdo``, as the frames of :meth:`CyclicCanDriver.send` are per kind."""

    def __init__(self, bus: can.BusABC, counters):
        super().__init__(bus)
        self._counters = counters

    def send_message(self, can_id: int, data: bytes, remote: bool = False) -> None:
        super().send_message(can_id, data, remote)      # raises when it fails: not counted
        self._counters["sent_sdo"] += 1


def bus_kwargs(bus: dict) -> dict:
    """The ``can.Bus`` keyword arguments of the config, as they are (a copy)."""
    return dict(bus)


class CanServo(CyclicCanDriver):
    """CiA 402 drives over CAN (see module doc).  ``bus`` may be given already open (tests)."""

    Options = CanServoOptions
    # torque actual (0x6077 by TPDO2, Nm at the joint), the statusword, the last EMCY code (0: none yet)
    FEEDBACK = ("tau{}_drive", "statusword{}", "emcy{}")
    backend = "can_servo"

    def __init__(self, robot: Robot, period: float, options: CanServoOptions, bus: can.BusABC | None = None):
        super().__init__(robot, period, options, bus, bus_error_limit=options.bus_error_limit)
        self.scales = joint_scales(robot, options)
        # None per joint without an EDS; a drive whose EDS lacks what the set-up does is refused here,
        # before the bus opens (rtctl check too)
        self.dictionaries = load_for_joints(options.eds, options.nodes)
        for dictionary in self.dictionaries:
            if dictionary is not None:
                self.events.extend(check_plan(dictionary, options))
        self.nodes = tuple(options.nodes)
        n = self.n_joints
        self.rated = np.zeros(n)                 # Nm at the motor, from 0x6076 at open
        self.max_permille = [co.INT16_MAX] * n   # what the drive applies at most: 0x6072 read back, int16
        self._nm_per_permille = [0.0] * n        # Nm at the joint per per-mille of rated torque
        self.torque_actual = np.zeros(n)         # Nm at the joint, from TPDO2
        self.statusword = np.zeros(n, dtype=np.int64)
        self._pos = [0] * n
        self._vel = [0] * n
        self._q = np.zeros(n)                    # each joint's last complete reading and its SYNC time
        self._dq = np.zeros(n)
        self._stamp = np.zeros(n)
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
        self._cycles = 0                         # SYNCs sent
        self._short_len = [0] * (2 * n)          # per TPDO (bit index): the length of its last short frame,
        self._short_at = [-1] * (2 * n)          # and the cycle it came in
        self._last_emcy = [-1] * n               # per joint, the last EMCY code (-1: none)
        self._emcy_noted = 0
        self._last_heartbeat = [math.inf] * n
        self._operational = [False] * n          # per joint: a heartbeat has said Operational since NMT start
        self._started_at = math.inf              # when NMT start was sent
        self._watch_heartbeats = False
        self._next_heartbeat = 0.0
        self._addressed = False                  # NMT sent: the drives get NMT stop at the end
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
        network = _CountingNetwork(self.bus, self.counters)
        network.NOTIFIER_CYCLE = 0.02           # so that stopping its notifier takes no longer
        network.connect()
        try:
            nodes = [network.add_node(node, canopen.ObjectDictionary()) for node in self.nodes]
            for remote in nodes:
                remote.sdo.RESPONSE_TIMEOUT = self.options.sdo_timeout
                self._addressed = True
                self.send(*co.nmt(co.NMT_PRE_OPERATIONAL, remote.id))
            for i, remote in enumerate(nodes):
                self._take_limits(i, self._set_up(i, remote))
            for remote in nodes:
                self.send(*co.nmt(co.NMT_START, remote.id))
                self.events.append(f"node {remote.id}: NMT start")
            self._started, self._started_at = True, time.monotonic()
        except BaseException:
            self.events.append("set-up failed: NMT stop to every drive")
            raise
        finally:
            network.notifier.stop(1.0)          # our cyclic path owns the bus from here on
            network.notifier = None

    def _set_up(self, i: int, remote) -> DriveLimits:
        setup = DriveSetup(remote, self.options, i, float(self.torque_limit[i]), self.scales[i], self.period,
                           self.dictionaries[i])
        try:
            limits = setup.run()
        finally:
            self.events.extend(setup.notes)
        self.events.append(f"node {remote.id}: configured (rated torque {limits.rated:g} Nm, max torque "
                           f"{limits.max_permille} per mille, joint {i + 1} limit {limits.torque_limit:g} Nm)")
        return limits

    def _take_limits(self, i: int, limits: DriveLimits) -> None:
        """What the drive applies: per-mille scale, its own clamp, and the joint's limit (in place: the
        loop's watchdogs and statistics share the array)."""
        self.rated[i] = limits.rated
        self._nm_per_permille[i] = limits.rated * self.scales[i].torque_gain / 1000.0
        self.max_permille[i] = min(limits.max_permille, co.INT16_MAX)
        self.torque_limit[i] = limits.torque_limit

    def _enable(self) -> None:
        """Power state machine to Operation enabled; on any failure every drive is powered down first."""
        try:
            self._power_up()
        except BaseException:
            self._power_down((co.CW_QUICK_STOP,))
            self.events.append("enable failed: quick stop, disable voltage, NMT stop")
            raise

    def _power_up(self) -> None:
        """One controlword per SYNC, torque zero, until every drive shows Operation enabled."""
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
        """Safe stop: zero torque, Quick stop, Disable voltage until confirmed, NMT stop; never raises."""
        self._power_down((co.CW_ENABLE_OPERATION, co.CW_QUICK_STOP))
        self.applied[:] = 0.0
        self._next[:] = 0.0
        self.events.append("safe stop: zero torque, quick stop, disable voltage, NMT stop")

    def _power_down(self, first: tuple[int, ...]) -> None:
        """Every drive to a state without torque.  The controlwords ``first`` and then Disable voltage go
        to every drive, one SYNC each; then Disable voltage again, each SYNC, to each drive whose
        statusword has not yet shown Switch on disabled (or Fault), for at most ``disable_timeout`` in
        all.  A drive that did not confirm is named in events.  Then NMT stop.  Quiet: never raises."""
        deadline = time.monotonic() + self.options.disable_timeout
        n = self.n_joints
        confirmed, answered = [False] * n, [False] * n
        for k, cw in enumerate(itertools.chain(first, itertools.repeat(co.CW_DISABLE_VOLTAGE))):
            everyone = k <= len(first)
            for i, node in enumerate(self.nodes):
                if everyone or not confirmed[i]:
                    self.send(*co.rpdo1(node, cw, 0), quiet=True)
            if not self._stop_cycle(deadline):
                break
            for i in range(n):
                if self._got >> (2 * i) & 1:          # this cycle's TPDO1: a statusword to go by
                    answered[i] = True
                    confirmed[i] = confirmed[i] or co.drive_state(int(self.statusword[i])) in POWERED_DOWN
            if k >= len(first) and (all(confirmed) or time.monotonic() >= deadline):
                break
        for i in range(n):
            if not confirmed[i]:
                self.events.append(self._unconfirmed(i, answered[i]))
        self._teardown()

    def _stop_cycle(self, deadline: float) -> bool:
        """One SYNC of the power-down and its TPDOs, until they are in, ``tpdo_deadline`` or ``deadline``;
        False when the bus fails (the frames sent so far stand)."""
        self._got = 0
        try:
            self.drain()
            sent = time.monotonic()
            if not self.send(*co.sync(), quiet=True):
                return False
            self.collect(min(sent + self.options.tpdo_deadline, deadline))
        except (can.CanError, OSError) as exc:
            self.counters["stop_recv_failed"] += 1
            self.events.append(f"power-down: cannot receive: {exc}")
            return False
        self._heartbeat(time.monotonic(), quiet=True)
        return True

    def _unconfirmed(self, i: int, answered: bool) -> str:
        sw = int(self.statusword[i])
        seen = (f"its last statusword 0x{sw:04X} ({co.drive_state(sw)})" if answered
                else "no TPDO1 from it")
        return (f"node {self.nodes[i]} (joint {i + 1}) did not confirm Switch on disabled within "
                f"{self.options.disable_timeout:g} s: {seen}")

    def _teardown(self) -> None:
        """NMT stop of every drive once addressed; quiet."""
        if self._addressed:
            for node in self.nodes:
                self.send(*co.nmt(co.NMT_STOP, node), quiet=True)
            self._addressed = False
        self._started = False
        self._operational = [False] * self.n_joints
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
            sign, per_permille, most = self.scales[i].sign, self._nm_per_permille[i], self.max_permille[i]
            permille = min(max(int(round(sign * tau[i] / per_permille)), -most), most)   # as the drive clamps
            self._next[i] = sign * permille * per_permille
            self.send(*co.rpdo1(node, co.CW_ENABLE_OPERATION, permille))
        now = time.monotonic()
        self.sync_to_rpdo = now - self._sync_sent
        if not self._next_sync:
            np.copyto(self.applied, self._next)  # acts on arrival, a bus round trip after the SYNC
        self._heartbeat(now)

    def _sync_cycle(self, out: Measurement) -> None:
        """Drain, SYNC, collect the TPDOs until the deadline, fill ``out`` per joint."""
        self.drain()                             # whatever came after the last deadline
        self._check_heartbeats(time.monotonic())
        self._got = 0
        self._cycles += 1
        self._sync_sent = time.monotonic()
        if not self.send(*co.sync()):
            return
        if self.collect(self._sync_sent + self.options.tpdo_deadline):
            self.sync_to_last_tpdo = time.monotonic() - self._sync_sent
            self.clean_cycle()
        else:
            self.count_misses("tpdo_missed", self.options.tpdo_miss_limit)
        self._fill(out)

    def _fill(self, out: Measurement) -> None:
        """A joint whose TPDOs all came this cycle takes this cycle's reading and SYNC time; the others
        keep their last complete reading and its stamp (stale), however fresh the rest is."""
        got, stamp = self._got, self._sync_sent
        for i in range(self.n_joints):
            if got >> (2 * i) & 3 == 3:
                s = self.scales[i]
                self._q[i] = s.angle(self._pos[i])
                self._dq[i] = s.velocity(self._vel[i])
                self._stamp[i] = stamp
        np.copyto(out.q, self._q)
        np.copyto(out.dq, self._dq)
        np.copyto(out.stamp, self._stamp)

    # ================================================================ what completes a cycle
    def _complete(self) -> bool:
        return self._got == self._all

    def _joint_in(self, i: int) -> bool:
        return self._got >> (2 * i) & 3 == 3

    def _miss_fault(self, i: int, misses: int) -> str:
        missing = [p for p in (0, 1) if not self._got >> (2 * i + p) & 1]
        short = [p for p in missing if self._short_at[2 * i + p] == self._cycles]
        if short:
            return "; ".join(self._short_text(i, p) for p in short) + \
                f" (wrong length: no usable one for {misses} cycle(s))"
        return (f"TPDO{'/'.join(str(p + 1) for p in missing)} of node {self.nodes[i]} (joint {i + 1}) missing or "
                f"late: not in within {self.options.tpdo_deadline * 1e3:g} ms of SYNC for {misses} cycle(s)")

    def _short_text(self, i: int, number: int) -> str:
        return (f"TPDO{number + 1} of node {self.nodes[i]} (joint {i + 1}): {self._short_len[2 * i + number]} "
                f"bytes, its mapping needs {co.TPDO_SIZES[number]}")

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
            self._on_emcy(i, node, co.parse_emcy(can_id, data))
        elif fn == "heartbeat":
            self._on_heartbeat(i, node, co.parse_heartbeat(can_id, data))
        else:
            self.counters["unexpected"] += 1     # e.g. a stray SDO reply, another PDO

    def _on_tpdo(self, can_id: int, data: bytearray, pdo: tuple[int, int], late: bool) -> None:
        i, number = pdo
        if len(data) < co.TPDO_SIZES[number]:
            self._on_short_tpdo(i, number, len(data))
            return
        if number == 0:                          # longer than the mapping: padding, ignored
            sw, pos = co.parse_tpdo1(can_id, data)
        else:
            vel, torque = co.parse_tpdo2(can_id, data)
        if late:
            self.counters["tpdo_late"] += 1      # its cycle counted it missing already
            return
        if number == 0:
            self.statusword[i] = sw
            self.feedback[i, 1] = sw
            self._pos[i] = pos
        else:
            self._vel[i] = vel
            self.torque_actual[i] = self.scales[i].sign * torque * self._nm_per_permille[i]
            self.feedback[i, 0] = self.torque_actual[i]
        self._got |= 1 << (2 * i + number)

    def _on_short_tpdo(self, i: int, number: int, length: int) -> None:
        """A TPDO shorter than its mapping: counted, not taken (its joint misses the cycle); the first of
        each TPDO is noted in events, and the miss fault says so."""
        k = 2 * i + number
        self.counters["tpdo_short"] += 1
        first = self._short_at[k] < 0
        self._short_len[k], self._short_at[k] = length, self._cycles
        if first:
            self.events.append(self._short_text(i, number))

    def _on_emcy(self, i: int, node: int, e: co.Emergency) -> None:
        """Every EMCY is counted (in all and per code) and, up to MAX_EMCY_EVENTS, noted in events with
        its action; an EMCY whose action is fault latches the fault."""
        action = co.emcy_action(e.code, self.options.emcy_actions)
        self.counters["emcy"] += 1
        self.counters[f"emcy_0x{e.code:04X}"] += 1
        self._last_emcy[i] = e.code
        self.feedback[i, 2] = e.code
        if self._emcy_noted < MAX_EMCY_EVENTS:
            self._emcy_noted += 1
            more = "; further EMCYs are only counted" if self._emcy_noted == MAX_EMCY_EVENTS else ""
            self.events.append(f"EMCY from node {node} (joint {i + 1}): {e}: {action}{more}")
        if action == co.EMCY_FAULT:
            self._latch_fault(f"EMCY from node {node} (joint {i + 1}): {e}")

    def _on_heartbeat(self, i: int, node: int, state: int) -> None:
        now = time.monotonic()
        self._last_heartbeat[i] = now
        if not self._started:
            return
        if state == co.OPERATIONAL:
            self._operational[i] = True
        elif self._operational[i]:
            self._latch_fault(f"node {node} (joint {i + 1}) left Operational: its heartbeat reports "
                              f"{co.NMT_STATE_NAMES[state]}")
        elif now - self._started_at > self.options.heartbeat_timeout:
            # before its first Operational heartbeat, one sent before the drive took NMT start may still
            # come in (queued in its controller, or on the way): only a drive that stays out is a fault
            self._latch_fault(f"node {node} (joint {i + 1}) did not enter Operational within "
                              f"{self.options.heartbeat_timeout:g} s of NMT start: its heartbeat reports "
                              f"{co.NMT_STATE_NAMES[state]}")

    # ================================================================ checks
    def _check_heartbeats(self, now: float) -> None:
        if not self._watch_heartbeats:
            return
        limit = self.options.heartbeat_timeout
        for i, last in enumerate(self._last_heartbeat):
            if now - last > limit and self.fault is None:
                self._latch_fault(f"heartbeat of node {self.nodes[i]} (joint {i + 1}) lost: none for "
                                  f"{(now - last) * 1e3:.0f} ms (time-out {limit * 1e3:g} ms)")

    def _check_states(self) -> None:
        for i, sw in enumerate(self.statusword):
            state = co.drive_state(int(sw))
            if state != co.OPERATION_ENABLED and self.fault is None:
                what = "statusword fault" if state in (co.FAULT, co.FAULT_REACTION_ACTIVE) else "drive left " \
                    "Operation enabled"
                emcy = f", last EMCY 0x{self._last_emcy[i]:04X}" if self._last_emcy[i] >= 0 else ""
                self._latch_fault(f"{what}: node {self.nodes[i]} (joint {i + 1}) statusword 0x{int(sw):04X} "
                                  f"({state}){emcy}")

    # ================================================================ sending
    def _sent_kinds(self) -> dict[int, str]:
        """NMT, SYNC, each drive's RPDO1 and our heartbeat: every frame :meth:`send` sends.  The set-up's
        SDO requests go through canopen, and :class:`_CountingNetwork` counts them (``sent_sdo``)."""
        kinds = {co.NMT_ID: "nmt", co.SYNC_ID: "sync", co.HEARTBEAT_BASE + self.options.master_node: "heartbeat"}
        kinds.update((co.RPDO_BASE[0] + node, "rpdo1") for node in self.nodes)
        return kinds

    def _heartbeat(self, now: float, force: bool = False, quiet: bool = False) -> None:
        if force or now >= self._next_heartbeat:
            self.send(*co.heartbeat(self.options.master_node, co.OPERATIONAL), quiet=quiet)
            self._next_heartbeat = now + self.options.master_heartbeat_ms / 1000.0
