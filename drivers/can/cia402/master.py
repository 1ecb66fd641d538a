"""``can_servo``: CiA 402 servo drives in cyclic synchronous torque mode over python-can.

A CANopen master for one drive per joint on one bus.  The bus is python-can's
own: ``driver.bus`` is passed to ``can.Bus(**bus)`` unchanged, so socketcan,
pcan, kvaser, virtual and udp_multicast work without code of ours.

Lifecycle (see :mod:`rtctl.drivers.base`):

- ``open``: NMT pre-operational, then per drive over SDO (the ``canopen``
  package: expedited and segmented transfers, abort codes): device profile
  0x1000 must be 402; 0x6060 = 10 with 0x6061 read back; rated torque 0x6076
  read back for the scaling; 0x6072 lowered to the robot's torque limit;
  TPDO1/2 and RPDO1 mapped (:mod:`rtctl.drivers.can.cia402.codec`), transmission type 1
  (every SYNC), the other PDOs disabled; heartbeat producer 0x1017 and the
  drive's consumer of our heartbeat 0x1016:1; then NMT start.  canopen's
  notifier thread is stopped before the first SYNC: the cyclic path below
  owns the bus.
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

Faults, latched through :meth:`Driver._latch_fault` (the loop checks it every
tick and stops the arm): a drive's heartbeat older than ``heartbeat_timeout``,
a TPDO missing at the deadline (late ones are missing ones) for
``tpdo_miss_limit`` cycles in a row, an EMCY with a non-zero code, a
statusword that is not Operation enabled while enabled, a heartbeat other than
Operational, an error frame with the bus-off flag or too many error frames,
a send that fails.  Malformed and unexpected frames are counted in
``counters``, never raised.

Units per joint: ``counts_per_rev`` (default: the robot's encoders),
``velocity_per_rad_s`` (default counts/s), ``direction`` (+1 or -1) and
``zero_offset`` (counts at q = 0): q = direction (counts - offset) 2 pi / cpr.
"""
from __future__ import annotations

import logging
import math
import time
from collections import Counter
from dataclasses import dataclass

import can
import canopen        # at the top: a missing package makes the registry say "backend unavailable"
import numpy as np

from rtctl.drivers.can.cia402 import codec as co
from rtctl.drivers.base import Driver, Measurement
from rtctl.drivers.can.bus import open_bus, send
from rtctl.drivers.can.cia402.units import joint_scales
from rtctl.model.errors import ConfigError, DriverError
from rtctl.model.robot import Robot
from rtctl.model.schema import param

@dataclass(frozen=True)
class CanServoOptions:
    """The ``driver`` section of a ``can_servo`` run."""

    bus: dict = param(doc="keyword arguments passed to can.Bus(**bus) unchanged: interface, channel, "
                          "bitrate, port, ... (python-can checks them when the bus opens)")
    nodes: tuple[int, ...] = param(doc="CANopen node id of each joint's drive", ge=1, le=127, min_len=1)
    master_node: int = param(127, doc="our node id: the id of our heartbeat, which the drives watch", ge=1, le=127)
    counts_per_rev: tuple[float, ...] = param((), doc="encoder counts per joint revolution; empty: the "
                                                      "robot's encoder_counts", gt=0)
    velocity_per_rad_s: tuple[float, ...] = param((), doc="drive velocity units (0x606C) per rad/s; empty: "
                                                          "counts/s", gt=0)
    direction: tuple[int, ...] = param((), doc="+1 or -1 per joint: the drive's positive direction against "
                                               "the joint's; empty: all +1", choices=(1, -1))
    zero_offset: tuple[int, ...] = param((), doc="position counts at q = 0 per joint; empty: all 0")
    heartbeat_ms: int = param(20, doc="the drives' heartbeat producer time 0x1017", unit="ms", ge=1, le=65535)
    heartbeat_timeout: float = param(0.1, doc="a drive whose last heartbeat is older faults", unit="s", gt=0)
    master_heartbeat_ms: int = param(20, doc="our heartbeat producer time", unit="ms", ge=1, le=65535)
    drive_heartbeat_timeout_ms: int = param(100, doc="consumer time 0x1016:1 the drives watch our heartbeat "
                                                     "with (0: off)", unit="ms", ge=0, le=65535)
    command_timing: str = param("next_sync", doc="on_arrival: RPDO transmission type 255, the drives act on "
                                                  "a command when it arrives; next_sync: type 1, they act on it at "
                                                  "the next SYNC (one tick later)", choices=("on_arrival", "next_sync"))
    tpdo_deadline: float = param(0.002, doc="how long after SYNC every TPDO must be in", unit="s", gt=0)
    tpdo_miss_limit: int = param(1, doc="cycles in a row a drive's TPDO may miss its deadline before it "
                                        "faults", ge=1)
    sdo_timeout: float = param(0.3, doc="SDO reply time-out at set-up", unit="s", gt=0)
    boot_timeout: float = param(5.0, doc="how long to wait for each drive's first SDO reply", unit="s", gt=0)
    enable_timeout: float = param(1.0, doc="time for the power state machine to reach Operation enabled",
                                  unit="s", gt=0)
    fault_reset: bool = param(False, doc="reset drives found in Fault at enable (an explicit request)")
    bus_error_limit: int = param(10, doc="leaky count of error frames (+1 each, -1 per clean cycle) "
                                         "that faults", ge=1)


