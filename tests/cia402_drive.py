"""An independent CiA 402 servo drive for the tests, written from CiA 301 and CiA 402.

It shares no code with rtctl's master (``rtctl.drivers.can``) or its emulator
(``rtctl.emulators``): every constant, frame layout and rule here was written
from the standards, so that the master is not tested only against code
written beside it.  The arm is the pymunk physics of the direct backend
(:class:`rtctl.drivers.sim.pymunk_arm.PymunkArm`), stepped here once per SYNC.

What one drive (:class:`Cia402Servo`) implements:

- CiA 301 NMT: boot-up message, Pre-operational, Operational, Stopped, reset
  node (the whole dictionary back to its power-on values) and reset
  communication (0x1000-0x1FFF only); SDO, SYNC, EMCY and PDOs are served
  only in the states the standard allows (nothing but NMT and heartbeat in
  Stopped, no PDOs in Pre-operational).
- An SDO server: expedited and segmented download (size indicated or not),
  expedited and segmented upload (``segmented_uploads`` makes every upload
  segmented, which the standard leaves to the server), client aborts, toggle
  checks, and the abort codes of CiA 301 (object / sub-index does not exist,
  read-only, length too high / too low, value range, mapping errors,
  unsupported access).  Block transfers are answered with "command specifier
  not valid" (0x05040001), which the standard allows a server to do.
- SYNC (COB-ID 0x1005, with or without counter), four RPDOs and four TPDOs
  (0x1400-0x1403 / 0x1600-0x1603 / 0x1800-0x1803 / 0x1A00-0x1A03) with
  dynamic mapping under CiA 301's rules: a mapping is written while its PDO is
  invalid (COB-ID bit 31) and its sub 0 is 0, each entry names an existing
  mappable object with its exact length, sub 0 checks the total against 64
  bits; the COB-ID of a valid PDO changes only through invalid; restricted
  CAN-IDs and 29-bit ids are refused.  TPDO transmission types 0 (acyclic
  synchronous), 1-240 (every n-th SYNC) and 254/255 (on change, checked each
  SYNC, plus the event timer); RPDO types 0-240 (actuated at the next SYNC)
  and 254/255 (at once).  An RPDO shorter than its mapping is not processed
  (EMCY 0x8210), a longer one is processed on its mapped bytes (EMCY 0x8220).
  The power-on mappings are CiA 402-like and differ from the master's
  (TPDO3 = position, statusword; TPDO4 = torque, velocity; all PDOs valid):
  a master that does not remap gets other frames.
- Heartbeat producer 0x1017 and consumer 0x1016 (monitoring starts with the
  first heartbeat of the watched node; a time-out is EMCY 0x8130, then
  0x1029:1's communication-error behaviour, then 0x6007's abort connection
  option); EMCY producer 0x1014 with the error register 0x1001 and the
  pre-defined error field 0x1003 (EMCY 0x0000 when an error goes away).
- CiA 402: the power state machine of controlword 0x6040 / statusword 0x6041
  with every transition (0-16), quick stop active under quick stop option code
  0x605A, fault reaction active under fault reaction option code 0x605E,
  fault reset on the rising edge of bit 7; modes 0x6060 / 0x6061 (cyclic
  synchronous torque = 10 only, 0x6502); target torque 0x6071, max torque
  0x6072 (enforced; writes above the drive's own ceiling are clamped to it, as
  drives that cap it at their peak torque do: the read-back tells), torque
  demand 0x6074, rated torque 0x6076 (mNm), torque actual 0x6077, position
  actual 0x6064, velocity actual 0x606C, error code 0x603F, torque slope
  0x6087, the cycle period 0x1006 and the interpolation time period 0x60C2
  (stored and checked, see below).  Statusword bits beyond the state: 4
  voltage enabled (main power), 7 warning (an informational error active or
  main power off), 9 remote, 11 internal limit active (0x6072 cut the target),
  12 the drive follows the target (CST in Operation enabled).

Choices where the standards allow several (each a documented one):

- quick stop (0x605A): 0 disables at once; 1 and 2 take the torque to zero
  along the torque slope 0x6087 (per mille per second, 0: at once) and then go
  to Switch on disabled; 3 and 4 cut the torque at once, then Switch on
  disabled; 5-8 do the same and stay in Quick stop active, from which Enable
  operation returns (transition 16).  In torque mode a "slow down ramp" is a
  torque ramp here, not a velocity-controlled stop.
- fault reaction (0x605E): 0 torque off and Fault at once; 1, 2 the torque
  ramp of 0x6087 in Fault reaction active, then Fault.
- abort connection (0x6007, on a heartbeat consumer time-out only): 0 no
  action, 1 fault, 2 disable voltage, 3 quick stop, acted on in Ready to
  switch on, Switched on, Operation enabled and Quick stop active.  NMT
  Stopped or Pre-operational is not an abort connection: the drive keeps its
  power state and its last target, as the standard allows (so a master that
  only sends NMT stop leaves a drive with 0x6007 = 0 in Operation enabled).
- without main power (``main_power=False``) Switch on is not executed: the
  drive stays in Ready to switch on with bit 4 clear and the warning bit set.
- velocity actual: the backward difference of the position actual over the
  SYNC period, in counts per second (the direct plant's numerical
  differentiation); 0x1006 and 0x60C2 are stored and compared with the SYNC
  period the drive is given (``cycle_ok``), they do not change the physics.
- an RPDO that acts on arrival acts from the SYNC it answers: the simulated
  clock has no real time between SYNCs.

Time: the arm moves only on SYNC (one period of the loop per SYNC, from the
second SYNC on), so a run on the simulated clock is reproducible; scheduled
errors (``Scheduled``) count in SYNC periods too.  Heartbeats, the heartbeat
consumer and TPDO event timers use the wall clock.

Oddities, per drive (:class:`DriveSpec`): TPDOs padded to 8 bytes, a gear
(``gear_ratio``, ``gear_efficiency``: joint torque = ratio * efficiency *
motor torque, 0x6071 / 0x6076 / 0x6072 being the motor's), a low rated torque,
a 0x6072 below the robot's limit, informational EMCY at a given time while
staying Operation enabled, no main power, segmented uploads.
"""
from __future__ import annotations

import math
import threading
import time
from dataclasses import dataclass

import can
import numpy as np

from rtctl.drivers.sim.pymunk_arm import PymunkArm, PymunkPlantOptions

TWO_PI = 2.0 * math.pi

# =============================================================================== CiA 301
NMT_COB = 0x000
SYNC_COB = 0x080                      # 0x1005's default
EMCY_BASE, HEARTBEAT_BASE, SDO_RX_BASE, SDO_TX_BASE = 0x080, 0x700, 0x600, 0x580
TPDO_BASES = (0x180, 0x280, 0x380, 0x480)
RPDO_BASES = (0x200, 0x300, 0x400, 0x500)
COB_INVALID, COB_NO_RTR, COB_29BIT = 1 << 31, 1 << 30, 1 << 29

# NMT commands (command specifier) and states (as a heartbeat reports them)
NMT_START, NMT_STOP, NMT_PRE_OPERATIONAL, NMT_RESET_NODE, NMT_RESET_COMMUNICATION = 0x01, 0x02, 0x80, 0x81, 0x82
BOOT_UP, STOPPED, OPERATIONAL, PRE_OPERATIONAL = 0x00, 0x04, 0x05, 0x7F

