"""CiA 402 servo drives on a python-can bus, moving a simulated arm.

:class:`DriveEmulator` puts one emulated drive per joint on a bus (any
python-can interface) and runs the arm on the pymunk physics
(:class:`rtctl.drivers.sim.pymunk_arm.PymunkArm`), the same physics as the direct
``pymunk`` backend.  Each drive (:class:`Cia402Drive`) answers NMT, SDO, SYNC
and its PDOs, produces heartbeat and EMCY, and enforces its own torque limit
(0x6072, per-mille of the motor's rated torque 0x6076) and its own
command time-out: if no RPDO arrived for ``command_timeout`` seconds of SYNCs,
its torque is zero.  A drive may sit behind a gear (``emulator.gear_ratio``,
``gear_efficiency``): its joint feels ratio * efficiency times the motor
torque it speaks of, as the master assumes of its own gear keys; the two are
configured apart, as a real drive's gear is not the master's config.

What a drive does when NMT puts it in Stopped or Pre-operational from
another state is its abort connection option code 0x6007
(``emulator.abort_connection_option``): 0 no action (a drive left in
Operation enabled stays there, torque on), 1 Fault, 2 Disable voltage, 3
Quick stop (both: Switch on disabled).  The emulator applies it to NMT state
changes only; a lost master heartbeat is a Fault (EMCY 0x8130) whatever it
says.  Each drive records what it received (``received``: controlwords by
RPDO or SDO, NMT commands, consecutive repeats once), for tests that check
what a master sent on its way out.

A drive's object dictionary and SDO server are python-canopen's: a
``canopen.LocalNode`` built from config/eds/rtctl_emulated_drive.eds (every
object of the EDS, with its type, access, PDO-mapping flag and power-on
value), fed the SDO requests by the emulator's own receive loop, its replies
sent on the emulator's bus.  canopen's SdoServer does the protocol:
expedited and segmented up- and downloads (block transfers are aborted), the
abort codes of CiA 301 for a missing object or sub-index, a read-only object,
a wrong length.  The drive's callbacks give the objects their effects:
LocalNode write callbacks refuse what CiA 301 refuses (a PDO mapping changed
while its PDO is valid or its sub-index 0 is not 0, an entry that cannot be
mapped, more than 64 bits, a valid PDO's CAN-ID changed, an unknown fault
code), and once a value is stored the controlword goes to the power state
machine, 0x6060 to 0x6061, 0x2000 to fault injection.  NMT reset node /
communication put the objects (all, or 0x1000-0x1FFF) back to their power-on
values.  NMT, SYNC, PDOs, heartbeat and EMCY stay the emulator's: they are
cyclic, and the arm steps per SYNC.  ``Cia402Drive.od`` is a view of the
node's data store, ``(index, sub) -> [value, size, signed, writable]``.

The drive's cycle objects 0x1006 and 0x60C2 are plain objects (they time
nothing here); ``emulator.interpolation_index`` models a drive that keeps
0x60C2:2 at one index and acknowledges writes of another without taking them,
and ``emulator.missing_objects`` drives without some objects (an SDO abort
0x06020000).  ``emulator.pad_tpdos`` pads every TPDO to 8 bytes, as
CANopenNode and several drives do.

Timing, per SYNC, while any drive is Operational (the physics stands still
otherwise): the plant advances one period with the torque held since the
previous SYNC, each drive samples its joint and sends its synchronous
TPDOs, then each drive actuates the RPDO it received since the previous SYNC
(synchronous RPDOs, as in cyclic synchronous torque mode).  A command sent
after SYNC k acts from SYNC k+1: the bus adds one tick of delay compared
with the direct backend.

Fault injection, by config (``emulator.faults``, at a time counted in
SYNC periods) or by command (:meth:`DriveEmulator.inject` in the same
process; from another process an SDO download to the drive's object 0x2001
(parameter, u32 ms) then 0x2000 (fault code, u8), see
:func:`inject_over_can`): drop or delay TPDOs, stop the heartbeat, raise an
EMCY, enter Fault, leave Operational, go bus-off (below), send TPDOs 2
bytes short of their mapping, refuse
Enable operation (staying in Switched on, as a drive with its STO input
open), ``jump``: send one TPDO whose position is off by ``offset`` rad (over
SDO: 0x2001 in mrad; 0: 0.5 rad), then the true one again, a garbage
measurement the master's plausibility check must catch.  From another
process also through ``rtctl emulate --control`` (rtctl.tools.emulator_control),
which reads each drive's record (:class:`rtctl.emulators.bus.DriveRecord`:
frames received and sent per kind, its power-state transitions, time in
Operation enabled, RPDOs asking for torque while not enabled).

Bus-off, and the way back: the drive sends an error frame with the bus-off
flag (python-can has no way to make a virtual controller bus-off), takes its
torque off in Fault (error code 0x8100, communication; no EMCY can leave) and
is silent, hearing nothing, for the fault's ``duration`` of wall time (0:
:data:`BUS_OFF_RESTART`, 0.1 s, the restart-ms a SocketCAN controller is
commonly given; ISO 11898-1 alone would bring it back in well under a
millisecond at 1 Mbit/s).  Then it rejoins as CiA 402 drives' firmware
commonly brings one back (:meth:`Cia402Drive.rejoin_after_bus_off`): a
reset of communication (0x1000-0x1FFF to their power-on values: no PDOs as
the master mapped them, no heartbeat, no consumer of the master's), its
boot-up message, NMT Pre-operational, and EMCY 0x8140 "recovered from
bus-off", a communication warning.  Its power stage stays in Fault: a drive
that lost its master while it held the arm latches that, as the drives with
a bus-off error of their own in their fault list do, so that its error is
seen and acknowledged; only a fault reset (controlword bit 7, the
master's ``driver.fault_reset``) leaves it.  A new set-up (NMT, SDO, enable
with ``fault_reset``) brings it up again.

The arm moves only on SYNC: a period the master skips (a late real-time
loop) is a SYNC not sent, and the emulated arm stands still for it, unlike a
real one.  When every drive is NMT-stopped (the master's safe stop), the arm
is put back at its initial state and the fault schedule re-armed, so that
consecutive runs against one ``rtctl emulate`` start alike.

Frames this emulator cannot parse are counted in ``counters`` and answered
where CANopen says so (an SDO abort), never raised.

The protocol lives in :class:`Cia402Drive`; :class:`DriveEmulator` owns the
bus, the plant, the clock and the fault schedule, so a second protocol (e.g.
the MIT protocol of CubeMars drives) is one more drive class and a
``_is_step`` rule.
"""
from __future__ import annotations

import math
import time
from collections.abc import Mapping
from dataclasses import dataclass
from importlib import resources
from pathlib import Path

import can
import canopen
import numpy as np
from canopen import LocalNode, SdoAbortedError
from canopen.objectdictionary import datatypes as dt

from rtctl.drivers.can.cia402 import codec as co
from rtctl.drivers.can.cia402.units import gears, joint_scales
from rtctl.drivers.sim.driver import MAX_SUBSTEPS
from rtctl.emulators.bus import BusEmulator, DriveRecord, check_fault_joints
from rtctl.model.errors import ConfigError
from rtctl.model.robot import MAX_ANGLE, MAX_TORQUE, Robot
from rtctl.model.schema import param

TWO_PI = 2.0 * math.pi
# new kinds at the end: their index is the code written to 0x2000
FAULT_KINDS = ("drop_tpdo", "delay_tpdo", "stop_heartbeat", "emcy", "fault", "bus_off", "leave_operational",
               "short_tpdo", "refuse_enable", "jump")