def bus_kwargs(bus: dict) -> dict:
    """The ``can.Bus`` keyword arguments of the config, as they are (a copy)."""
    return dict(bus)


class CanServo(Driver):
    """CiA 402 drives over CAN (see module doc).  ``bus`` may be given already open (tests)."""

    Options = CanServoOptions

    def __init__(self, robot: Robot, period: float, options: CanServoOptions, bus: can.BusABC | None = None):
        super().__init__(robot, period, options)
        self.scales = joint_scales(robot, options)
        self.nodes = tuple(options.nodes)
        n = self.n_joints
        self.rated = np.zeros(n)                 # Nm, from 0x6076 at open
        self.torque_actual = np.zeros(n)         # Nm, from TPDO2
        self.statusword = np.zeros(n, dtype=np.int64)
        self.counters: Counter = Counter()
        self.events: list[str] = []              # set-up and safe-stop steps, for logs and tests
        self.bus = bus
        self._own_bus = bus is None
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
        self._all = (1 << (2 * n)) - 1
        self._next_sync = options.command_timing == "next_sync"
        self._got = 0
        self._misses = [0] * n
        self._last_heartbeat = [math.inf] * n
        self._watch_heartbeats = False
        self._next_heartbeat = 0.0
        self._bus_errors = 0
        self._started = False
        self._sync_sent = 0.0
        self.sync_to_last_tpdo = 0.0             # s, SYNC sent to the last TPDO in, last complete cycle
        self.sync_to_rpdo = 0.0                  # s, SYNC sent to the last RPDO sent, last cycle

    # ================================================================ lifecycle hooks
    def _open(self) -> None:
        if self.bus is None:
            self.bus = open_bus(self.options.bus, "can_servo")
        try:
            self._configure()
        except BaseException:
            self._nmt_stop()
            self._close()                        # open failed: the base class will not call close()
            raise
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
                self._send(*co.nmt(co.NMT_PRE_OPERATIONAL, remote.id))
            for i, remote in enumerate(nodes):
                _DriveSetup(remote, i, self).run()
            for remote in nodes:
                self._send(*co.nmt(co.NMT_START, remote.id))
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
            self._cycle(meas)
            if self._fault is not None:
                raise DriverError(f"can_servo: cannot enable: {self._fault}")
            states = [co.drive_state(int(sw)) for sw in self.statusword]
            if all(s == co.OPERATION_ENABLED for s in states) and self._got == self._all:
                self._misses = [0] * self.n_joints
                self.events.append("operation enabled")
                return
            if time.monotonic() > deadline:
                raise DriverError("can_servo: drives not in Operation enabled after "
                                  f"{self.options.enable_timeout:g} s: " +
                                  ", ".join(f"node {n}: {s}" for n, s in zip(self.nodes, states)))
            for i, (node, state) in enumerate(zip(self.nodes, states)):
                self._send(*co.rpdo1(node, self._enable_step(i, state, reset_sent), 0))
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
                self._send(*co.rpdo1(node, cw, 0), quiet=True)
            self._send(*co.sync(), quiet=True)
        self.applied[:] = 0.0
        self._next[:] = 0.0
        self._nmt_stop()
        self.events.append("safe stop: zero torque, quick stop, disable voltage, NMT stop")

    def _nmt_stop(self) -> None:
        if self._started:
            for node in self.nodes:
                self._send(*co.nmt(co.NMT_STOP, node), quiet=True)
            self._started = False
            self._watch_heartbeats = False

    def _close(self) -> None:
        self._nmt_stop()
        if self._own_bus and self.bus is not None:
            self.bus.shutdown()
            self.bus = None

    # ================================================================ cyclic path
    def _read(self, out: Measurement) -> None:
        if self.bus is None:
            raise DriverError("CanServo.read(): driver is closed, open it first")
        self._cycle(out)
        if self.state == "enabled":
            self._check_states()

    def _write(self, tau: np.ndarray) -> None:
        if self._next_sync:
            np.copyto(self.applied, self._next)  # the last tick's command acts from this tick's SYNC
        for i, node in enumerate(self.nodes):
            permille = int(round(self.scales[i].sign * tau[i] / self.rated[i] * 1000.0))
            permille = min(max(permille, co.INT16_MIN), co.INT16_MAX)
            self._next[i] = self.scales[i].sign * permille * self.rated[i] / 1000.0
            self._send(*co.rpdo1(node, co.CW_ENABLE_OPERATION, permille))
        now = time.monotonic()
        self.sync_to_rpdo = now - self._sync_sent
        if not self._next_sync:
            np.copyto(self.applied, self._next)  # acts on arrival, a bus round trip after the SYNC
        self._heartbeat(now)

    def _cycle(self, out: Measurement) -> None:
        """Drain, SYNC, collect the TPDOs until the deadline, fill ``out`` if all came."""
        bus = self.bus
        while True:                              # whatever came after the last deadline
            msg = bus.recv(0.0)
            if msg is None:
                break
            self._dispatch(msg, late=True)
        now = time.monotonic()
        self._check_heartbeats(now)
        self._got = 0
        self._sync_sent = time.monotonic()
        if not self._send(*co.sync()):
            return
        deadline = self._sync_sent + self.options.tpdo_deadline
        while self._got != self._all:
            remaining = deadline - time.monotonic()
            if remaining <= 0.0:
                break
            msg = bus.recv(remaining)
            if msg is None:
                break
            self._dispatch(msg, late=False)
        if self._got == self._all:
            self.sync_to_last_tpdo = time.monotonic() - self._sync_sent
            self._fill(out)
            self._bus_errors = max(0, self._bus_errors - 1)
        else:
            self._count_misses()

    def _fill(self, out: Measurement) -> None:
        for i, s in enumerate(self.scales):
            out.q[i] = s.angle(self._pos[i])
            out.dq[i] = s.velocity(self._vel[i])
        self._misses = [0] * self.n_joints
        out.stamp[0] = self._sync_sent

    def _count_misses(self) -> None:
        for i, node in enumerate(self.nodes):
            missing = [p + 1 for p in (0, 1) if not self._got >> (2 * i + p) & 1]
            if not missing:
                self._misses[i] = 0
                continue
            self._misses[i] += 1
            self.counters["tpdo_missed"] += 1
            if self._misses[i] >= self.options.tpdo_miss_limit:
                self._latch_fault(f"TPDO{'/'.join(map(str, missing))} of node {node} (joint {i + 1}) missing "
                                  f"or late: not in within {self.options.tpdo_deadline * 1e3:g} ms of SYNC for "
                                  f"{self._misses[i]} cycle(s)")

    # ================================================================ received frames
    def _dispatch(self, msg: can.Message, late: bool) -> None:
        """One received frame: counted, used, or turned into a latched fault; never raises."""
        if msg.is_error_frame:
            self._on_error_frame(msg)
            return
        can_id = msg.arbitration_id
        if msg.is_extended_id or msg.is_remote_frame:
            self.counters["unexpected"] += 1
            return
        try:
            self._on_frame(can_id, bytes(msg.data), late)
        except co.FrameError as exc:
            self.counters["malformed"] += 1
            self.last_malformed = str(exc)

    def _on_frame(self, can_id: int, data: bytes, late: bool) -> None:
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

    def _on_tpdo(self, can_id: int, data: bytes, pdo: tuple[int, int], late: bool) -> None:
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

    def _on_error_frame(self, msg: can.Message) -> None:
        self.counters["error_frames"] += 1
        if msg.arbitration_id & co.CAN_ERR_BUSOFF:
            self._latch_fault(f"CAN bus-off (error frame, class 0x{msg.arbitration_id:03X})")
            return
        self._bus_errors += 1
        if self._bus_errors >= self.options.bus_error_limit:
            self._latch_fault(f"CAN bus errors: {self._bus_errors} error frames (leaky count)")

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
            self._send(*co.heartbeat(self.options.master_node, co.OPERATIONAL))
            self._next_heartbeat = now + self.options.master_heartbeat_ms / 1000.0

    def _send(self, cob_id: int, data: bytes, quiet: bool = False) -> bool:
        return send(self, cob_id, data, quiet)