# data types (CiA 301 static data types)
BOOLEAN, INTEGER8, INTEGER16, INTEGER32 = 0x01, 0x02, 0x03, 0x04
UNSIGNED8, UNSIGNED16, UNSIGNED32, VISIBLE_STRING = 0x05, 0x06, 0x07, 0x09
SIZE = {BOOLEAN: 1, INTEGER8: 1, INTEGER16: 2, INTEGER32: 4, UNSIGNED8: 1, UNSIGNED16: 2, UNSIGNED32: 4}
SIGNED = {INTEGER8, INTEGER16, INTEGER32}
DUMMY_TYPES = {INTEGER8: 8, INTEGER16: 16, INTEGER32: 32, UNSIGNED8: 8, UNSIGNED16: 16, UNSIGNED32: 32}

# SDO abort codes
ABORT_TOGGLE = 0x0503_0000
ABORT_COMMAND = 0x0504_0001
ABORT_UNSUPPORTED_ACCESS = 0x0601_0000
ABORT_WRITE_ONLY = 0x0601_0001
ABORT_READ_ONLY = 0x0601_0002
ABORT_NO_OBJECT = 0x0602_0000
ABORT_NOT_MAPPABLE = 0x0604_0041
ABORT_PDO_LENGTH = 0x0604_0042
ABORT_INCOMPATIBLE = 0x0604_0043
ABORT_LENGTH = 0x0607_0010
ABORT_LENGTH_HIGH = 0x0607_0012
ABORT_LENGTH_LOW = 0x0607_0013
ABORT_NO_SUBINDEX = 0x0609_0011
ABORT_VALUE = 0x0609_0030
ABORT_VALUE_HIGH = 0x0609_0031
ABORT_VALUE_LOW = 0x0609_0032

# EMCY error codes (CiA 301 and CiA 402)
ERROR_RESET = 0x0000
ERROR_GENERIC = 0x1000
ERROR_OVERCURRENT = 0x2310
ERROR_CAN_PASSIVE = 0x8120
ERROR_HEARTBEAT = 0x8130
ERROR_PDO_LENGTH = 0x8210
ERROR_PDO_TOO_LONG = 0x8220
ERROR_SYNC_LENGTH = 0x8240
# error register 0x1001 bits by the error code's class
REGISTER_GENERIC, REGISTER_CURRENT, REGISTER_VOLTAGE, REGISTER_TEMPERATURE = 0x01, 0x02, 0x04, 0x08
REGISTER_COMMUNICATION, REGISTER_PROFILE = 0x10, 0x20

# CiA 301 restricted CAN-IDs: no PDO may use them
RESTRICTED_IDS = ((0x000, 0x000), (0x001, 0x07F), (0x101, 0x180), (0x581, 0x5FF), (0x601, 0x67F),
                  (0x6E0, 0x6FF), (0x701, 0x77F), (0x780, 0x7FF))

# =============================================================================== CiA 402
NOT_READY = "not ready to switch on"
SWITCH_ON_DISABLED = "switch on disabled"
READY_TO_SWITCH_ON = "ready to switch on"
SWITCHED_ON = "switched on"
OPERATION_ENABLED = "operation enabled"
QUICK_STOP_ACTIVE = "quick stop active"
FAULT_REACTION_ACTIVE = "fault reaction active"
FAULT = "fault"
# statusword bits 0-3, 5, 6 of each state (CiA 402 table "state coding")
STATE_BITS = {NOT_READY: 0x0000, SWITCH_ON_DISABLED: 0x0060, READY_TO_SWITCH_ON: 0x0021, SWITCHED_ON: 0x0023,
              OPERATION_ENABLED: 0x0027, QUICK_STOP_ACTIVE: 0x0007, FAULT_REACTION_ACTIVE: 0x000F, FAULT: 0x0008}
SW_VOLTAGE_ENABLED, SW_WARNING, SW_REMOTE, SW_INTERNAL_LIMIT, SW_FOLLOWS_TARGET = 0x10, 0x80, 0x200, 0x800, 0x1000
CYCLIC_SYNC_TORQUE = 10
SUPPORTED_MODES = 1 << 9              # 0x6502 bit 9: cst
TORQUE_STATES = (OPERATION_ENABLED, QUICK_STOP_ACTIVE, FAULT_REACTION_ACTIVE)   # where torque may act

# the indices this drive has, named
DEVICE_TYPE, ERROR_REGISTER, ERROR_FIELD, SYNC_COB_ID, CYCLE_PERIOD = 0x1000, 0x1001, 0x1003, 0x1005, 0x1006
DEVICE_NAME, EMCY_COB_ID, EMCY_INHIBIT = 0x1008, 0x1014, 0x1015
CONSUMER_HEARTBEAT, PRODUCER_HEARTBEAT, IDENTITY, ERROR_BEHAVIOUR, SDO_SERVER = 0x1016, 0x1017, 0x1018, 0x1029, \
    0x1200
RPDO_COMM, RPDO_MAP, TPDO_COMM, TPDO_MAP = 0x1400, 0x1600, 0x1800, 0x1A00
ABORT_CONNECTION, ERROR_CODE, CONTROLWORD, STATUSWORD = 0x6007, 0x603F, 0x6040, 0x6041
QUICK_STOP_OPTION, FAULT_REACTION_OPTION, MODES, MODES_DISPLAY = 0x605A, 0x605E, 0x6060, 0x6061
POSITION_ACTUAL, VELOCITY_ACTUAL, TARGET_TORQUE, MAX_TORQUE = 0x6064, 0x606C, 0x6071, 0x6072
TORQUE_DEMAND, RATED_TORQUE, TORQUE_ACTUAL, TORQUE_SLOPE = 0x6074, 0x6076, 0x6077, 0x6087
INTERPOLATION_PERIOD, SUPPORTED_DRIVE_MODES = 0x60C2, 0x6502
HEARTBEAT_CONSUMERS = 2               # entries of 0x1016


def mapping(index: int, sub: int, bits: int) -> int:
    """A PDO mapping entry: index, sub-index and length in bits in one UNSIGNED32."""
    return index << 16 | sub << 8 | bits


# the drive's power-on PDOs (all valid, event driven): not the master's layout
POWER_ON_RPDOS = ((mapping(CONTROLWORD, 0, 16),),
                  (mapping(CONTROLWORD, 0, 16), mapping(MODES, 0, 8)),
                  (mapping(TARGET_TORQUE, 0, 16), mapping(CONTROLWORD, 0, 16)),
                  (mapping(CONTROLWORD, 0, 16), mapping(MAX_TORQUE, 0, 16)))
POWER_ON_TPDOS = ((mapping(STATUSWORD, 0, 16),),
                  (mapping(STATUSWORD, 0, 16), mapping(MODES_DISPLAY, 0, 8)),
                  (mapping(POSITION_ACTUAL, 0, 32), mapping(STATUSWORD, 0, 16)),
                  (mapping(TORQUE_ACTUAL, 0, 16), mapping(VELOCITY_ACTUAL, 0, 32)))


@dataclass(frozen=True)
class Scheduled:
    """An error the drive raises at ``at`` seconds of SYNC time: a warning (informational EMCY, the drive
    stays in its state) that goes away at ``until`` (None: never), or a drive fault (``fault``)."""
    at: float
    code: int
    fault: bool = False
    until: float | None = None


