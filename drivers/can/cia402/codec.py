"""CANopen frames for CiA 301 / CiA 402 drives: encoding and decoding only, no I/O.

Every encoder returns ``(cob_id, data)``, the arbitration id (11 bits) and
the payload bytes; every decoder takes the id and the payload and returns a
small typed value or raises :class:`FrameError`, which names the CAN id, so a
malformed frame can be counted by the caller instead of crashing it.

COB-IDs of node N (1..127), after ``docs/can.md`` (Frames)::

    NMT 0x000 [command, N]        SYNC 0x080 (no payload)
    EMCY 0x080+N                  heartbeat 0x700+N [state]
    TPDO1-4 0x180/0x280/0x380/0x480+N     RPDO1-4 0x200/0x300/0x400/0x500+N
    SDO request 0x600+N, reply 0x580+N (8 bytes, expedited transfers only here)

The process data used by :mod:`rtctl.drivers.can.cia402.master` (little-endian, as CANopen):

    TPDO1  statusword 0x6041 u16 | position actual 0x6064 i32         6 bytes
    TPDO2  velocity actual 0x606C i32 | torque actual 0x6077 i16      6 bytes
    RPDO1  controlword 0x6040 u16 | target torque 0x6071 i16          4 bytes

A TPDO longer than its mapping (padded to 8 bytes, as CANopenNode and several
drives send) parses from its mapped bytes; a shorter one is a FrameError
saying both lengths.

Units: position in encoder counts, velocity in the drive's velocity units,
torques in per-mille of the motor's rated torque 0x6076 (u32, mNm).

EMCY error codes fall in the classes of CiA 301 (emergency error codes): :data:`EMCY_CLASSES`
is the safe default of what each class means to the master (fault, warn,
ignore), :func:`emcy_action` looks a code up.
"""
from __future__ import annotations

import struct
from dataclasses import dataclass

# what every CAN protocol shares, here so that ``co.FrameError`` etc. read naturally
from rtctl.drivers.can.frames import CAN_ERR_BUSOFF, FrameError, frame_bits  # noqa: F401

# -- COB-ID function codes -------------------------------------------------------
NMT_ID = 0x000
SYNC_ID = 0x080
EMCY_BASE = 0x080
TPDO_BASE = (0x180, 0x280, 0x380, 0x480)
RPDO_BASE = (0x200, 0x300, 0x400, 0x500)
SDO_TX_BASE = 0x580      # server (drive) -> client (master)
SDO_RX_BASE = 0x600      # client -> server
HEARTBEAT_BASE = 0x700

# -- NMT -------------------------------------------------------------------------
NMT_START, NMT_STOP, NMT_PRE_OPERATIONAL, NMT_RESET_NODE, NMT_RESET_COMMUNICATION = 0x01, 0x02, 0x80, 0x81, 0x82
NMT_COMMANDS = (NMT_START, NMT_STOP, NMT_PRE_OPERATIONAL, NMT_RESET_NODE, NMT_RESET_COMMUNICATION)
# heartbeat states
BOOT_UP, STOPPED, OPERATIONAL, PRE_OPERATIONAL = 0x00, 0x04, 0x05, 0x7F
NMT_STATE_NAMES = {BOOT_UP: "boot-up", STOPPED: "stopped", OPERATIONAL: "operational",
                   PRE_OPERATIONAL: "pre-operational"}