FAULT_CODES = {kind: i + 1 for i, kind in enumerate(FAULT_KINDS)}   # value written to 0x2000
INJECT_INDEX, INJECT_PARAMETER_INDEX = 0x2000, 0x2001
JUMP = 0.5                    # rad: a jump's default offset (0x2001 = 0, offset = 0)
MAX_JUMP = 10.0               # rad: the largest offset (about 1.6e6 counts on arm A: well within 0x6064)
BUS_OFF_RESTART = 0.1         # s off the bus of a bus_off without a duration: a SocketCAN restart-ms (module doc)
EMCY_COMMUNICATION, EMCY_BUS_OFF_RECOVERED = 0x8100, 0x8140     # CiA 301 error codes
ERROR_REGISTER_COMMUNICATION = 0x10                             # 0x1001 bit 4: communication error


@dataclass(frozen=True)
class InjectedFault:
    """One fault the emulator injects on its own, at a time of the plant."""

    kind: str = param(doc="what goes wrong", choices=FAULT_KINDS)
    joint: int = param(1, doc="the joint whose drive misbehaves, from 1", ge=1, le=127)   # CANopen's node ids
    # times <= 1e7 s, loop.duration's bound; a TPDO delay <= 1 s, what the emulator applies at most
    at: float = param(0.0, doc="when, in SYNC periods since the first step of the plant", unit="s", ge=0, le=1e7)
    duration: float = param(0.0, doc="drop_tpdo, short_tpdo, delay_tpdo: how long (0: until the run ends); "
                                     "bus_off: how long the "
                                     "drive is off the bus, wall time (0: 0.1 s, a SocketCAN restart-ms)",
                            unit="s", ge=0, le=1e7)
    delay: float = param(0.0, doc="delay_tpdo: how late each TPDO is sent (the drive goes on answering SYNCs: "
                                  "its TPDOs queue, as in a congested controller)", unit="s", ge=0, le=1.0)
    code: int = param(co.EMCY_GENERIC, doc="emcy, fault: the EMCY error code (fault with 0: no EMCY, the "
                                           "statusword alone tells)", ge=0, le=0xFFFF)
    offset: float = param(JUMP, doc="jump: how far the one TPDO's position is off (0: 0.5 rad)", unit="rad",
                          ge=-MAX_JUMP, le=MAX_JUMP)


@dataclass(frozen=True)
class EmulatorOptions:
    """The ``emulator`` section of a ``can_servo`` run file: the drives' side, used only by ``rtctl emulate``."""

    rated_torque: tuple[float, ...] = param((), doc="the motor's rated torque 0x6076 per drive; empty: the "
                                                    "robot's torque limits over the gear (ratio x efficiency)",
                                            unit="Nm", gt=0, le=MAX_TORQUE)
    max_torque_permille: int = param(1000, doc="the drives' own torque limit 0x6072 at power-on", ge=0, le=65535)
    gear_ratio: tuple[float, ...] = param((), doc="per drive, motor revolutions per joint revolution: the joint "
                                                  "feels ratio x efficiency x the motor's torque; empty: all 1",
                                          ge=1e-3, le=1e4)
    gear_efficiency: tuple[float, ...] = param((), doc="per drive, of its gear; empty: all 1", ge=0.01, le=1.0)
    abort_connection_option: int = param(2, doc="0x6007 at power-on: what a drive does when NMT stops it or "
                                                "makes it pre-operational (0 nothing, 1 Fault, 2 Disable "
                                                "voltage, 3 Quick stop)", choices=(0, 1, 2, 3))
    pad_tpdos: bool = param(False, doc="pad every TPDO to 8 bytes (CANopenNode and several drives do)")
    missing_objects: tuple[int, ...] = param((), doc="object indices the drives lack (an SDO abort 0x06020000), "
                                                     "e.g. [0x60C2]", ge=0x1000, le=0xFFFF)
    interpolation_index: int | None = param(None, doc="a drive that keeps 0x60C2:2 at this index (many take only "
                                                      "-3, ms) and acknowledges writes of another without taking "
                                                      "them; null: it takes what is written", ge=-128, le=127)
    command_timeout: float = param(0.05, doc="a drive zeroes its torque when no RPDO came for this long "
                                             "(counted in SYNC periods)", unit="s", gt=0,
                                   le=60.0)   # a dead master; counted in periods (1e308 overflowed the count)
    # <= 1 s, the longest period: the emulator caps it at one period (1e308 overflowed the rounding)
    command_latency: float = param(0.0, doc="for RPDOs that act on arrival: plant time from SYNC to the "
                                            "command taking over (rounded to substeps); fixed, so that runs on "
                                            "the simulated clock are reproducible", unit="s", ge=0, le=1.0)
    substeps: int = param(10, doc="pymunk steps per SYNC period", ge=1, le=MAX_SUBSTEPS)
    initial_q: tuple[float, ...] = param((), doc="initial joint angles; empty: all zero", unit="rad",
                                         ge=-MAX_ANGLE, le=MAX_ANGLE)
    faults: tuple[InjectedFault, ...] = param((), doc="faults injected on schedule")


# =========================================================================== one drive
EDS_NAME = "rtctl_emulated_drive.eds"
SYNC_COUNT_INDEX = 0x2002                     # UNSIGNED64: SYNCs received (the one object longer than 4 bytes)
COMMUNICATION_AREA = range(0x1000, 0x2000)    # what NMT reset communication puts back to power-on values
ABORT_NOT_MAPPABLE, ABORT_PDO_LENGTH, ABORT_NO_SUBINDEX = 0x0604_0041, 0x0604_0042, 0x0609_0011
_EXPEDITED, _SIZE_INDICATED, _LAST, _CLIENT_ABORT = 0x02, 0x01, 0x01, 4
# a sent frame's kind in a drive's record, by its COB-ID's function bits (a lookup: nothing built per frame)
_SENT_KIND = {**{base: "tpdo" for base in co.TPDO_BASE}, co.EMCY_BASE: "emcy", co.SDO_TX_BASE: "sdo",
              co.HEARTBEAT_BASE: "heartbeat"}


def emulated_drive_eds() -> Path:
    """config/eds/rtctl_emulated_drive.eds: the source tree's, else the installed copy."""
    here = Path(__file__).resolve().parents[2] / "config" / "eds" / EDS_NAME
    if here.is_file():
        return here
    return Path(str(resources.files("rtctl.bundled_config").joinpath("eds", EDS_NAME)))


class _Outbox:
    """What canopen's SDO server sends (``network.send_message``), kept for the drive to return."""

    def __init__(self):
        self.frames: list[tuple[int, bytes]] = []

    def send_message(self, can_id: int, data) -> None:
        self.frames.append((can_id, bytes(data)))


class _DriveNode(LocalNode):
    """canopen's LocalNode as one emulated drive's object dictionary and SDO server.  It is on no
    canopen Network: the emulator feeds it SDO requests (``sdo.on_request``) and sends its replies.
    NMT, SYNC, PDOs, heartbeat and EMCY are the emulator's (cyclic, stepped per SYNC), so LocalNode's
    own 0x1017 hook (a heartbeat timer on a Network) is taken off.  ``after_write(index, sub)`` runs once
    a download is stored (LocalNode's write callbacks run before, and may refuse it with an abort)."""

    def __init__(self, node_id: int, od, outbox: _Outbox, after_write):
        super().__init__(node_id, od)
        self._write_callbacks.clear()
        self.sdo.network = outbox
        self.after_write = after_write

    def set_data(self, index: int, subindex: int, data: bytes, check_writable: bool = False) -> None:
        super().set_data(index, subindex, data, check_writable)
        self.after_write(index, subindex)

    def _find_object(self, index, subindex):
        obj = super()._find_object(index, subindex)
        if subindex != 0 and obj.parent is self.object_dictionary:
            raise SdoAbortedError(ABORT_NO_SUBINDEX)      # canopen's would answer 0x6041:05 as 0x6041
        return obj