@dataclass(frozen=True)
class DriveSpec:
    """One drive as built: its node id and physics, its power-on values, its oddities."""
    node: int
    rated_torque: float                        # Nm of the motor: 0x6076 (in mNm)
    max_torque_permille: int = 1000            # 0x6072 at power-on, and the most it accepts
    gear_ratio: float = 1.0                    # motor revolutions per joint revolution
    gear_efficiency: float = 1.0               # joint torque = ratio * efficiency * motor torque
    counts_per_rev: float | None = None        # 0x6064 counts per joint revolution; None: the robot's
    direction: int = 1                         # +1 / -1: the drive's positive sense against the joint's
    zero_offset: int = 0                       # 0x6064 at q = 0
    pad_tpdos: bool = False                    # TPDOs sent 8 bytes long, zero-padded
    segmented_uploads: bool = False            # every SDO upload segmented
    main_power: bool = True                    # DC bus powered: without it Switch on is not executed
    quick_stop_option: int = 2                 # 0x605A at power-on
    fault_reaction_option: int = 0             # 0x605E at power-on
    abort_connection_option: int = 1           # 0x6007 at power-on
    torque_slope: int = 10000                  # 0x6087, per mille of rated torque per second
    scheduled: tuple[Scheduled, ...] = ()
    name: str = "rtctl test drive (CiA 402, written from the standard)"


@dataclass
class Entry:
    """One object dictionary entry."""
    dtype: int
    access: str                                # "ro", "rw", "wo", "const"
    value: int | bytes
    pdo: str = ""                              # "t": TPDO-mappable, "r": RPDO-mappable
    low: int | None = None
    high: int | None = None

    @property
    def size(self) -> int:
        return len(self.value) if self.dtype == VISIBLE_STRING else SIZE[self.dtype]

    def encode(self) -> bytes:
        if self.dtype == VISIBLE_STRING:
            return bytes(self.value)
        return (self.value & ((1 << 8 * self.size) - 1)).to_bytes(self.size, "little")

    def decode(self, raw: bytes) -> int | bytes:
        if self.dtype == VISIBLE_STRING:
            return bytes(raw)
        return int.from_bytes(raw, "little", signed=self.dtype in SIGNED)


def _i32(value: int) -> int:
    """Wrapped into INTEGER32 as a 32-bit counter wraps."""
    return (value + (1 << 31)) % (1 << 32) - (1 << 31)


def _restricted(can_id: int) -> bool:
    return any(low <= can_id <= high for low, high in RESTRICTED_IDS)


def _register_bits(code: int) -> int:
    """The error register bits an error code sets (CiA 301: bit 0 with every error)."""
    cls = code >> 12
    return REGISTER_GENERIC | {0x2: REGISTER_CURRENT, 0x3: REGISTER_VOLTAGE, 0x4: REGISTER_TEMPERATURE,
                               0x8: REGISTER_COMMUNICATION, 0x6: REGISTER_PROFILE}.get(cls, 0)


def _command(cw: int) -> str:
    """The device control command of a controlword's bits 0-3 (CiA 402 table; bit 7 is fault reset)."""
    if not cw & 0x02:
        return "disable voltage"
    if not cw & 0x04:
        return "quick stop"
    if not cw & 0x01:
        return "shutdown"
    return "enable operation" if cw & 0x08 else "switch on"