# -- object dictionary indices -----------------------------------------------------
DEVICE_TYPE = 0x1000
ERROR_REGISTER = 0x1001
CYCLE_PERIOD = 0x1006                       # communication cycle period, u32, us
CONSUMER_HEARTBEAT = 0x1016
PRODUCER_HEARTBEAT = 0x1017
RPDO_COMM, RPDO_MAP = 0x1400, 0x1600      # + PDO number - 1
TPDO_COMM, TPDO_MAP = 0x1800, 0x1A00
ABORT_CONNECTION_OPTION = 0x6007            # i16: what the drive does on bus-off, heartbeat loss, NMT stop
ERROR_CODE = 0x603F
CONTROLWORD = 0x6040
STATUSWORD = 0x6041
QUICK_STOP_OPTION = 0x605A                  # i16: how Quick stop stops (0..8, CiA 402)
MODES_OF_OPERATION = 0x6060
MODES_OF_OPERATION_DISPLAY = 0x6061
POSITION_ACTUAL = 0x6064
VELOCITY_ACTUAL = 0x606C
TARGET_TORQUE = 0x6071
MAX_TORQUE = 0x6072
RATED_TORQUE = 0x6076
TORQUE_ACTUAL = 0x6077
INTERPOLATION_PERIOD = 0x60C2               # sub 1 u8 value, sub 2 i8 index: value * 10^index s
PROFILE_402 = 402                           # low 16 bits of 0x1000
CYCLIC_SYNC_TORQUE = 10                     # 0x6060 value
PDO_COB_INVALID = 0x8000_0000               # bit 31 of a PDO's COB-ID entry: PDO disabled
SYNC_EVERY_CYCLE = 1                        # PDO transmission type: synchronous, every SYNC
ASYNC_EVENT = 255                           # PDO transmission type: event-driven (an RPDO acts on arrival)

# -- controlword values (0x6040) ---------------------------------------------------
CW_DISABLE_VOLTAGE = 0x00
CW_QUICK_STOP = 0x02
CW_SHUTDOWN = 0x06
CW_SWITCH_ON = 0x07
CW_ENABLE_OPERATION = 0x0F
CW_FAULT_RESET = 0x80                       # acts on the rising edge of bit 7

# -- statusword states (0x6041): (mask, value) -------------------------------------
NOT_READY, SWITCH_ON_DISABLED, READY_TO_SWITCH_ON, SWITCHED_ON = "not ready", "switch on disabled", \
    "ready to switch on", "switched on"
OPERATION_ENABLED, QUICK_STOP_ACTIVE, FAULT_REACTION_ACTIVE, FAULT = "operation enabled", "quick stop active", \
    "fault reaction active", "fault"
_STATES = ((0x4F, 0x08, FAULT), (0x4F, 0x0F, FAULT_REACTION_ACTIVE), (0x4F, 0x40, SWITCH_ON_DISABLED),
           (0x6F, 0x21, READY_TO_SWITCH_ON), (0x6F, 0x23, SWITCHED_ON), (0x6F, 0x27, OPERATION_ENABLED),
           (0x6F, 0x07, QUICK_STOP_ACTIVE), (0x4F, 0x00, NOT_READY))
# the statusword a drive shows in each state (bit 4 "voltage enabled" and bit 9 "remote" set where usual)
STATUSWORD_OF = {NOT_READY: 0x0000, SWITCH_ON_DISABLED: 0x0240, READY_TO_SWITCH_ON: 0x0231,
                 SWITCHED_ON: 0x0233, OPERATION_ENABLED: 0x0237, QUICK_STOP_ACTIVE: 0x0217,
                 FAULT_REACTION_ACTIVE: 0x021F, FAULT: 0x0218}

# -- SDO --------------------------------------------------------------------------
SDO_UPLOAD_REQUEST = 0x40
SDO_DOWNLOAD_REPLY = 0x60
SDO_ABORT = 0x80
_DOWNLOAD_REQUEST = {1: 0x2F, 2: 0x2B, 3: 0x27, 4: 0x23}     # expedited, size indicated
_UPLOAD_REPLY_SIZE = {0x4F: 1, 0x4B: 2, 0x47: 3, 0x43: 4}
ABORT_UNSUPPORTED_ACCESS = 0x0601_0000
ABORT_READ_ONLY = 0x0601_0002
ABORT_NO_OBJECT = 0x0602_0000
ABORT_NO_SUBINDEX = 0x0609_0011
ABORT_LENGTH = 0x0607_0010
ABORT_VALUE_RANGE = 0x0609_0030
ABORT_COMMAND = 0x0504_0001
ABORT_STATE = 0x0800_0022                   # data cannot be transferred because of the device state