class _Entry:
    """``drive.od[(index, sub)]``: ``[value, size, signed, writable]`` over the LocalNode's data store;
    ``entry[0] = v`` stores v."""

    __slots__ = ("drive", "key")

    def __init__(self, drive: Cia402Drive, key: tuple[int, int]):
        self.drive, self.key = drive, key

    def _fields(self) -> tuple:
        size, signed, var = self.drive._codec[self.key]
        return self.drive.get(*self.key), size, signed, var.writable

    def __getitem__(self, i):
        return self._fields()[i]

    def __setitem__(self, i, value) -> None:
        if i != 0:
            raise TypeError("only the value (entry[0]) of an object can be set")
        self.drive._set(*self.key, value)

    def __iter__(self):
        return iter(self._fields())

    def __len__(self) -> int:
        return 4


class _Objects(Mapping):
    """``drive.od``: (index, sub) -> :class:`_Entry` for every numeric object of the drive's dictionary;
    ``del od[(index, sub)]`` takes the object out of the dictionary (an SDO abort 0x06020000 from then on)."""

    def __init__(self, drive: Cia402Drive):
        self.drive = drive

    def __getitem__(self, key):
        if key not in self.drive._codec:
            raise KeyError(key)
        return _Entry(self.drive, key)

    def __iter__(self):
        return iter(list(self.drive._codec))

    def __len__(self) -> int:
        return len(self.drive._codec)

    def __contains__(self, key) -> bool:
        return key in self.drive._codec

    def __delitem__(self, key) -> None:
        self.drive._remove(*key)