# =============================================================================== one drive
class Cia402Servo:
    """One CiA 402 drive on the bus (see module doc).  ``send(cob_id, data)`` puts a frame on the bus;
    the :class:`DriveBus` calls the ``on_*`` handlers under its lock."""

    def __init__(self, spec: DriveSpec, counts_per_rev: float, period: float, send):
        self.spec, self.node, self.period, self._send = spec, spec.node, period, send
        self.cpr = float(spec.counts_per_rev or counts_per_rev)
        self.events: list[str] = []            # what happened, in order: for tests and reports
        self.controlwords: list[int] = []      # every controlword received (SDO or RPDO)
        self.od: dict[tuple[int, int], Entry] = {}
        self._power_on()

    # ---------------------------------------------------------------- power-on and resets
    def _power_on(self) -> None:
        self.od.clear()
        self._build_communication()
        self._build_profile()
        self.state = SWITCH_ON_DISABLED        # transitions 0 and 1: the self-test passes at once
        self.torque = 0                        # per mille of the rated torque, acting now (motor side)
        self.limited = False                   # 0x6072 cut the target
        self._last_cw = 0
        self._errors: dict[int, int] = {}      # active error code -> register bits
        self._scheduled = sorted(self.spec.scheduled, key=lambda s: s.at)
        self._clears: list[tuple[float, int]] = []
        self._prev_counts: int | None = None
        self._reset_communication_state()
        self.nmt = PRE_OPERATIONAL
        self._send(HEARTBEAT_BASE + self.node, bytes((BOOT_UP,)))

    def _reset_communication_state(self) -> None:
        self._latched: dict[int, bytes] = {}   # RPDO number -> data to actuate at the next SYNC
        self._tpdo_count = [0] * 4
        self._tpdo_last: list[bytes | None] = [None] * 4
        self._tpdo_sent_at = [0.0] * 4
        self._transfer: dict | None = None     # the segmented SDO transfer in progress
        self._heartbeat_due = math.inf
        self._seen: dict[int, float] = {}      # watched node -> monotonic time of its last heartbeat
        self._schedule_heartbeat(time.monotonic())

    def _add(self, index, sub, dtype, access, value, pdo="", low=None, high=None) -> None:
        self.od[(index, sub)] = Entry(dtype, access, value, pdo, low, high)

    def _build_communication(self) -> None:
        n, add = self.node, self._add
        add(DEVICE_TYPE, 0, UNSIGNED32, "ro", 0x0002_0192)            # profile 402, servo drive
        add(ERROR_REGISTER, 0, UNSIGNED8, "ro", 0, "t")
        add(ERROR_FIELD, 0, UNSIGNED8, "rw", 0)
        for sub in range(1, 9):
            add(ERROR_FIELD, sub, UNSIGNED32, "ro", 0)
        add(SYNC_COB_ID, 0, UNSIGNED32, "rw", SYNC_COB)
        add(CYCLE_PERIOD, 0, UNSIGNED32, "rw", 0)
        add(DEVICE_NAME, 0, VISIBLE_STRING, "const", self.spec.name.encode("ascii"))
        add(EMCY_COB_ID, 0, UNSIGNED32, "rw", EMCY_BASE + n)
        add(EMCY_INHIBIT, 0, UNSIGNED16, "rw", 0)
        add(CONSUMER_HEARTBEAT, 0, UNSIGNED8, "const", HEARTBEAT_CONSUMERS)
        for sub in range(1, HEARTBEAT_CONSUMERS + 1):
            add(CONSUMER_HEARTBEAT, sub, UNSIGNED32, "rw", 0)
        add(PRODUCER_HEARTBEAT, 0, UNSIGNED16, "rw", 0)
        add(IDENTITY, 0, UNSIGNED8, "const", 4)
        for sub, value in enumerate((0x0000_0000, 0x0000_0402, 0x0001_0000, 0x0000_0000 + n), start=1):
            add(IDENTITY, sub, UNSIGNED32, "ro", value)
        add(ERROR_BEHAVIOUR, 0, UNSIGNED8, "const", 1)
        add(ERROR_BEHAVIOUR, 1, UNSIGNED8, "rw", 0, high=2)          # 0: to pre-operational
        add(SDO_SERVER, 0, UNSIGNED8, "const", 2)
        add(SDO_SERVER, 1, UNSIGNED32, "ro", SDO_RX_BASE + n)
        add(SDO_SERVER, 2, UNSIGNED32, "ro", SDO_TX_BASE + n)
        for p in range(4):
            add(RPDO_COMM + p, 0, UNSIGNED8, "const", 2)
            add(RPDO_COMM + p, 1, UNSIGNED32, "rw", RPDO_BASES[p] + n)
            add(RPDO_COMM + p, 2, UNSIGNED8, "rw", 255)
            add(TPDO_COMM + p, 0, UNSIGNED8, "const", 5)
            add(TPDO_COMM + p, 1, UNSIGNED32, "rw", TPDO_BASES[p] + n)
            add(TPDO_COMM + p, 2, UNSIGNED8, "rw", 255)
            add(TPDO_COMM + p, 3, UNSIGNED16, "rw", 0)               # inhibit time, 100 us
            add(TPDO_COMM + p, 5, UNSIGNED16, "rw", 0)               # event timer, ms (no sub 4)
            for base, entries in ((RPDO_MAP, POWER_ON_RPDOS[p]), (TPDO_MAP, POWER_ON_TPDOS[p])):
                add(base + p, 0, UNSIGNED8, "rw", len(entries))
                for sub in range(1, 9):
                    add(base + p, sub, UNSIGNED32, "rw", entries[sub - 1] if sub <= len(entries) else 0)

    def _build_profile(self) -> None:
        s, add = self.spec, self._add
        add(ABORT_CONNECTION, 0, INTEGER16, "rw", s.abort_connection_option, low=0, high=3)
        add(ERROR_CODE, 0, UNSIGNED16, "ro", 0, "t")
        add(CONTROLWORD, 0, UNSIGNED16, "rw", 0, "rt")
        add(STATUSWORD, 0, UNSIGNED16, "ro", 0, "t")
        add(QUICK_STOP_OPTION, 0, INTEGER16, "rw", s.quick_stop_option, low=0, high=8)
        add(FAULT_REACTION_OPTION, 0, INTEGER16, "rw", s.fault_reaction_option, low=0, high=2)
        add(MODES, 0, INTEGER8, "rw", 0, "r")
        add(MODES_DISPLAY, 0, INTEGER8, "ro", 0, "t")
        add(POSITION_ACTUAL, 0, INTEGER32, "ro", 0, "t")
        add(VELOCITY_ACTUAL, 0, INTEGER32, "ro", 0, "t")
        add(TARGET_TORQUE, 0, INTEGER16, "rw", 0, "rt")
        add(MAX_TORQUE, 0, UNSIGNED16, "rw", s.max_torque_permille, "r")
        add(TORQUE_DEMAND, 0, INTEGER16, "ro", 0, "t")
        add(RATED_TORQUE, 0, UNSIGNED32, "rw", int(round(s.rated_torque * 1000.0)), low=1)
        add(TORQUE_ACTUAL, 0, INTEGER16, "ro", 0, "t")
        add(TORQUE_SLOPE, 0, UNSIGNED32, "rw", s.torque_slope)
        add(INTERPOLATION_PERIOD, 0, UNSIGNED8, "const", 2)
        add(INTERPOLATION_PERIOD, 1, UNSIGNED8, "rw", 1)              # 1 * 10^-3 s at power-on
        add(INTERPOLATION_PERIOD, 2, INTEGER8, "rw", -3)
        add(SUPPORTED_DRIVE_MODES, 0, UNSIGNED32, "ro", SUPPORTED_MODES)

    def _reset_communication(self) -> None:
        """NMT reset communication: 0x1000-0x1FFF to power-on values; the application keeps its state."""
        keep = {key: e for key, e in self.od.items() if key[0] >= 0x2000}
        self.od.clear()
        self._build_communication()
        self.od.update(keep)
        self._reset_communication_state()
        self.nmt = PRE_OPERATIONAL
        self._send(HEARTBEAT_BASE + self.node, bytes((BOOT_UP,)))

    # ---------------------------------------------------------------- dictionary access
    def value(self, index: int, sub: int = 0) -> int | bytes:
        """An object's value (tests)."""
        return self.od[(index, sub)].value

    def _set(self, index: int, sub: int, value) -> None:
        self.od[(index, sub)].value = value

    def _has_index(self, index: int) -> bool:
        return any(key[0] == index for key in self.od)

    def _lookup(self, index: int, sub: int) -> tuple[int, Entry | None]:
        entry = self.od.get((index, sub))
        if entry is None:
            return (ABORT_NO_SUBINDEX if self._has_index(index) else ABORT_NO_OBJECT), None
        return 0, entry

    def sdo_read(self, index: int, sub: int) -> tuple[int, bytes]:
        """(abort code or 0, the value's bytes)."""
        self._refresh_statusword()
        abort, entry = self._lookup(index, sub)
        if abort:
            return abort, b""
        if entry.access == "wo":
            return ABORT_WRITE_ONLY, b""
        return 0, entry.encode()

    def sdo_write(self, index: int, sub: int, raw: bytes) -> int:
        """Write from the SDO server: the checks of CiA 301, then the object's own; an abort code or 0."""
        abort, entry = self._lookup(index, sub)
        if abort:
            return abort
        if entry.access in ("ro", "const"):
            return ABORT_READ_ONLY
        if entry.dtype != VISIBLE_STRING and len(raw) != entry.size:
            return ABORT_LENGTH_HIGH if len(raw) > entry.size else ABORT_LENGTH_LOW
        value = entry.decode(raw)
        if entry.low is not None and value < entry.low:
            return ABORT_VALUE_LOW
        if entry.high is not None and value > entry.high:
            return ABORT_VALUE_HIGH
        abort = self._check_write(index, sub, value)
        if abort:
            return abort
        self._store(index, sub, value)
        return 0

    def _store(self, index: int, sub: int, value) -> None:
        """Take a value (checked) and act on it: the one path for SDO and RPDO writes."""
        if index == MAX_TORQUE:
            value = min(value, self.spec.max_torque_permille)       # the drive's own ceiling
        self._set(index, sub, value)
        if index == CONTROLWORD:
            self._controlword(value)
        elif index == MODES:
            self._set(MODES_DISPLAY, 0, value)
            self.events.append(f"mode {value}")
        elif index == PRODUCER_HEARTBEAT:
            self._schedule_heartbeat(time.monotonic())
        elif index == CONSUMER_HEARTBEAT:
            self._seen.clear()                  # monitoring starts again with the next heartbeat
        elif index == ERROR_FIELD:
            for s in range(1, 9):
                self._set(ERROR_FIELD, s, 0)
        if index in (TARGET_TORQUE, MAX_TORQUE, MODES):
            self._update_torque()

    # ---------------------------------------------------------------- object-specific checks
    def _check_write(self, index: int, sub: int, value) -> int:
        if index == ERROR_FIELD:
            return 0 if value == 0 else ABORT_VALUE         # only 0 may be written: clear the history
        if index == MODES:
            return 0 if value in (0, CYCLIC_SYNC_TORQUE) else ABORT_VALUE
        if index == SYNC_COB_ID:
            return ABORT_VALUE if value & (COB_NO_RTR | COB_29BIT) else 0   # a SYNC consumer, 11 bit
        if index == CONSUMER_HEARTBEAT:
            return self._check_consumer(sub, value)
        if RPDO_COMM <= index < RPDO_COMM + 4 or TPDO_COMM <= index < TPDO_COMM + 4:
            return self._check_comm(index, sub, value)
        if RPDO_MAP <= index < RPDO_MAP + 4 or TPDO_MAP <= index < TPDO_MAP + 4:
            return self._check_mapping(index, sub, value)
        return 0

    def _check_consumer(self, sub: int, value: int) -> int:
        node, ms = value >> 16 & 0xFF, value & 0xFFFF
        if value >> 24 or (ms and not 1 <= node <= 127):
            return ABORT_VALUE
        for other in range(1, HEARTBEAT_CONSUMERS + 1):
            entry = self.value(CONSUMER_HEARTBEAT, other)
            if other != sub and ms and entry & 0xFFFF and entry >> 16 & 0xFF == node:
                return ABORT_INCOMPATIBLE       # one node watched twice
        return 0

    def _check_comm(self, index: int, sub: int, value: int) -> int:
        current = self.value(index, 1)
        if sub == 1:
            if value & COB_29BIT:
                return ABORT_VALUE              # 11-bit CAN-IDs only
            if not value & COB_INVALID:
                can_id = value & 0x7FF
                if value & 0x1FFF_F800 or _restricted(can_id):
                    return ABORT_VALUE
                if not current & COB_INVALID and can_id != current & 0x7FF:
                    return ABORT_VALUE          # a valid PDO changes its CAN-ID only through invalid
            return 0
        if sub == 2:
            return 0 if value <= 240 or value >= 254 else ABORT_VALUE     # 241-253: reserved / RTR only
        if sub == 3 and not current & COB_INVALID:
            return ABORT_VALUE                  # the inhibit time changes only while the PDO is invalid
        return 0

    def _check_mapping(self, index: int, sub: int, value: int) -> int:
        rpdo = index < TPDO_MAP
        comm = (RPDO_COMM if rpdo else TPDO_COMM) + (index & 3)
        if not self.value(comm, 1) & COB_INVALID:
            return ABORT_UNSUPPORTED_ACCESS     # step 1 of CiA 301's procedure: the PDO invalid first
        if sub == 0:
            if value > 8:
                return ABORT_PDO_LENGTH
            bits = 0
            for s in range(1, value + 1):
                entry = self.value(index, s)
                if self._check_entry(entry, rpdo):
                    return ABORT_NOT_MAPPABLE
                bits += entry & 0xFF
            return ABORT_PDO_LENGTH if bits > 64 else 0
        if self.value(index, 0) != 0:
            return ABORT_UNSUPPORTED_ACCESS     # step 2: sub 0 = 0 while entries change
        return self._check_entry(value, rpdo)

    def _check_entry(self, entry: int, rpdo: bool) -> int:
        """0 if ``entry`` (index, sub, bits) may be mapped into an RPDO / a TPDO, else the abort code."""
        index, sub, bits = entry >> 16, entry >> 8 & 0xFF, entry & 0xFF
        if entry == 0:
            return 0                            # an unused entry
        if rpdo and index in DUMMY_TYPES and sub == 0:
            return 0 if bits == DUMMY_TYPES[index] else ABORT_NOT_MAPPABLE
        target = self.od.get((index, sub))
        if target is None or target.dtype == VISIBLE_STRING or bits != 8 * target.size:
            return ABORT_NOT_MAPPABLE
        return 0 if ("r" if rpdo else "t") in target.pdo else ABORT_NOT_MAPPABLE

    def mapped(self, map_index: int) -> list[tuple[int, int, int]]:
        """(index, sub-index, bits) of each object a PDO maps, in order."""
        return [(e >> 16, e >> 8 & 0xFF, e & 0xFF)
                for e in (self.value(map_index, s) for s in range(1, self.value(map_index, 0) + 1))]

    # ---------------------------------------------------------------- frames in
    def on_nmt(self, command: int) -> None:
        before = self.nmt
        if command == NMT_START:
            self.nmt = OPERATIONAL
            self._tpdo_count = [0] * 4
            self._tpdo_last = [None] * 4
        elif command == NMT_STOP:
            self.nmt = STOPPED
        elif command == NMT_PRE_OPERATIONAL:
            self.nmt = PRE_OPERATIONAL
        elif command == NMT_RESET_NODE:
            self.events.append("nmt reset node")
            self._power_on()
        elif command == NMT_RESET_COMMUNICATION:
            self.events.append("nmt reset communication")
            self._reset_communication()
        if self.nmt != OPERATIONAL:
            self._latched.clear()               # no PDOs outside Operational: nothing left to actuate
        if self.nmt != before:
            self.events.append(f"nmt {NMT_NAMES[self.nmt]}")

    def on_sdo(self, data: bytes) -> None:
        if self.nmt == STOPPED or len(data) != 8:
            return                              # SDO frames are 8 bytes; none are served in Stopped
        reply = self._sdo(data)
        if reply is not None:
            self._send(SDO_TX_BASE + self.node, reply)

    def on_rpdo(self, p: int, data: bytes) -> None:
        if self.nmt != OPERATIONAL:
            return
        entries = self.mapped(RPDO_MAP + p)
        need = sum(bits for _, _, bits in entries) // 8
        if len(data) < need:
            self._raise_error(ERROR_PDO_LENGTH)            # not processed
            return
        self._clear_error(ERROR_PDO_LENGTH)
        if len(data) > need:
            self._raise_error(ERROR_PDO_TOO_LONG)          # processed on its mapped bytes
        else:
            self._clear_error(ERROR_PDO_TOO_LONG)
        if self.value(RPDO_COMM + p, 2) <= 240:
            self._latched[p] = bytes(data[:need])          # actuated at the next SYNC
        else:
            self._actuate(p, bytes(data[:need]))

    def on_heartbeat(self, node: int, data: bytes, now: float) -> None:
        if len(data) == 1 and self._watched_ms(node):
            self._seen[node] = now

    def watches(self, sync_cob: int) -> bool:
        return self.value(SYNC_COB_ID) & 0x7FF == sync_cob

    def rpdo_of(self, can_id: int) -> int | None:
        for p in range(4):
            cob = self.value(RPDO_COMM + p, 1)
            if not cob & COB_INVALID and cob & 0x7FF == can_id:
                return p
        return None

    # ---------------------------------------------------------------- SYNC: the drive's cycle
    def on_sync(self, data: bytes, q: float, t: float) -> None:
        """At SYNC (the arm has just moved one period): the application's timed behaviours and its
        sample, whatever the NMT state; in Operational the synchronous TPDOs go out, then the
        synchronous RPDOs received since the previous SYNC are actuated."""
        if self.nmt != STOPPED and len(data) > 1:
            self._raise_error(ERROR_SYNC_LENGTH)
        self._run_schedule(t)
        self._ramp()
        self._sample(q)
        if self.nmt == OPERATIONAL:
            self._send_tpdos(synchronous=True, now=time.monotonic())
            for p in sorted(self._latched):
                self._actuate(p, self._latched.pop(p))

    def _sample(self, q: float) -> None:
        s = self.spec
        counts = s.zero_offset + math.floor(s.direction * q * self.cpr / TWO_PI)
        prev = counts if self._prev_counts is None else self._prev_counts
        self._prev_counts = counts
        self._set(POSITION_ACTUAL, 0, _i32(counts))
        self._set(VELOCITY_ACTUAL, 0, _i32(round((counts - prev) / self.period)))
        self._set(TORQUE_ACTUAL, 0, self.torque)
        self._set(TORQUE_DEMAND, 0, self.torque)
        self._refresh_statusword()

    def _refresh_statusword(self) -> None:
        sw = STATE_BITS[self.state] | SW_REMOTE
        if self.spec.main_power:
            sw |= SW_VOLTAGE_ENABLED
        if self._warnings() or not self.spec.main_power:
            sw |= SW_WARNING
        if self.limited and self.state == OPERATION_ENABLED:
            sw |= SW_INTERNAL_LIMIT
        if self.state == OPERATION_ENABLED and self.value(MODES_DISPLAY) == CYCLIC_SYNC_TORQUE:
            sw |= SW_FOLLOWS_TARGET
        self._set(STATUSWORD, 0, sw)

    def _actuate(self, p: int, data: bytes) -> None:
        at = 0
        for index, sub, bits in self.mapped(RPDO_MAP + p):
            n = bits // 8
            entry = self.od.get((index, sub))
            if entry is not None:               # dummy entries: bytes skipped
                value = entry.decode(data[at:at + n])
                if not self._check_write(index, sub, value):
                    self._store(index, sub, value)
            at += n

    def _send_tpdos(self, synchronous: bool, now: float) -> None:
        for p in range(4):
            cob = self.value(TPDO_COMM + p, 1)
            if cob & COB_INVALID:
                continue
            kind = self.value(TPDO_COMM + p, 2)
            data = self._pack(TPDO_MAP + p)
            if synchronous and 1 <= kind <= 240:
                self._tpdo_count[p] += 1
                due = self._tpdo_count[p] >= kind
                if due:
                    self._tpdo_count[p] = 0
            elif synchronous and kind == 0:
                due = data != self._tpdo_last[p]
            elif kind >= 254:
                timer = self.value(TPDO_COMM + p, 5) / 1000.0
                inhibit = self.value(TPDO_COMM + p, 3) / 10000.0
                changed = data != self._tpdo_last[p] and synchronous
                due = (changed or (timer and now - self._tpdo_sent_at[p] >= timer)) and \
                    now - self._tpdo_sent_at[p] >= inhibit
            else:
                due = False
            if due:
                self._tpdo_last[p], self._tpdo_sent_at[p] = data, now
                self._send(cob & 0x7FF, data.ljust(8, b"\0") if self.spec.pad_tpdos else data)

    def _pack(self, map_index: int) -> bytes:
        return b"".join(self.od[(index, sub)].encode() for index, sub, _ in self.mapped(map_index))

    # ---------------------------------------------------------------- wall-clock duties
    def periodic(self, now: float) -> None:
        if now >= self._heartbeat_due:
            self._send(HEARTBEAT_BASE + self.node, bytes((self.nmt,)))
            ms = self.value(PRODUCER_HEARTBEAT)
            self._heartbeat_due = max(self._heartbeat_due + ms / 1000.0, now) if ms else math.inf
        for node, seen in list(self._seen.items()):
            ms = self._watched_ms(node)
            if ms and now - seen > ms / 1000.0:
                del self._seen[node]            # one event; monitoring resumes with its next heartbeat
                self._heartbeat_lost(node)
        if self.nmt == OPERATIONAL:
            self._send_tpdos(synchronous=False, now=now)

    def _schedule_heartbeat(self, now: float) -> None:
        ms = self.value(PRODUCER_HEARTBEAT) if (PRODUCER_HEARTBEAT, 0) in self.od else 0
        self._heartbeat_due = now + ms / 1000.0 if ms else math.inf

    def _watched_ms(self, node: int) -> int:
        for sub in range(1, HEARTBEAT_CONSUMERS + 1):
            entry = self.value(CONSUMER_HEARTBEAT, sub)
            if entry >> 16 & 0xFF == node and entry & 0xFFFF:
                return entry & 0xFFFF
        return 0

    def _heartbeat_lost(self, node: int) -> None:
        """Heartbeat event: EMCY, 0x1029:1 (the NMT reaction), 0x6007 (the drive's)."""
        self._raise_error(ERROR_HEARTBEAT)
        behaviour = self.value(ERROR_BEHAVIOUR, 1)
        if self.nmt == OPERATIONAL and behaviour in (0, 2):
            self.on_nmt(NMT_PRE_OPERATIONAL if behaviour == 0 else NMT_STOP)
        if self.state in (READY_TO_SWITCH_ON, SWITCHED_ON, OPERATION_ENABLED, QUICK_STOP_ACTIVE):
            option = self.value(ABORT_CONNECTION)
            if option == 1:
                self.fault(ERROR_HEARTBEAT, emcy=False)
            elif option in (2, 3):
                self._transition("disable voltage" if option == 2 else "quick stop", "abort connection")
        self.events.append(f"heartbeat of node {node} lost")

    # ---------------------------------------------------------------- errors and EMCY
    def _warnings(self) -> bool:
        return any(code != self.value(ERROR_CODE) for code in self._errors)

    def _emcy(self, code: int) -> None:
        cob = self.value(EMCY_COB_ID)
        if self.nmt != STOPPED and not cob & COB_INVALID:
            data = code.to_bytes(2, "little") + bytes((self.value(ERROR_REGISTER),)) + bytes(5)
            self._send(cob & 0x7FF, data)
        self.events.append(f"emcy 0x{code:04X}")

    def _raise_error(self, code: int, emcy: bool = True) -> None:
        if code in self._errors:
            return
        self._errors[code] = _register_bits(code)
        self._set(ERROR_REGISTER, 0, self._register())
        history = [self.value(ERROR_FIELD, s) for s in range(1, 9)]
        for s, v in enumerate([code] + history[:7], start=1):
            self._set(ERROR_FIELD, s, v)
        self._set(ERROR_FIELD, 0, min(self.value(ERROR_FIELD, 0) + 1, 8))
        if emcy:
            self._emcy(code)

    def _clear_error(self, code: int) -> None:
        if self._errors.pop(code, None) is not None:
            self._set(ERROR_REGISTER, 0, self._register())
            self._emcy(ERROR_RESET)

    def _register(self) -> int:
        bits = 0
        for b in self._errors.values():
            bits |= b
        return bits

    def _run_schedule(self, t: float) -> None:
        while self._scheduled and self._scheduled[0].at <= t + 1e-9:
            s = self._scheduled.pop(0)
            if s.fault:
                self.fault(s.code)
            else:
                self._raise_error(s.code)
                if s.until is not None:
                    self._clears.append((s.until, s.code))
        for until, code in list(self._clears):
            if until <= t + 1e-9:
                self._clears.remove((until, code))
                self._clear_error(code)

    def fault(self, code: int, emcy: bool = True) -> None:
        """A drive fault (transition 13): 0x603F, the error register and EMCY, then the fault reaction
        (0x605E): torque off and Fault at once, or the torque ramp in Fault reaction active."""
        if self.state in (FAULT, FAULT_REACTION_ACTIVE):
            return
        self._set(ERROR_CODE, 0, code)
        self._raise_error(code, emcy=emcy)
        self._enter(FAULT_REACTION_ACTIVE, f"fault 0x{code:04X}")
        if self.value(FAULT_REACTION_OPTION) == 0 or self.torque == 0:
            self.torque = 0
            self._enter(FAULT, "fault reaction done")     # transition 14

    # ---------------------------------------------------------------- the power state machine
    def _controlword(self, cw: int) -> None:
        self.controlwords.append(cw)
        rising_reset = cw & 0x80 and not self._last_cw & 0x80
        self._last_cw = cw
        if self.state == FAULT:
            if rising_reset:
                self._fault_reset()
            return
        if self.state in (FAULT_REACTION_ACTIVE, NOT_READY):
            return
        self._transition(_command(cw), f"controlword 0x{cw:04X}")

    def _transition(self, command: str, why: str) -> None:
        s, option = self.state, self.value(QUICK_STOP_OPTION)
        new = s
        if s == SWITCH_ON_DISABLED and command == "shutdown":
            new = READY_TO_SWITCH_ON                                           # 2
        elif s == READY_TO_SWITCH_ON:
            if command in ("switch on", "enable operation") and self.spec.main_power:
                new = SWITCHED_ON if command == "switch on" else OPERATION_ENABLED   # 3 (+ 4)
            elif command in ("disable voltage", "quick stop"):
                new = SWITCH_ON_DISABLED                                       # 7
        elif s == SWITCHED_ON:
            new = {"enable operation": OPERATION_ENABLED, "shutdown": READY_TO_SWITCH_ON,    # 4, 6
                   "disable voltage": SWITCH_ON_DISABLED, "quick stop": SWITCH_ON_DISABLED}.get(command, s)  # 10
        elif s == OPERATION_ENABLED:
            new = {"switch on": SWITCHED_ON, "shutdown": READY_TO_SWITCH_ON,   # 5, 8
                   "disable voltage": SWITCH_ON_DISABLED,                      # 9
                   "quick stop": QUICK_STOP_ACTIVE if option else SWITCH_ON_DISABLED}.get(command, s)   # 11
        elif s == QUICK_STOP_ACTIVE:
            if command == "disable voltage":
                new = SWITCH_ON_DISABLED                                       # 12
            elif command == "enable operation" and option >= 5:
                new = OPERATION_ENABLED                                        # 16
        if new != s:
            self._enter(new, why)
        if new == QUICK_STOP_ACTIVE and s != QUICK_STOP_ACTIVE and option in (3, 4, 7, 8):
            self.torque = 0                     # current / voltage limit: torque cut at once here
        self._update_torque()

    def _enter(self, state: str, why: str) -> None:
        self.events.append(f"{self.state} -> {state} ({why})")
        self.state = state
        if state not in TORQUE_STATES:
            self.torque = 0
            self.limited = False
        self._refresh_statusword()

    def _fault_reset(self) -> None:
        self._errors.pop(self.value(ERROR_CODE), None)
        self._set(ERROR_CODE, 0, 0)
        self._set(ERROR_REGISTER, 0, self._register())
        self._emcy(ERROR_RESET)
        self._enter(SWITCH_ON_DISABLED, "fault reset")                         # 15

    def _update_torque(self) -> None:
        """Operation enabled in CST: the target torque within 0x6072 acts."""
        if self.state != OPERATION_ENABLED:
            return
        if self.value(MODES_DISPLAY) != CYCLIC_SYNC_TORQUE:
            self.torque, self.limited = 0, False
            return
        target, limit = self.value(TARGET_TORQUE), self.value(MAX_TORQUE)
        self.torque = min(max(target, -limit), limit)
        self.limited = self.torque != target

    def _ramp(self) -> None:
        """One SYNC period of the quick stop or fault reaction: the torque along 0x6087 to zero, then
        the automatic transition (12 for quick stop options 1-4, 14)."""
        if self.state not in (QUICK_STOP_ACTIVE, FAULT_REACTION_ACTIVE):
            return
        step = self.value(TORQUE_SLOPE) * self.period
        if step <= 0 or abs(self.torque) <= step:
            self.torque = 0
        else:
            self.torque -= int(math.copysign(math.ceil(step), self.torque))
        if self.torque:
            return
        if self.state == FAULT_REACTION_ACTIVE:
            self._enter(FAULT, "fault reaction done")                          # 14
        elif self.value(QUICK_STOP_OPTION) <= 4:
            self._enter(SWITCH_ON_DISABLED, "quick stop done")                 # 12

    # ---------------------------------------------------------------- the torque on the joint
    def joint_torque(self) -> float:
        """Nm on the joint now: direction * ratio * efficiency * the motor's torque."""
        if self.state not in TORQUE_STATES:
            return 0.0
        s = self.spec
        motor = self.torque / 1000.0 * self.value(RATED_TORQUE) / 1000.0
        return s.direction * s.gear_ratio * s.gear_efficiency * motor

    def joint_limit(self) -> float:
        """Nm the drive can put on its joint at most, under its 0x6072 (tests)."""
        s = self.spec
        return s.gear_ratio * s.gear_efficiency * self.value(MAX_TORQUE) / 1000.0 * self.value(RATED_TORQUE) \
            / 1000.0

    def cycle_ok(self) -> bool:
        """0x1006 and 0x60C2 (where set) agree with the SYNC period this drive is given."""
        us = self.value(CYCLE_PERIOD)
        interpolation = self.value(INTERPOLATION_PERIOD, 1) * 10.0 ** self.value(INTERPOLATION_PERIOD, 2)
        return (us == 0 or abs(us * 1e-6 - self.period) < 1e-9) and abs(interpolation - self.period) < 1e-9

    # ---------------------------------------------------------------- the SDO server
    def _sdo(self, data: bytes) -> bytes | None:
        ccs, index, sub = data[0] >> 5, int.from_bytes(data[1:3], "little"), data[3]
        if ccs == 1:
            return self._initiate_download(data, index, sub)
        if ccs == 0:
            return self._download_segment(data)
        if ccs == 2:
            return self._initiate_upload(index, sub)
        if ccs == 3:
            return self._upload_segment(data)
        if ccs == 4:
            self._transfer = None               # the client aborted: no answer
            return None
        self._transfer = None
        return _abort(index, sub, ABORT_COMMAND)    # block transfers (5, 6) and reserved (7)

    def _initiate_download(self, data: bytes, index: int, sub: int) -> bytes:
        self._transfer = None
        expedited, sized = data[0] & 0x02, data[0] & 0x01
        if expedited:
            abort, entry = self._lookup(index, sub)
            if abort:
                return _abort(index, sub, abort)
            n = 4 - (data[0] >> 2 & 0x3) if sized else min(entry.size, 4)
            abort = self.sdo_write(index, sub, bytes(data[4:4 + n]))
            return _abort(index, sub, abort) if abort else _reply(0x60, index, sub)
        abort, entry = self._lookup(index, sub)
        if not abort and entry.access in ("ro", "const"):
            abort = ABORT_READ_ONLY
        if abort:
            return _abort(index, sub, abort)
        size = int.from_bytes(data[4:8], "little") if sized else None
        self._transfer = {"kind": "download", "index": index, "sub": sub, "size": size, "toggle": 0,
                          "data": bytearray()}
        return _reply(0x60, index, sub)

    def _download_segment(self, data: bytes) -> bytes:
        t = self._transfer
        if t is None or t["kind"] != "download":
            self._transfer = None
            return _abort(0, 0, ABORT_COMMAND)
        index, sub = t["index"], t["sub"]
        toggle = data[0] >> 4 & 1
        if toggle != t["toggle"]:
            self._transfer = None
            return _abort(index, sub, ABORT_TOGGLE)
        t["toggle"] ^= 1
        t["data"] += data[1:8 - (data[0] >> 1 & 0x7)]
        if not data[0] & 0x01:
            return bytes((0x20 | toggle << 4,)) + bytes(7)
        self._transfer = None
        if t["size"] is not None and t["size"] != len(t["data"]):
            return _abort(index, sub, ABORT_LENGTH)
        abort = self.sdo_write(index, sub, bytes(t["data"]))
        return _abort(index, sub, abort) if abort else bytes((0x20 | toggle << 4,)) + bytes(7)

    def _initiate_upload(self, index: int, sub: int) -> bytes:
        self._transfer = None
        abort, raw = self.sdo_read(index, sub)
        if abort:
            return _abort(index, sub, abort)
        if len(raw) <= 4 and not self.spec.segmented_uploads:
            command = 0x40 | (4 - len(raw)) << 2 | 0x02 | 0x01          # expedited, size indicated
            return bytes((command,)) + _mux(index, sub) + raw.ljust(4, b"\0")
        self._transfer = {"kind": "upload", "index": index, "sub": sub, "toggle": 0, "data": raw, "at": 0}
        return bytes((0x41,)) + _mux(index, sub) + len(raw).to_bytes(4, "little")   # segmented, size

    def _upload_segment(self, data: bytes) -> bytes:
        t = self._transfer
        if t is None or t["kind"] != "upload":
            self._transfer = None
            return _abort(0, 0, ABORT_COMMAND)
        toggle = data[0] >> 4 & 1
        if toggle != t["toggle"]:
            self._transfer = None
            return _abort(t["index"], t["sub"], ABORT_TOGGLE)
        t["toggle"] ^= 1
        chunk = t["data"][t["at"]:t["at"] + 7]
        t["at"] += len(chunk)
        last = t["at"] >= len(t["data"])
        if last:
            self._transfer = None
        return bytes((toggle << 4 | (7 - len(chunk)) << 1 | int(last),)) + chunk.ljust(7, b"\0")