# -- EMCY error codes used here -------------------------------------------------------
EMCY_NO_ERROR = 0x0000
EMCY_GENERIC = 0x1000
EMCY_OVERCURRENT = 0x2310
EMCY_ERROR_PASSIVE = 0x8120                 # CAN in error passive mode
EMCY_HEARTBEAT = 0x8130                     # life guard / heartbeat error
EMCY_PDO_TIMEOUT = 0x8250                   # RPDO time-out

# What an EMCY means to the master, by CiA 301 error code class: (code, mask, action), the first
# match of (code & mask) wins.  Faults: the power stage, the motor and its sensors, the device's
# own hardware and software, following errors, device-specific codes, and whatever is not listed.
EMCY_FAULT, EMCY_WARN, EMCY_IGNORE = "fault", "warn", "ignore"
EMCY_ACTIONS = (EMCY_FAULT, EMCY_WARN, EMCY_IGNORE)
EMCY_CLASSES = (
    (0x0000, 0xFFFF, EMCY_IGNORE),          # error reset or no error
    (0x1000, 0xFF00, EMCY_FAULT),           # generic error
    (0x2000, 0xF000, EMCY_FAULT),           # current (0x2310: continuous over-current)
    (0x3000, 0xF000, EMCY_FAULT),           # voltage (mains, DC link, output)
    (0x4000, 0xF000, EMCY_FAULT),           # temperature
    (0x5000, 0xF000, EMCY_FAULT),           # device hardware
    (0x6000, 0xF000, EMCY_FAULT),           # device software
    (0x7000, 0xF000, EMCY_FAULT),           # additional modules (sensors, encoders)
    (0x8100, 0xFF00, EMCY_WARN),            # communication: CAN overrun 0x8110, error passive 0x8120,
                                            # life guard / heartbeat 0x8130, recovered from bus-off 0x8140
    (0x8200, 0xFF00, EMCY_FAULT),           # protocol: PDO not processed 0x8210, RPDO time-out 0x8250
    (0x8600, 0xFF00, EMCY_FAULT),           # positioning controller: following error 0x8611
    (0x9000, 0xFF00, EMCY_FAULT),           # external error
    (0xFF00, 0xFF00, EMCY_FAULT),           # device specific
)


# ================================================================= NMT, SYNC, heartbeat
def nmt(command: int, node: int = 0) -> tuple[int, bytes]:
    """NMT command to ``node`` (0: all nodes)."""
    if command not in NMT_COMMANDS:
        raise ValueError(f"NMT command 0x{command:02X} is not one of {[hex(c) for c in NMT_COMMANDS]}")
    return NMT_ID, bytes((command, _node(node, allow_broadcast=True)))


def parse_nmt(can_id: int, data: bytes) -> tuple[int, int]:
    """(command, node) of an NMT frame; node 0 addresses every node."""
    _expect_len(can_id, data, 2)
    if data[0] not in NMT_COMMANDS:
        raise FrameError(can_id, f"unknown NMT command 0x{data[0]:02X}")
    return data[0], data[1]


def sync() -> tuple[int, bytes]:
    """SYNC without counter."""
    return SYNC_ID, b""


def heartbeat(node: int, state: int) -> tuple[int, bytes]:
    return HEARTBEAT_BASE + _node(node), bytes((state,))


def parse_heartbeat(can_id: int, data: bytes) -> int:
    """The NMT state of a heartbeat (bit 7, the toggle of node guarding, is dropped)."""
    _expect_len(can_id, data, 1)
    state = data[0] & 0x7F
    if state not in NMT_STATE_NAMES:
        raise FrameError(can_id, f"heartbeat state 0x{state:02X} is not an NMT state")
    return state