class _DriveSetup:
    """The SDO configuration of one drive (module doc, ``open``), through a canopen RemoteNode."""

    def __init__(self, remote, joint: int, master: CanServo):
        self.remote, self.i, self.master = remote, joint, master
        self.node = remote.id

    def run(self) -> None:
        m = self.master
        device = self._boot()
        if device & 0xFFFF != co.PROFILE_402:
            raise DriverError(f"can_servo: node {self.node}: device type 0x{device:08X} is not a CiA 402 drive")
        self.write(co.MODES_OF_OPERATION, 0, co.CYCLIC_SYNC_TORQUE, 1)
        mode = self.read(co.MODES_OF_OPERATION_DISPLAY, 0, signed=True)
        if mode != co.CYCLIC_SYNC_TORQUE:
            raise DriverError(f"can_servo: node {self.node}: 0x6061 reads {mode} after 0x6060 = 10; the drive "
                              "does not take cyclic synchronous torque mode")
        rated_mnm = self.read(co.RATED_TORQUE, 0)
        if rated_mnm <= 0:
            raise DriverError(f"can_servo: node {self.node}: rated torque 0x6076 reads {rated_mnm} mNm")
        m.rated[self.i] = rated_mnm / 1000.0
        own_limit = math.ceil(m.torque_limit[self.i] / m.rated[self.i] * 1000.0)
        self.write(co.MAX_TORQUE, 0, min(self.read(co.MAX_TORQUE, 0), own_limit, 0xFFFF), 2)
        self._map_pdos()
        self.write(co.PRODUCER_HEARTBEAT, 0, m.options.heartbeat_ms, 2)
        if m.options.drive_heartbeat_timeout_ms:
            self.write(co.CONSUMER_HEARTBEAT, 1, (m.options.master_node << 16) | m.options.drive_heartbeat_timeout_ms,
                       4)
        m.events.append(f"node {self.node}: configured (rated torque {m.rated[self.i]:g} Nm)")

    def _boot(self) -> int:
        """Device type 0x1000, retried until the drive answers or ``boot_timeout`` passes."""
        deadline = time.monotonic() + self.master.options.boot_timeout
        quiet = logging.getLogger("canopen.sdo.client")   # it warns of every time-out while we wait
        level = quiet.level
        quiet.setLevel(logging.CRITICAL)
        try:
            while True:
                try:
                    return int.from_bytes(self.remote.sdo.upload(co.DEVICE_TYPE, 0), "little")
                except canopen.SdoCommunicationError as exc:
                    if time.monotonic() > deadline:
                        raise DriverError(f"can_servo: node {self.node} does not answer SDO (0x1000) within "
                                          f"{self.master.options.boot_timeout:g} s: {exc}") from exc
                except canopen.SdoAbortedError as exc:
                    raise DriverError(f"can_servo: node {self.node}: SDO read 0x1000: {exc}") from exc
        finally:
            quiet.setLevel(level)

    def _map_pdos(self) -> None:
        maps = {co.TPDO_COMM: (co.TPDO_MAP, co.TPDO_BASE, (co.TPDO1_MAP, co.TPDO2_MAP)),
                co.RPDO_COMM: (co.RPDO_MAP, co.RPDO_BASE, (co.RPDO1_MAP,))}
        for comm, (mapping, bases, used) in maps.items():
            for p in range(4):
                cob = bases[p] + self.node
                self.write(comm + p, 1, cob | co.PDO_COB_INVALID, 4)
                if p >= len(used):
                    continue
                self.write(mapping + p, 0, 0, 1)
                for sub, (index, subindex, bits) in enumerate(used[p], start=1):
                    self.write(mapping + p, sub, co.pdo_mapping_entry(index, subindex, bits), 4)
                self.write(mapping + p, 0, len(used[p]), 1)
                self.write(comm + p, 2, self._transmission_type(comm), 1)
                self.write(comm + p, 1, cob, 4)

    def _transmission_type(self, comm: int) -> int:
        if comm == co.RPDO_COMM and self.master.options.command_timing == "on_arrival":
            return co.ASYNC_EVENT
        return co.SYNC_EVERY_CYCLE

    def read(self, index: int, sub: int, signed: bool = False) -> int:
        try:
            return int.from_bytes(self.remote.sdo.upload(index, sub), "little", signed=signed)
        except (canopen.SdoAbortedError, canopen.SdoCommunicationError) as exc:
            raise DriverError(f"can_servo: node {self.node}: SDO read 0x{index:04X}:{sub:02X}: {exc}") from exc
        except Exception as exc:    # noqa: BLE001 -- canopen can fail on a malformed reply in its own ways
            raise DriverError(f"can_servo: node {self.node}: SDO read 0x{index:04X}:{sub:02X}: malformed "
                              f"reply: {exc!r}") from exc

    def write(self, index: int, sub: int, value: int, size: int) -> None:
        raw = (value & ((1 << (8 * size)) - 1)).to_bytes(size, "little")
        try:
            self.remote.sdo.download(index, sub, raw)
        except (canopen.SdoAbortedError, canopen.SdoCommunicationError) as exc:
            raise DriverError(f"can_servo: node {self.node}: SDO write 0x{index:04X}:{sub:02X} = {value}: "
                              f"{exc}") from exc
        except Exception as exc:    # noqa: BLE001
            raise DriverError(f"can_servo: node {self.node}: SDO write 0x{index:04X}:{sub:02X}: malformed "
                              f"reply: {exc!r}") from exc