NMT_NAMES = {BOOT_UP: "boot-up", STOPPED: "stopped", OPERATIONAL: "operational", PRE_OPERATIONAL: "pre-operational"}


def _mux(index: int, sub: int) -> bytes:
    return index.to_bytes(2, "little") + bytes((sub,))


def _reply(command: int, index: int, sub: int) -> bytes:
    return bytes((command,)) + _mux(index, sub) + bytes(4)


def _abort(index: int, sub: int, code: int) -> bytes:
    return bytes((0x80,)) + _mux(index, sub) + code.to_bytes(4, "little")


# =============================================================================== the bus and the arm
class DriveBus:
    """The drives of ``specs`` (one per joint, in joint order) on a python-can bus, moving ``robot``'s
    arm on the pymunk physics, one ``period`` per SYNC (module doc).  Serves in a daemon thread from
    :meth:`start` to :meth:`stop`; ``with DriveBus(...) as drives:`` does both."""

    def __init__(self, robot, period: float, bus: dict, specs, substeps: int = 10, initial_q=None):
        if len(specs) != robot.n_joints:
            raise ValueError(f"{len(specs)} drives for {robot.n_joints} joints")
        self.period = period
        self.arm = PymunkArm(robot, period, PymunkPlantOptions(substeps=substeps))
        n = robot.n_joints
        q0 = np.zeros(n) if initial_q is None else np.asarray(initial_q, dtype=float)
        self.arm.reset(q0.copy(), np.zeros(n))
        self.q, self.dq = q0.copy(), np.zeros(n)
        self.bus = can.Bus(**bus)
        self.counters = {"sent": 0, "send_failed": 0, "ignored": 0}
        self._lock = threading.RLock()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        cpr = robot.encoder_counts()
        self.drives = [Cia402Servo(spec, float(cpr[i]), period, self._send) for i, spec in enumerate(specs)]
        self.by_node = {d.node: d for d in self.drives}
        self.syncs = 0                                # SYNCs seen; the arm moves from the second on
        self.last_period_torque = np.zeros(n)         # Nm on each joint over the last period moved
        self.torques: list[np.ndarray] = []           # the same, every period moved

    # ---------------------------------------------------------------- serving
    def start(self) -> DriveBus:
        self._thread = threading.Thread(target=self._serve, name="cia402-test-drives", daemon=True)
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
        self.bus.shutdown()

    def __enter__(self) -> DriveBus:
        return self.start()

    def __exit__(self, *exc) -> bool:
        self.stop()
        return False

    def _serve(self) -> None:
        while not self._stop.is_set():
            msg = self.bus.recv(timeout=0.002)
            now = time.monotonic()
            with self._lock:
                if msg is not None:
                    self._on_message(msg, now)
                for d in self.drives:
                    d.periodic(now)

    def _send(self, cob_id: int, data: bytes) -> None:
        try:
            self.bus.send(can.Message(arbitration_id=cob_id, data=data, is_extended_id=False))
            self.counters["sent"] += 1
        except can.CanError:
            self.counters["send_failed"] += 1

    # ---------------------------------------------------------------- frames
    def _on_message(self, msg: can.Message, now: float) -> None:
        if msg.is_error_frame or msg.is_remote_frame or msg.is_extended_id:
            self.counters["ignored"] += 1
            return
        can_id, data = msg.arbitration_id, bytes(msg.data)
        if can_id == NMT_COB:
            if len(data) == 2:
                for d in self.drives:
                    if data[1] in (0, d.node):
                        d.on_nmt(data[0])
            return
        if any(d.watches(can_id) for d in self.drives):
            self._on_sync(can_id, data)
            return
        node = can_id & 0x7F
        for d in self.drives:
            if can_id == SDO_RX_BASE + d.node:
                d.on_sdo(data)
            elif (p := d.rpdo_of(can_id)) is not None:
                d.on_rpdo(p, data)
            elif can_id & 0x780 == HEARTBEAT_BASE:
                d.on_heartbeat(node, data, now)

    def _on_sync(self, can_id: int, data: bytes) -> None:
        """The arm moves one period under the torques that acted since the previous SYNC, then
        every drive that takes this SYNC runs its cycle."""
        if self.syncs:
            tau = np.array([d.joint_torque() for d in self.drives])
            self.arm.advance(tau, self.period)
            self.last_period_torque = tau
            self.torques.append(tau)
        self.arm.state(self.q, self.dq)
        t = self.syncs * self.period
        self.syncs += 1
        for i, d in enumerate(self.drives):
            if d.watches(can_id):
                d.on_sync(data, float(self.q[i]), t)

    # ---------------------------------------------------------------- tests
    def fault(self, joint: int, code: int = ERROR_OVERCURRENT) -> None:
        """A fault now in the drive of ``joint`` (from 1); thread-safe."""
        with self._lock:
            self.drives[joint - 1].fault(code)