# ======================================================================= EMCY
@dataclass(frozen=True)
class Emergency:
    code: int            # error code, u16 (0 = error reset)
    register: int        # error register 0x1001, u8
    extra: bytes         # manufacturer-specific, 5 bytes

    def __str__(self) -> str:
        return f"EMCY code 0x{self.code:04X}, error register 0x{self.register:02X}"


def emcy(node: int, code: int, register: int = 0x01, extra: bytes = bytes(5)) -> tuple[int, bytes]:
    if len(extra) != 5:
        raise ValueError("EMCY: the manufacturer-specific field is 5 bytes")
    return EMCY_BASE + _node(node), struct.pack("<HB", code, register) + bytes(extra)


def parse_emcy(can_id: int, data: bytes) -> Emergency:
    _expect_len(can_id, data, 8)
    code, register = struct.unpack_from("<HB", data)
    return Emergency(code, register, bytes(data[3:8]))


def emcy_action(code: int, rules=()) -> str:
    """What EMCY ``code`` means: the first of ``rules`` (objects with ``code``, ``mask``, ``action``)
    whose ``code & mask`` matches, else the first of :data:`EMCY_CLASSES`, else a fault."""
    for rule in rules:
        if code & rule.mask == rule.code & rule.mask:
            return rule.action
    for class_code, mask, action in EMCY_CLASSES:
        if code & mask == class_code & mask:
            return action
    return EMCY_FAULT


# ======================================================================== SDO
@dataclass(frozen=True)
class SdoReply:
    """An SDO server's answer: ``kind`` is "upload" (with ``data``), "download" or "abort" (with ``abort_code``)."""
    kind: str
    index: int
    subindex: int
    data: bytes = b""
    abort_code: int = 0


def sdo_download(node: int, index: int, subindex: int, value: int, size: int) -> tuple[int, bytes]:
    """Expedited download (write) of ``value`` as ``size`` bytes (1..4, two's complement if negative)."""
    if size not in _DOWNLOAD_REQUEST:
        raise ValueError(f"SDO expedited transfer holds 1 to 4 bytes, not {size}")
    raw = (value & ((1 << (8 * size)) - 1)).to_bytes(size, "little")
    return SDO_RX_BASE + _node(node), bytes((_DOWNLOAD_REQUEST[size],)) + _mux(index, subindex) + raw.ljust(4, b"\0")


def sdo_upload(node: int, index: int, subindex: int) -> tuple[int, bytes]:
    """Upload (read) request."""
    return SDO_RX_BASE + _node(node), bytes((SDO_UPLOAD_REQUEST,)) + _mux(index, subindex) + bytes(4)


def parse_sdo_reply(can_id: int, data: bytes) -> SdoReply:
    """Decode an SDO server reply (0x580+N).  Only expedited uploads are understood;
    a segmented-upload start is a FrameError."""
    _expect_len(can_id, data, 8)
    command = data[0]
    index, subindex = struct.unpack_from("<HB", data, 1)
    if command == SDO_ABORT:
        return SdoReply("abort", index, subindex, abort_code=struct.unpack_from("<I", data, 4)[0])
    if command == SDO_DOWNLOAD_REPLY:
        return SdoReply("download", index, subindex)
    size = _UPLOAD_REPLY_SIZE.get(command)
    if size is None:
        raise FrameError(can_id, f"SDO reply command 0x{command:02X} is not an expedited reply or abort")
    return SdoReply("upload", index, subindex, data=bytes(data[4:4 + size]))


@dataclass(frozen=True)
class SdoRequest:
    """A client request as a server sees it: ``kind`` "upload" or "download" (with ``data``)."""
    kind: str
    index: int
    subindex: int
    data: bytes = b""


def parse_sdo_request(can_id: int, data: bytes) -> SdoRequest:
    """Decode an SDO client request (0x600+N): expedited download or upload.  Anything else
    (segmented or block transfers, aborts) is a FrameError; the server answers it with an abort."""
    _expect_len(can_id, data, 8)
    command = data[0]
    index, subindex = struct.unpack_from("<HB", data, 1)
    if command == SDO_UPLOAD_REQUEST:
        return SdoRequest("upload", index, subindex)
    for size, code in _DOWNLOAD_REQUEST.items():
        if command == code:
            return SdoRequest("download", index, subindex, bytes(data[4:4 + size]))
    raise FrameError(can_id, f"SDO request command 0x{command:02X} is not an expedited upload or download")