class Cia402Drive:
    """One CiA 402 drive in cyclic synchronous torque mode, as a pure state machine:
    every handler returns the frames to send (a list of ``(cob_id, data)``).

    Its object dictionary and SDO server are a :class:`canopen.LocalNode` (``local``) built from
    config/eds/rtctl_emulated_drive.eds; the values live in the node's ``data_store``.  ``od`` is a
    view of it, ``(index, sub) -> [value, size, signed, writable]``."""

    def __init__(self, node: int, scale, rated_torque_nm: float, max_torque_permille: int,
                 command_timeout_syncs: int, torque_gain: float = 1.0, abort_connection_option: int = 2,
                 pad_tpdos: bool = False, missing_objects: tuple[int, ...] = (),
                 interpolation_index: int | None = None):
        # first: ``state`` is the record's (its transitions, the time in Operation enabled)
        self.record = DriveRecord(co.SWITCH_ON_DISABLED, co.OPERATION_ENABLED)
        self.node = node
        self.scale = scale                # a rtctl.drivers.can.cia402.units.JointScale (counts, direction)
        self.torque_gain = torque_gain    # joint Nm per motor Nm: gear ratio x efficiency
        self.timeout_syncs = command_timeout_syncs
        self.pad_tpdos = pad_tpdos
        self.interpolation_index = interpolation_index
        self._power_on = {co.RATED_TORQUE: int(round(rated_torque_nm * 1000)), co.MAX_TORQUE: max_torque_permille,
                          co.ABORT_CONNECTION_OPTION: abort_connection_option}
        dictionary = canopen.import_od(str(emulated_drive_eds()), node)
        for index in missing_objects:
            if index in dictionary:
                del dictionary[index]
        self._outbox = _Outbox()
        self._after: list = []            # frames a download's effect sends after the SDO reply
        self.local = _DriveNode(node, dictionary, self._outbox, lambda index, sub: self._on_stored(index, sub))
        self.local.add_write_callback(self._check_write)
        self._codec: dict[tuple[int, int], tuple[int, bool, object]] = {}   # (index, sub) -> size, signed, var
        for obj in dictionary.values():
            for var in obj.values() if hasattr(obj, "subindices") else (obj,):
                if var.data_type in dt.INTEGER_TYPES:
                    self._codec[(var.index, var.subindex)] = (len(var) // 8, var.data_type in dt.SIGNED_TYPES, var)
        self._power_on_values()
        self.od = _Objects(self)
        self._sdo_transfer: str | None = None    # "upload" / "download": a segmented transfer under way
        self.received: list[tuple[str, int]] = []    # ("cw", controlword) / ("sdo cw", ...) / ("nmt", command)
        self.enable_refused = False       # refuse_enable: Enable operation is not taken
        self.nmt = co.PRE_OPERATIONAL
        self.state = co.SWITCH_ON_DISABLED
        self.torque_permille = 0          # actuated target torque
        self.latched: dict[tuple[int, int], bytes] | None = None   # the RPDO's mapped objects, raw
        self.commanded = False            # an RPDO acted since the last SYNC
        self.syncs_without_command = 0
        self.last_controlword = 0
        self.prev_counts: int | None = None
        self.heartbeat_on = True
        self.master_seen_at: float | None = None
        self.events: list[str] = []       # what happened, for tests and logs
        self.pending_bus_fault: tuple[str, float] | None = None   # for the emulator to carry out
        self.jump = 0.0                   # rad: the next TPDO's position is off by this much (0: none)
        self._q = 0.0                     # the joint angle sampled last, rad
        self._velocity_counts = 0

    @property
    def state(self) -> str:
        """The CiA 402 power state; every change is noted in ``record``."""
        return self.record.state

    @state.setter
    def state(self, new: str) -> None:
        self.record.state = new

    # -- object dictionary ---------------------------------------------------------
    def _power_on_values(self, indices=None) -> None:
        """The EDS's DefaultValue (and the run's 0x6007, 0x6072, 0x6076) into the data store, for
        every object or those of ``indices``."""
        store = self.local.data_store
        for (index, sub), (_, _, var) in self._codec.items():
            if indices is None or index in indices:
                store.setdefault(index, {})
                self._set(index, sub, self._power_on.get(index, var.default or 0))

    def _remove(self, index: int, sub: int) -> None:
        """The drive without object (index, sub) (a whole object for a plain variable)."""
        dictionary = self.local.object_dictionary
        obj = dictionary[index]
        if hasattr(obj, "subindices") and sub in obj.subindices and len(obj.subindices) > 1:
            del obj[sub]
            self.local.data_store.get(index, {}).pop(sub, None)
            del self._codec[(index, sub)]
            return
        if not hasattr(obj, "subindices") and sub != 0:
            raise KeyError((index, sub))
        del dictionary[index]
        self.local.data_store.pop(index, None)
        for key in [key for key in self._codec if key[0] == index]:
            del self._codec[key]

    def has(self, index: int, sub: int = 0) -> bool:
        return (index, sub) in self._codec

    def get(self, index: int, sub: int = 0) -> int:
        return int.from_bytes(self.local.data_store[index][sub], "little", signed=self._codec[(index, sub)][1])

    def _set(self, index: int, sub: int, value: int) -> None:
        size = self._codec[(index, sub)][0]
        self.local.data_store[index][sub] = (value & ((1 << (8 * size)) - 1)).to_bytes(size, "little")

    @property
    def rated_nm(self) -> float:
        return self.get(co.RATED_TORQUE) / 1000.0

    def joint_torque(self) -> float:
        """The torque this drive puts on its joint now, Nm: its motor's through the gear, while in
        Operation enabled (with 0x6007 = 0 also after NMT took it out of Operational)."""
        if self.state != co.OPERATION_ENABLED:
            return 0.0
        return self.scale.sign * self.torque_permille / 1000.0 * self.rated_nm * self.torque_gain

    def _note(self, kind: str, value: int) -> None:
        """What the drive received, consecutive repeats once (a controlword every SYNC is one entry)."""
        entry = (kind, value)
        if not self.received or self.received[-1] != entry:
            self.received.append(entry)

    def on_sync(self) -> None:
        """A SYNC heard (the emulator's own service): counted in 0x2002."""
        self.record.received["sync"] += 1
        if self.nmt != co.STOPPED and self.has(SYNC_COUNT_INDEX):
            self._set(SYNC_COUNT_INDEX, 0, self.get(SYNC_COUNT_INDEX) + 1)

    # -- NMT ---------------------------------------------------------------------------
    def on_nmt(self, command: int) -> list:
        self.record.received["nmt"] += 1
        self._note("nmt", command)
        self.master_seen_at = None        # the heartbeat consumer starts again with the next heartbeat
        if command == co.NMT_START:
            self.nmt = co.OPERATIONAL
            return []
        if command in (co.NMT_RESET_NODE, co.NMT_RESET_COMMUNICATION):
            # CiA 301: the objects back to their power-on values, all of them or the communication area's
            self._power_on_values(None if command == co.NMT_RESET_NODE else COMMUNICATION_AREA)
            self._sdo_transfer = None
            self.last_controlword = self.get(co.CONTROLWORD) if self.has(co.CONTROLWORD) else 0
            self._torque_off(co.SWITCH_ON_DISABLED)
            self.nmt = co.PRE_OPERATIONAL
            self.master_seen_at = None
            return [co.heartbeat(self.node, co.BOOT_UP)]
        # stopped or pre-operational: the PDOs stop; what the drive does is its 0x6007
        new = co.STOPPED if command == co.NMT_STOP else co.PRE_OPERATIONAL
        changed, self.nmt = new != self.nmt, new
        self.events.append(f"nmt {co.NMT_STATE_NAMES[self.nmt]}")
        if changed:
            self._abort_connection()
        return []

    def _abort_connection(self) -> None:
        """The abort connection option code 0x6007: 0 no action, 1 Fault, 2 / 3 (and others) Switch on
        disabled."""
        option = self.od.get((co.ABORT_CONNECTION_OPTION, 0), [2])[0]
        if option == 0 or self.state == co.FAULT:
            return
        if option == 1:
            self.enter_fault(0)                  # no EMCY: a drive out of Operational may not send one
        else:
            self._torque_off(co.SWITCH_ON_DISABLED)

    # -- SDO server ----------------------------------------------------------------------
    def on_sdo(self, can_id: int, data: bytes) -> list:
        """One SDO request, answered by canopen's SdoServer (expedited and segmented transfers); the
        frames it sends, then those of the download's effect (e.g. an injected fault's EMCY)."""
        self.record.received["sdo"] += 1
        if self.nmt == co.STOPPED:
            return []
        data = bytes(data)
        mux = (int.from_bytes(data[1:3], "little"), data[3]) if len(data) >= 4 else (0, 0)
        if len(data) != 8:
            self._sdo_transfer = None
            return [co.sdo_abort(self.node, *mux, co.ABORT_COMMAND)]
        ccs = data[0] >> 5
        server = self.local.sdo
        if ccs == _CLIENT_ABORT:
            self._sdo_transfer = None
            server.on_request(can_id, data, 0.0)          # recorded (last_received_error), not answered
            return []
        if ccs in (0, 3):                                 # a segment: only within its transfer
            if self._sdo_transfer != ("download" if ccs == 0 else "upload"):
                ongoing, self._sdo_transfer = self._sdo_transfer, None
                where = (server._index, server._subindex) if ongoing else mux
                return [co.sdo_abort(self.node, *where, co.ABORT_COMMAND)]
        elif ccs in (1, 2):                               # initiate: aborts name this request's object
            self._sdo_transfer = None
            server._index, server._subindex = mux
            if ccs == 1:
                try:
                    data = self._download_request(data, *mux)
                except SdoAbortedError as exc:
                    return [co.sdo_abort(self.node, *mux, exc.code)]
        else:                                             # block transfers (not supported), invalid
            self._sdo_transfer = None
            return [co.sdo_abort(self.node, *mux, co.ABORT_COMMAND)]
        self._outbox.frames.clear()
        self._after = []
        server.on_request(can_id, data, 0.0)
        replies, after = list(self._outbox.frames), self._after
        self._outbox.frames.clear()
        self._after = []
        reply = replies[-1][1] if replies else b"\x80"
        if reply[0] >> 5 == 4:                            # aborted
            self._sdo_transfer = None
        elif ccs == 2:
            self._sdo_transfer = None if reply[0] & _EXPEDITED else "upload"
        elif ccs == 1:
            self._sdo_transfer = None if data[0] & _EXPEDITED else "download"
        elif (ccs == 3 and reply[0] & _LAST) or (ccs == 0 and data[0] & _LAST):
            self._sdo_transfer = None
        return replies + after

    def _download_request(self, data: bytes, index: int, sub: int) -> bytes:
        """An initiate download as canopen's server should take it: an expedited one of unindicated
        size writes the object's own size (CiA 301: d holds an unspecified number of bytes); a
        segmented one is refused at once for an object that is missing, read-only or of another
        size, not after its last segment."""
        key = (index, sub)
        if data[0] & _EXPEDITED:
            if not data[0] & _SIZE_INDICATED and key in self._codec and self._codec[key][0] < 4:
                size = self._codec[key][0]
                return bytes((data[0] | _SIZE_INDICATED | (4 - size) << 2,)) + data[1:]
            return data
        var = self.local._find_object(index, sub)         # SdoAbortedError: no such object / sub-index
        if not var.writable:
            raise SdoAbortedError(co.ABORT_READ_ONLY)
        if data[0] & _SIZE_INDICATED and key in self._codec and int.from_bytes(data[4:8], "little") != \
                self._codec[key][0]:
            raise SdoAbortedError(co.ABORT_LENGTH)
        return data

    def _check_write(self, index: int, subindex: int, od, data: bytes) -> None:
        """LocalNode's write callback, before the value is stored: CiA 301's rules for the PDO
        parameters, and the fault codes 0x2000 knows; an SdoAbortedError refuses the download."""
        value = int.from_bytes(data, "little")
        if co.RPDO_MAP <= index < co.RPDO_MAP + 4 or co.TPDO_MAP <= index < co.TPDO_MAP + 4:
            self._check_mapping(index, subindex, value)
        elif (co.RPDO_COMM <= index < co.RPDO_COMM + 4 or co.TPDO_COMM <= index < co.TPDO_COMM + 4) \
                and subindex == 1:
            current = self.get(index, 1)
            if value & (1 << 29) or (not value & co.PDO_COB_INVALID and not current & co.PDO_COB_INVALID
                                     and value & 0x7FF != current & 0x7FF):
                raise SdoAbortedError(co.ABORT_VALUE_RANGE)  # 11-bit only; a valid PDO keeps its CAN-ID
        elif index == INJECT_INDEX and value > len(FAULT_KINDS):
            raise SdoAbortedError(co.ABORT_VALUE_RANGE)

    def _on_stored(self, index: int, sub: int) -> None:
        self._after.extend(self._after_write(index, sub))

    def _after_write(self, index: int, sub: int) -> list:
        """What a stored download does; the frames it sends."""
        if index == co.MODES_OF_OPERATION:
            self._show_mode()
        elif index == co.CONTROLWORD:
            self._note("sdo cw", self.get(index))
            self._apply_controlword(self.get(index))
        elif index == co.INTERPOLATION_PERIOD and sub == 2 and self.interpolation_index is not None:
            self._set(index, 2, self.interpolation_index)     # acknowledged, not taken
        elif index == INJECT_INDEX and self.get(index):
            return self.inject(FAULT_KINDS[self.get(index) - 1], self.get(INJECT_PARAMETER_INDEX) / 1000.0)
        return []

    def _show_mode(self) -> None:
        mode = self.get(co.MODES_OF_OPERATION)
        # only cyclic synchronous torque is implemented; other modes display 0 (none)
        self._set(co.MODES_OF_OPERATION_DISPLAY, 0, mode if mode == co.CYCLIC_SYNC_TORQUE else 0)

    # -- PDOs ------------------------------------------------------------------------------
    def on_rpdo(self, number: int, can_id: int, data: bytes) -> bool:
        """Take an RPDO: latched for the next SYNC (transmission type 0..240), or actuated
        at once (254, 255); False if it does not fit its mapping.  One that asks for torque while
        the drive is not in Operation enabled is counted in ``record.torque_while_disabled``."""
        self.record.received["rpdo"] += 1
        if self.nmt != co.OPERATIONAL or not self._pdo_valid(co.RPDO_COMM + number):
            return False
        values = self._unpack(co.RPDO_MAP + number, bytes(data))
        if values is None:
            return False
        torque = values.get((co.TARGET_TORQUE, 0))
        if torque is not None and self.state != co.OPERATION_ENABLED and any(torque):
            self.record.torque_while_disabled += 1
        cw = values.get((co.CONTROLWORD, 0))
        self._note("cw", self.get(co.CONTROLWORD) if cw is None else int.from_bytes(cw, "little"))
        self.latched = values
        if self.get(co.RPDO_COMM + number, 2) >= 254:
            self._apply_latched()
        return True

    def acts_on_arrival(self) -> bool:
        return self.get(co.RPDO_COMM, 2) >= 254

    def sample(self, q: float) -> None:
        """Take the joint's state at this SYNC into 0x6041/0x6064/0x606C/0x6077."""
        self._q = q
        counts = self.scale.counts(q)
        prev = counts if self.prev_counts is None else self.prev_counts
        self.prev_counts = counts
        self._set(co.POSITION_ACTUAL, 0, _i32(counts))
        self._velocity_counts = counts - prev
        self._set(co.TORQUE_ACTUAL, 0, self.torque_permille if self.joint_torque() != 0.0 else 0)
        self._set(co.STATUSWORD, 0, co.STATUSWORD_OF[self.state])

    def set_velocity(self, period: float) -> None:
        units = self._velocity_counts / period * self.scale.velocity_per_rad_s * TWO_PI / self.scale.cpr
        self._set(co.VELOCITY_ACTUAL, 0, _i32(round(units)))

    def tpdos(self) -> list:
        """The synchronous TPDOs of this SYNC, from their mappings; with a ``jump`` pending, the
        position in them is off by that much this once (0x6064 keeps the true one)."""
        if self.nmt != co.OPERATIONAL:
            return []
        if not self.jump:
            return self._tpdo_frames()
        true, offset, self.jump = self.get(co.POSITION_ACTUAL), self.jump, 0.0
        self._set(co.POSITION_ACTUAL, 0, _i32(self.scale.counts(self._q + offset)))
        try:
            return self._tpdo_frames()
        finally:
            self._set(co.POSITION_ACTUAL, 0, true)

    def _tpdo_frames(self) -> list:
        out = []
        for i in range(4):
            cob = self.get(co.TPDO_COMM + i, 1)
            if cob & co.PDO_COB_INVALID or not 1 <= self.get(co.TPDO_COMM + i, 2) <= 240:
                continue
            data = self._pack(co.TPDO_MAP + i)
            out.append((cob & 0x7FF, data.ljust(8, b"\0") if self.pad_tpdos else data))
        return out

    def actuate(self) -> list:
        """At SYNC, after sampling: apply the latched RPDO, or count a missing one."""
        if self.nmt != co.OPERATIONAL:
            return []
        if self.latched is None and not self.commanded:
            self.syncs_without_command += 1
            if self.syncs_without_command == self.timeout_syncs and self.state == co.OPERATION_ENABLED:
                self.torque_permille = 0
                self.events.append("command timeout: torque zero")
                return [co.emcy(self.node, co.EMCY_PDO_TIMEOUT)]
            return []
        self.commanded = False
        self.syncs_without_command = 0
        if self.latched is not None:
            self._apply_latched()
        self.commanded = False
        return []

    def _apply_latched(self) -> None:
        """The latched RPDO's objects into the dictionary; the controlword to the power state machine,
        the target torque (clamped to 0x6072) to the motor."""
        values, self.latched = self.latched, None
        self.commanded = True
        store = self.local.data_store
        for (index, sub), raw in values.items():
            store[index][sub] = raw
        if (co.MODES_OF_OPERATION, 0) in values:
            self._show_mode()
        self._apply_controlword(self.get(co.CONTROLWORD))
        torque = self.get(co.TARGET_TORQUE)
        # a drive without 0x6072 (missing_objects) is limited by the int16 range alone
        limit = self.get(co.MAX_TORQUE) if self.has(co.MAX_TORQUE) else co.INT16_MAX
        self.torque_permille = min(max(torque, -limit), limit) if self.state == co.OPERATION_ENABLED else 0

    # -- CiA 402 power state machine ---------------------------------------------------------
    def _apply_controlword(self, cw: int) -> None:
        rising_reset = cw & 0x80 and not self.last_controlword & 0x80
        self.last_controlword = cw
        s = self.state
        if s in (co.FAULT, co.FAULT_REACTION_ACTIVE):
            if rising_reset:
                self._set(co.ERROR_CODE, 0, 0)
                self._set(co.ERROR_REGISTER, 0, 0)
                self.state = co.SWITCH_ON_DISABLED
                self.events.append("fault reset")
            return
        if cw & 0x82 == 0x00:                                  # disable voltage
            new = co.SWITCH_ON_DISABLED
        elif cw & 0x86 == 0x02:                                # quick stop: torque off, then disabled
            new = co.SWITCH_ON_DISABLED if s in (co.OPERATION_ENABLED, co.QUICK_STOP_ACTIVE) else s
            if s == co.OPERATION_ENABLED:
                self.events.append("quick stop")
        elif cw & 0x87 == 0x06:                                # shutdown
            new = co.READY_TO_SWITCH_ON
        elif cw & 0x8F == 0x07:                                # switch on / disable operation
            new = co.SWITCHED_ON if s in (co.READY_TO_SWITCH_ON, co.SWITCHED_ON, co.OPERATION_ENABLED) else s
        elif cw & 0x8F == 0x0F:                                # enable operation
            ok = self.get(co.MODES_OF_OPERATION_DISPLAY) == co.CYCLIC_SYNC_TORQUE and not self.enable_refused
            new = co.OPERATION_ENABLED if ok and s in (co.READY_TO_SWITCH_ON, co.SWITCHED_ON,
                                                        co.OPERATION_ENABLED) else s
        else:
            new = s
        if new != s:
            self.events.append(f"{s} -> {new}")
        if new != co.OPERATION_ENABLED:
            self.torque_permille = 0
        self.state = new
        self._set(co.STATUSWORD, 0, co.STATUSWORD_OF[new])

    def enter_fault(self, code: int) -> list:
        self._torque_off(co.FAULT)
        self._set(co.ERROR_CODE, 0, code)
        self._set(co.ERROR_REGISTER, 0, 0x01)
        self.events.append(f"fault 0x{code:04X}")
        return [co.emcy(self.node, code)] if code else []      # code 0: a drive that tells only by its statusword

    def _torque_off(self, state: str) -> None:
        self.torque_permille = 0
        self.latched = None
        self.state = state
        self._set(co.STATUSWORD, 0, co.STATUSWORD_OF[state])

    # -- heartbeat -------------------------------------------------------------------------
    def on_master_heartbeat(self, now: float) -> None:
        self.record.received["heartbeat"] += 1
        self.master_seen_at = now

    def check_master(self, now: float) -> list:
        """Heartbeat consumer 0x1016:1: the master's heartbeat must keep coming once it has started."""
        entry = self.get(co.CONSUMER_HEARTBEAT, 1)
        ms = entry & 0xFFFF
        if ms == 0 or self.master_seen_at is None or self.nmt != co.OPERATIONAL:
            return []
        if now - self.master_seen_at > ms / 1000.0 and self.state != co.FAULT:
            self.master_seen_at = None
            return self.enter_fault(co.EMCY_HEARTBEAT)
        return []

    def master_node(self) -> int:
        return (self.get(co.CONSUMER_HEARTBEAT, 1) >> 16) & 0x7F

    # -- bus-off ----------------------------------------------------------------------------
    def rejoin_after_bus_off(self) -> list:
        """Back on the bus after bus-off (module doc): communication reset (0x1000-0x1FFF to their
        power-on values, then the error register 0x1001 showing a communication error), Pre-operational,
        the power state left as it is (Fault: only a fault reset leaves it), 0x603F = 0x8140.  The
        frames: boot-up, then EMCY 0x8140 "recovered from bus-off"."""
        self._power_on_values(COMMUNICATION_AREA)
        self._sdo_transfer = None
        self.latched = None
        self.nmt = co.PRE_OPERATIONAL
        self.master_seen_at = None
        register = ERROR_REGISTER_COMMUNICATION | (0x01 if self.state == co.FAULT else 0)   # bit 0: generic
        for index, value in ((co.ERROR_REGISTER, register), (co.ERROR_CODE, EMCY_BUS_OFF_RECOVERED)):
            if self.has(index):
                self._set(index, 0, value)
        self.events.append("recovered from bus-off")
        return [co.heartbeat(self.node, co.BOOT_UP), co.emcy(self.node, EMCY_BUS_OFF_RECOVERED, register)]

    # -- faults on command ----------------------------------------------------------------
    def inject(self, kind: str, parameter_s: float = 0.0) -> list:
        """Faults that are the drive's own (the emulator handles the bus-level ones)."""
        self.events.append(f"inject {kind}")
        if kind == "stop_heartbeat":
            self.heartbeat_on = False
        elif kind == "emcy":
            return [co.emcy(self.node, co.EMCY_GENERIC)]
        elif kind == "fault":
            return self.enter_fault(co.EMCY_OVERCURRENT)
        elif kind == "refuse_enable":
            self.enable_refused = True
            if self.state == co.OPERATION_ENABLED:
                self._apply_controlword(co.CW_SWITCH_ON)       # the drive function goes off: Switched on
        elif kind == "leave_operational":
            self.nmt = co.PRE_OPERATIONAL
            self._torque_off(co.SWITCH_ON_DISABLED)
            return [co.heartbeat(self.node, co.PRE_OPERATIONAL)]
        elif kind == "jump":
            self.jump = parameter_s or JUMP         # over SDO 0x2001 is mrad here, so parameter_s is rad
        else:
            self.pending_bus_fault = (kind, parameter_s)
        return []

    # -- PDO mapping --------------------------------------------------------------------
    def _check_mapping(self, index: int, sub: int, value: int) -> None:
        """CiA 301's procedure for a mapping: the PDO invalid (COB-ID bit 31) throughout, sub 0 at 0
        while the entries change, then sub 0 = the number of entries, each an object that exists, may
        be mapped (PDOMapping in the EDS) with its own length, 64 bits in all at most."""
        rpdo = index < co.TPDO_MAP
        comm = (co.RPDO_COMM if rpdo else co.TPDO_COMM) + (index & 3)
        if not self.get(comm, 1) & co.PDO_COB_INVALID:
            raise SdoAbortedError(co.ABORT_UNSUPPORTED_ACCESS)
        if sub == 0:
            if value > 8:
                raise SdoAbortedError(ABORT_PDO_LENGTH)
            bits = 0
            for s in range(1, value + 1):
                entry = self.get(index, s)
                if not self._mappable(entry, rpdo):
                    raise SdoAbortedError(ABORT_NOT_MAPPABLE)
                bits += entry & 0xFF
            if bits > 64:
                raise SdoAbortedError(ABORT_PDO_LENGTH)
            return
        if self.get(index, 0) != 0:
            raise SdoAbortedError(co.ABORT_UNSUPPORTED_ACCESS)
        if value and not self._mappable(value, rpdo):
            raise SdoAbortedError(ABORT_NOT_MAPPABLE)

    def _mappable(self, entry: int, rpdo: bool) -> bool:
        key, bits = (entry >> 16, (entry >> 8) & 0xFF), entry & 0xFF
        if key not in self._codec:
            return False
        size, _, var = self._codec[key]
        return var.pdo_mappable and bits == 8 * size and (var.writable if rpdo else var.readable)

    def _pdo_valid(self, comm_index: int) -> bool:
        return not self.get(comm_index, 1) & co.PDO_COB_INVALID

    def _mapping(self, map_index: int) -> list[tuple[int, int, int]]:
        n = min(self.get(map_index, 0), 8)
        out = []
        for sub in range(1, n + 1):
            e = self.get(map_index, sub)
            out.append((e >> 16, (e >> 8) & 0xFF, e & 0xFF))
        return out

    def _pack(self, map_index: int) -> bytes:
        """A TPDO: the mapped objects' bytes as they are in the dictionary, in mapping order."""
        store = self.local.data_store
        raw = b"".join(store.get(index, {}).get(sub, bytes(bits // 8))[:bits // 8]
                       for index, sub, bits in self._mapping(map_index))
        return raw[:8]

    def _unpack(self, map_index: int, data: bytes) -> dict | None:
        """An RPDO's bytes cut into its mapped objects ((index, sub) -> raw); None if its length
        is not the mapping's."""
        mapping = self._mapping(map_index)
        if sum(bits // 8 for _, _, bits in mapping) != len(data):
            return None
        values, at = {}, 0
        for index, sub, bits in mapping:
            n = bits // 8
            if (index, sub) in self._codec:
                values[(index, sub)] = data[at:at + n]
            at += n
        return values


def _i32(value: int) -> int:
    return min(max(value, -(1 << 31)), (1 << 31) - 1)


# ====================================================================== the emulator
class DriveEmulator(BusEmulator):
    """The drives of ``drive_options.nodes`` on ``bus``, moving ``robot`` (see module doc).

    ``drive_options`` is the run's ``can_servo`` driver section
    (:class:`rtctl.drivers.can.cia402.master.CanServoOptions`: nodes, units, bus), ``options``
    the run's ``emulator`` section; ``bus`` is an open python-can bus, or None to open one from
    ``drive_options.bus``.
    """

    thread_name = "cia402-emulator"
    Options = EmulatorOptions
    protocol, fault_kinds, Fault = "cia402", FAULT_KINDS, InjectedFault

    def __init__(self, robot: Robot, period: float, drive_options, options: EmulatorOptions = EmulatorOptions(),
                 bus: can.BusABC | None = None):
        n = robot.n_joints
        self.robot, self.period, self.drive_options, self.options = robot, period, drive_options, options
        ratio, efficiency = gears(options.gear_ratio, options.gear_efficiency, n, "emulator")
        gain = ratio * efficiency
        rated = options.rated_torque or tuple(float(v) for v in robot.torque_limits() / gain)
        if len(rated) != n:
            raise ConfigError(f"emulator.rated_torque: {len(rated)} values for {n} joints")
        if max(rated) * 1000.0 > 0xFFFF_FFFF:
            raise ConfigError(f"emulator.rated_torque: {max(rated):g} Nm does not fit 0x6076 (UNSIGNED32 mNm)")
        timeout_syncs = max(1, int(math.ceil(options.command_timeout / period - 1e-9)))
        scales = joint_scales(robot, drive_options)
        self.drives = [Cia402Drive(node, scale, rated[i], options.max_torque_permille, timeout_syncs,
                                   float(gain[i]), options.abort_connection_option, options.pad_tpdos,
                                   options.missing_objects, options.interpolation_index)
                       for i, (node, scale) in enumerate(zip(drive_options.nodes, scales))]
        self.by_node = {d.node: d for d in self.drives}
        self.torque_limit = robot.torque_limits()
        self.q = np.zeros(n)                          # the plant's exact state after the last step
        self.dq = np.zeros(n)
        self.tau_start = np.zeros(n)                  # joint torques at the start of the period, Nm
        self.tau_end = np.zeros(n)
        self._switch = [0] * n                        # substep at which a torque acted on arrival
        self._substep_tau = np.zeros(n)
        self._sync_at = 0.0
        super().__init__(robot, period, options.substeps, options.initial_q, drive_options.bus, bus)
        self.runs = 0                                 # runs ended (every drive NMT-stopped)
        self._schedule = sorted(options.faults, key=lambda f: f.at)
        check_fault_joints(options.faults, n)
        self._drop_until: dict[int, float] = {}      # node -> step time until which its TPDOs are dropped
        self._short_until: dict[int, float] = {}     # node -> step time until which its TPDOs are 2 bytes short
        self._delay: dict[int, tuple[float, float]] = {}   # node -> (s added before its TPDOs, step time until)
        self._late: list[tuple[float, int, list]] = []      # (monotonic time due, node, TPDOs) held back
        self._silent: set[int] = set()               # nodes gone bus-off
        self._rejoin_at: dict[int, float] = {}       # node gone bus-off -> monotonic time it comes back
        self._next_heartbeat: dict[int, float] = {}
        self._boot()

    def _boot(self) -> None:
        for d in self.drives:
            self._send(d.node, [co.heartbeat(d.node, co.BOOT_UP)])

    # -- running -------------------------------------------------------------------
    def describe(self) -> str:
        bus = self.drive_options.bus
        return (f"{len(self.drives)} CiA 402 drives (nodes {', '.join(str(d.node) for d in self.drives)}) "
                f"on {bus.get('interface')} {bus.get('channel') or ''}")

    def drive_records(self) -> list:
        return [(d.node, d.record) for d in self.drives]

    def drive_extra(self, joint: int) -> dict:
        d = self.drives[joint - 1]
        return {"nmt": co.NMT_STATE_NAMES.get(d.nmt, str(d.nmt)), "bus_off": d.node in self._silent}

    def received_kinds(self) -> dict[int, str]:
        """The master's frames, by the names its counters give them (rtctl.drivers.can.cia402.master):
        NMT, SYNC, the master's heartbeat, and per drive its RPDOs and SDO requests."""
        kinds = {co.NMT_ID: "nmt", co.SYNC_ID: "sync",
                 co.HEARTBEAT_BASE + self.drive_options.master_node: "heartbeat"}
        for d in self.drives:
            kinds.update({base + d.node: f"rpdo{k + 1}" for k, base in enumerate(co.RPDO_BASE)})
            kinds[co.SDO_RX_BASE + d.node] = "sdo"
        return kinds

    # -- frames ------------------------------------------------------------------------
    def on_frame(self, msg: can.Message, now: float) -> None:
        """One received base data frame; never raises for a frame's content."""
        fn, node = co.function_of(msg.arbitration_id)
        data = bytes(msg.data)
        try:
            self._dispatch(fn, node, msg.arbitration_id, data, now)
        except co.FrameError:
            self.counters["malformed"] += 1

    def _dispatch(self, fn: str, node: int, can_id: int, data: bytes, now: float) -> None:
        drive = self.by_node.get(node)
        if node in self._silent and fn not in ("sync", "nmt"):
            return                                   # a bus-off drive hears nothing either
        if fn == "sync":
            self.counters["sync"] += 1
            for d in self.drives:
                if d.node not in self._silent:
                    d.on_sync()
            self._on_sync(now)
        elif fn == "nmt":
            command, target = co.parse_nmt(can_id, data)
            for d in self.drives:
                if target in (0, d.node) and command in (co.NMT_RESET_NODE, co.NMT_RESET_COMMUNICATION):
                    self._silent.discard(d.node)     # a reset brings a bus-off drive back
                    self._rejoin_at.pop(d.node, None)
                if target in (0, d.node) and d.node not in self._silent:
                    self._send(d.node, d.on_nmt(command))
            if self.steps and all(d.nmt == co.STOPPED or d.node in self._silent for d in self.drives):
                self._reset_arm()
        elif fn == "sdo_rx" and drive is not None:
            self._send(node, drive.on_sdo(can_id, data))
            self._take_bus_fault(drive)
        elif fn.startswith("rpdo") and drive is not None:
            if not drive.on_rpdo(int(fn[4]) - 1, can_id, data):
                self.counters["bad_rpdo"] += 1
            elif drive.acts_on_arrival():
                self._on_rpdo_arrival(self.drives.index(drive), now)
        elif fn == "heartbeat" and any(d.master_node() == node for d in self.drives):
            co.parse_heartbeat(can_id, data)
            for d in self.drives:
                if d.master_node() == node:
                    d.on_master_heartbeat(now)
        elif drive is not None and fn in ("tpdo1", "tpdo2", "tpdo3", "tpdo4", "emcy", "sdo_tx", "heartbeat"):
            self.counters["own"] += 1            # our own frames, echoed by udp_multicast
        else:
            self.counters["unknown"] += 1

    def _on_sync(self, now: float) -> None:
        """Step the plant, sample, send TPDOs, actuate the latched RPDOs."""
        if not any(d.nmt == co.OPERATIONAL for d in self.drives):
            return
        self._run_schedule()
        for i, d in enumerate(self.drives):
            self.tau_end[i] = d.joint_torque()
        if self.steps == 0:
            self.arm.state(self.q, self.dq)          # the first SYNC samples the initial state
        else:
            self._step_arm()
        self.steps += 1
        self._sync_at = now
        t_step = self.steps * self.period
        for i, d in enumerate(self.drives):
            d.sample(float(self.q[i]))
            d.set_velocity(self.period)
        for d in self.drives:
            if self._drop_until.get(d.node, -1.0) >= t_step:
                self.counters["dropped"] += 1
                continue
            frames = d.tpdos()
            if self._short_until.get(d.node, -1.0) >= t_step:
                frames = [(cob_id, data[:-2]) for cob_id, data in frames]
            delay, until = self._delay.get(d.node, (0.0, -1.0))
            if until >= t_step:                          # late on the bus: sent by periodic() when due,
                self._late.append((now + delay, d.node, frames))   # the drive answering SYNCs meanwhile
            else:
                self._send(d.node, frames)
        for i, d in enumerate(self.drives):
            self._send(d.node, d.actuate())
            self.tau_start[i] = d.joint_torque()
            self._switch[i] = 0

    def _step_arm(self) -> None:
        """One SYNC period, substep by substep: joint i feels ``tau_start[i]`` for its first
        ``_switch[i]`` substeps and ``tau_end[i]`` for the rest (a command acted on arrival,
        part-way through the period), each clamped to the drive's torque limit."""
        tau, limit = self._substep_tau, self.torque_limit
        for s in range(self.options.substeps):
            for i in range(tau.shape[0]):
                t = self.tau_start[i] if s < self._switch[i] else self.tau_end[i]
                tau[i] = min(max(t, -limit[i]), limit[i])
            self.arm.advance(tau, self.arm.substep)
        self.arm.state(self.q, self.dq)

    def _on_rpdo_arrival(self, i: int, now: float) -> None:
        """A command acted on arrival: it takes over ``command_latency`` into the current period."""
        emu = self.options
        self._switch[i] = min(emu.substeps, int(round(emu.command_latency / (self.period / emu.substeps))))

    def _reset_arm(self) -> None:
        """Every drive NMT-stopped (or bus-off): the run is over.  The arm goes back to its initial
        state and the fault schedule starts again, so that runs against one emulator start alike."""
        self.runs += 1
        self.restart_arm()
        self.steps = 0
        self.tau_start[:] = 0.0
        self.tau_end[:] = 0.0
        self._schedule = sorted(self.options.faults, key=lambda f: f.at)
        self._drop_until.clear()
        self._short_until.clear()
        self._delay.clear()
        self._late.clear()
        for d in self.drives:
            d.prev_counts = None
            d.heartbeat_on = True
            d.enable_refused = False

    def periodic(self, now: float) -> None:
        """Heartbeats produced and consumed, and drives back from bus-off, on the wall clock."""
        if self._rejoin_at:
            self._rejoin_due(now)
        while self._late and self._late[0][0] <= now:
            _, node, frames = self._late.pop(0)
            self._send(node, frames)
        for d in self.drives:
            self._send(d.node, d.check_master(now))
            ms = d.get(co.PRODUCER_HEARTBEAT)
            if ms == 0 or not d.heartbeat_on:
                continue
            due = self._next_heartbeat.get(d.node, 0.0)
            if now >= due:
                self._send(d.node, [co.heartbeat(d.node, d.nmt)])
                self._next_heartbeat[d.node] = max(due + ms / 1000.0, now)

    def _rejoin_due(self, now: float) -> None:
        """Each drive whose time off the bus is over rejoins it (module doc)."""
        for node in [n for n, at in self._rejoin_at.items() if now >= at]:
            del self._rejoin_at[node]
            self._silent.discard(node)
            self._send(node, self.by_node[node].rejoin_after_bus_off())

    def _send(self, node: int, frames: list) -> None:
        if node in self._silent:
            return
        sent = self.by_node[node].record.sent
        for cob_id, data in frames:
            try:
                self.bus.send(can.Message(arbitration_id=cob_id, data=data, is_extended_id=False))
                self.counters["sent"] += 1
                sent[_SENT_KIND.get(cob_id & 0x780, "other")] += 1
            except can.CanError:
                self.counters["send_error"] += 1

    # -- faults ------------------------------------------------------------------------
    def inject(self, kind: str, joint: int = 1, duration: float = 0.0, delay: float = 0.0,
               code: int = co.EMCY_GENERIC, offset: float = JUMP) -> None:
        """Inject a fault now on the drive of ``joint`` (from 1); thread-safe."""
        if kind not in FAULT_KINDS:
            raise ValueError(f"unknown fault {kind!r}; known: {', '.join(FAULT_KINDS)}")
        self.inject_fault(InjectedFault(kind, joint, 0.0, duration, delay, code, offset))

    def _inject(self, f: InjectedFault) -> None:
        d = self.drives[f.joint - 1]
        t_step = self.steps * self.period
        if f.kind in ("drop_tpdo", "short_tpdo"):
            until = self._drop_until if f.kind == "drop_tpdo" else self._short_until
            until[d.node] = t_step + f.duration if f.duration > 0 else math.inf
        elif f.kind == "delay_tpdo":
            self._delay[d.node] = (f.delay, t_step + f.duration if f.duration > 0 else math.inf)
        elif f.kind == "bus_off":
            self.bus.send(can.Message(arbitration_id=co.CAN_ERR_BUSOFF, is_error_frame=True, dlc=8,
                                      data=bytes(8), is_extended_id=False))
            self._silent.add(d.node)
            self._rejoin_at[d.node] = time.monotonic() + (f.duration or BUS_OFF_RESTART)
            d.enter_fault(EMCY_COMMUNICATION)       # its EMCY cannot leave: the drive is off the bus
            d.events.append("bus-off")
        elif f.kind in ("emcy", "fault"):
            frames = [co.emcy(d.node, f.code)] if f.kind == "emcy" else d.enter_fault(f.code)
            d.events.append(f"inject {f.kind}")
            self._send(d.node, frames)
        else:
            self._send(d.node, d.inject(f.kind, f.offset if f.kind == "jump" else 0.0))

    def _take_bus_fault(self, drive: Cia402Drive) -> None:
        """A fault commanded over SDO that the emulator, not the drive, carries out."""
        pending = drive.pending_bus_fault
        if pending:
            drive.pending_bus_fault = None
            kind, parameter = pending
            if kind in FAULT_KINDS:
                joint = self.drives.index(drive) + 1
                self._inject(InjectedFault(kind, joint, 0.0,
                                           duration=parameter if kind in ("drop_tpdo", "short_tpdo", "bus_off")
                                           else 0.0,
                                           delay=parameter if kind == "delay_tpdo" else 0.0))

    def _run_schedule(self) -> None:
        t_step = self.steps * self.period
        while self._schedule and self._schedule[0].at <= t_step + 1e-12:
            self._inject(self._schedule.pop(0))


def inject_over_can(bus: can.BusABC, node: int, kind: str, parameter_s: float = 0.0) -> None:
    """Command a fault on an emulated drive in another process: SDO downloads to
    0x2001 (parameter, ms; for jump mrad) and 0x2000 (fault code).  ``parameter_s`` is s (for
    jump rad, >= 0).  The replies are not awaited."""
    for cob_id, data in (co.sdo_download(node, INJECT_PARAMETER_INDEX, 0, int(parameter_s * 1000), 4),
                         co.sdo_download(node, INJECT_INDEX, 0, FAULT_CODES[kind], 1)):
        bus.send(can.Message(arbitration_id=cob_id, data=data, is_extended_id=False))
        time.sleep(0.002)