def sdo_upload_reply(node: int, index: int, subindex: int, raw: bytes) -> tuple[int, bytes]:
    size = len(raw)
    command = {v: k for k, v in _UPLOAD_REPLY_SIZE.items()}[size]
    return SDO_TX_BASE + _node(node), bytes((command,)) + _mux(index, subindex) + raw.ljust(4, b"\0")


def sdo_download_reply(node: int, index: int, subindex: int) -> tuple[int, bytes]:
    return SDO_TX_BASE + _node(node), bytes((SDO_DOWNLOAD_REPLY,)) + _mux(index, subindex) + bytes(4)


def sdo_abort(node: int, index: int, subindex: int, code: int, server: bool = True) -> tuple[int, bytes]:
    base = SDO_TX_BASE if server else SDO_RX_BASE
    return base + _node(node), bytes((SDO_ABORT,)) + _mux(index, subindex) + struct.pack("<I", code)


# ======================================================================== PDOs
def pdo_mapping_entry(index: int, subindex: int, bits: int) -> int:
    """The u32 of a PDO mapping object entry: index << 16 | subindex << 8 | length in bits."""
    return (index << 16) | (subindex << 8) | bits


# (index, subindex, bits) mapped into each PDO, in order
TPDO1_MAP = ((STATUSWORD, 0, 16), (POSITION_ACTUAL, 0, 32))
TPDO2_MAP = ((VELOCITY_ACTUAL, 0, 32), (TORQUE_ACTUAL, 0, 16))
RPDO1_MAP = ((CONTROLWORD, 0, 16), (TARGET_TORQUE, 0, 16))
_TPDO1 = struct.Struct("<Hi")
_TPDO2 = struct.Struct("<ih")
_RPDO1 = struct.Struct("<Hh")
TPDO_SIZES = (_TPDO1.size, _TPDO2.size)     # the bytes TPDO1 and TPDO2 map
MAX_DLC = 8                                 # classic CAN
INT16_MIN, INT16_MAX = -32768, 32767


def tpdo1(node: int, statusword: int, position: int) -> tuple[int, bytes]:
    return TPDO_BASE[0] + _node(node), _TPDO1.pack(statusword, position)


def parse_tpdo1(can_id: int, data: bytes) -> tuple[int, int]:
    """(statusword, position actual in counts); bytes beyond the mapped 6 are padding."""
    _expect_mapped(can_id, data, _TPDO1.size)
    return _TPDO1.unpack_from(data)


def tpdo2(node: int, velocity: int, torque_permille: int) -> tuple[int, bytes]:
    return TPDO_BASE[1] + _node(node), _TPDO2.pack(velocity, torque_permille)


def parse_tpdo2(can_id: int, data: bytes) -> tuple[int, int]:
    """(velocity actual in velocity units, torque actual in per-mille of rated torque); bytes beyond
    the mapped 6 are padding."""
    _expect_mapped(can_id, data, _TPDO2.size)
    return _TPDO2.unpack_from(data)


def rpdo1(node: int, controlword: int, torque_permille: int) -> tuple[int, bytes]:
    """Controlword and target torque; the torque saturates to the INT16 range."""
    torque = min(max(int(torque_permille), INT16_MIN), INT16_MAX)
    return RPDO_BASE[0] + _node(node), _RPDO1.pack(controlword & 0xFFFF, torque)


def parse_rpdo1(can_id: int, data: bytes) -> tuple[int, int]:
    """(controlword, target torque in per-mille of rated torque)."""
    _expect_len(can_id, data, _RPDO1.size)
    return _RPDO1.unpack(data)


# ================================================================ cycle objects
def interpolation_period(period: float) -> tuple[int, int]:
    """0x60C2 for ``period`` s: (value u8, index i8) with value * 10^index = period, the largest index
    that holds it exactly (2.5 ms: 25, -4); a period no u8 holds exactly down to microseconds gets
    the nearest value at the finest index that fits."""
    for index in range(0, -7, -1):
        value = period / 10.0 ** index
        if round(value) <= 255 and abs(value - round(value)) <= 1e-9 * value and round(value) >= 1:
            return round(value), index
    for index in range(-6, 1):
        if 1 <= round(period / 10.0 ** index) <= 255:
            return round(period / 10.0 ** index), index
    raise ValueError(f"0x60C2 cannot hold an interpolation period of {period!r} s")


def interpolation_seconds(value: int, index: int) -> float:
    """The period 0x60C2 (value, index) says, in s."""
    return value * 10.0 ** index


# ================================================================ CiA 402 state
def drive_state(statusword: int) -> str:
    """The CiA 402 power state a statusword shows (one of the state names above)."""
    for mask, value, name in _STATES:
        if statusword & mask == value:
            return name
    return NOT_READY


def next_controlword(state: str, fault_reset: bool = False) -> int | None:
    """The controlword that moves a drive in ``state`` one step towards Operation
    enabled; None when it is there.  From Fault it is a fault reset only when
    ``fault_reset`` is asked for (bit 7; the caller makes the rising edge),
    otherwise the drive is left in Fault (raises ValueError)."""
    if state == OPERATION_ENABLED:
        return None
    if state in (FAULT, FAULT_REACTION_ACTIVE):
        if not fault_reset:
            raise ValueError(f"drive is in {state}; a fault reset must be asked for explicitly")
        return CW_FAULT_RESET
    return {SWITCH_ON_DISABLED: CW_SHUTDOWN, READY_TO_SWITCH_ON: CW_SWITCH_ON, SWITCHED_ON: CW_ENABLE_OPERATION,
            QUICK_STOP_ACTIVE: CW_DISABLE_VOLTAGE, NOT_READY: CW_SHUTDOWN}[state]


# ================================================================= classification
def function_of(can_id: int) -> tuple[str, int]:
    """(function, node) of an 11-bit COB-ID under the predefined connection set:
    function is one of nmt, sync, emcy, tpdo1..4, rpdo1..4, sdo_tx, sdo_rx,
    heartbeat, or unknown (node 0)."""
    if can_id == NMT_ID:
        return "nmt", 0
    if can_id == SYNC_ID:
        return "sync", 0
    base, node = can_id & 0x780, can_id & 0x7F
    if node == 0 or can_id > 0x7FF:
        return "unknown", 0
    names = {EMCY_BASE: "emcy", SDO_TX_BASE: "sdo_tx", SDO_RX_BASE: "sdo_rx", HEARTBEAT_BASE: "heartbeat"}
    names.update({b: f"tpdo{i + 1}" for i, b in enumerate(TPDO_BASE)})
    names.update({b: f"rpdo{i + 1}" for i, b in enumerate(RPDO_BASE)})
    name = names.get(base)
    return (name, node) if name else ("unknown", 0)


# ================================================================= helpers
def _node(node: int, allow_broadcast: bool = False) -> int:
    low = 0 if allow_broadcast else 1
    if not low <= node <= 127:
        raise ValueError(f"CANopen node id must be {low}..127, got {node}")
    return node


def _mux(index: int, subindex: int) -> bytes:
    return struct.pack("<HB", index, subindex)


def _expect_len(can_id: int, data: bytes, n: int) -> None:
    if len(data) != n:
        raise FrameError(can_id, f"payload of {len(data)} bytes, expected {n}")


def _expect_mapped(can_id: int, data: bytes, n: int) -> None:
    """A PDO holds at least the ``n`` bytes its mapping needs, and no more than a classic frame."""
    if not n <= len(data) <= MAX_DLC:
        raise FrameError(can_id, f"PDO of {len(data)} bytes, its mapping needs {n}")
