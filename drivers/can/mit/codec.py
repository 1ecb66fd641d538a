"""The MIT / mini-cheetah CAN protocol of CubeMars AK-series drives: frames only, no I/O.

After ``docs/can.md`` (the second protocol) and the mini-cheetah motor firmware (Ben Katz).
Classic CAN base frames, big-endian bit fields:

    command, master -> motor, CAN id = motor id, 8 bytes:
        p 16 | v 12 | kp 12 | kd 12 | t_ff 12
        byte 0 p[15:8]  1 p[7:0]  2 v[11:4]  3 v[3:0] kp[11:8]  4 kp[7:0]
             5 kd[11:4]  6 kd[3:0] t[11:8]  7 t[7:0]
    reply, motor -> master, CAN id = the master's id, 6 bytes:
        id 8 | p 16 | v 12 | t 12
        byte 0 motor id  1 p[15:8]  2 p[7:0]  3 v[11:4]  4 v[3:0] t[11:8]  5 t[7:0]
    special frames to a motor, 8 bytes: FF FF FF FF FF FF FF FC enter motor mode,
        ... FD exit motor mode, ... FE set the present position to zero.

Each field is a float in [min, max] mapped to an unsigned integer of ``bits``
bits as the firmware does (``float_to_uint``: clamp, then truncate
``(x - min) (2^bits - 1) / (max - min)``; ``uint_to_float``: ``u (max - min) /
(2^bits - 1) + min``).  Position, velocity and torque ranges are
symmetric and per motor model (:class:`Ranges`: AK80-9 is p 12.5 rad,
v 50 rad/s, t 18 Nm); kp is 0..500 Nm/rad and kd 0..5 Nm s/rad on every model.
Truncation makes a decoded value at most one quantum ``(max - min) /
(2^bits - 1)`` below the encoded one, never above, and 0.0 is not exactly
representable: a zero torque command decodes to minus half a quantum or so.

Every decoder raises :class:`FrameError` (:mod:`rtctl.drivers.can.frames`,
naming the CAN id) on a payload that does not fit, and nothing else.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

from rtctl.drivers.can.frames import FrameError

P_BITS, V_BITS, KP_BITS, KD_BITS, T_BITS = 16, 12, 12, 12, 12
KP_MAX = 500.0
KD_MAX = 5.0
COMMAND_DLC = 8
REPLY_DLC = 6

ENTER_MOTOR_MODE = bytes((0xFF,) * 7 + (0xFC,))
EXIT_MOTOR_MODE = bytes((0xFF,) * 7 + (0xFD,))
SET_ZERO = bytes((0xFF,) * 7 + (0xFE,))
SPECIAL = {ENTER_MOTOR_MODE: "enter", EXIT_MOTOR_MODE: "exit", SET_ZERO: "zero"}


@dataclass(frozen=True)
class Ranges:
    """A motor model's ranges: position in [-p_max, p_max] rad, velocity in
    [-v_max, v_max] rad/s, torque in [-t_max, t_max] Nm (all output side)."""
    p_max: float
    v_max: float
    t_max: float

    def __post_init__(self):
        for name in ("p_max", "v_max", "t_max"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0.0):
                raise ValueError(f"MIT range {name} must be finite and > 0, got {value!r}")


AK80_9 = Ranges(12.5, 50.0, 18.0)


@dataclass(frozen=True)
class Command:
    p: float      # rad
    v: float      # rad/s
    kp: float     # Nm/rad
    kd: float     # Nm s/rad
    t: float      # feed-forward torque, Nm


@dataclass(frozen=True)
class Reply:
    motor: int    # the driver id in byte 0
    p: float      # rad
    v: float      # rad/s
    t: float      # torque (the firmware's current, scaled), Nm


def float_to_uint(x: float, x_min: float, x_max: float, bits: int) -> int:
    """The firmware's float_to_uint: clamp to [x_min, x_max], then truncate.  A NaN gives x_min's code 0."""
    if math.isnan(x):
        x = x_min
    x = min(max(x, x_min), x_max)
    top = (1 << bits) - 1
    return min(int((x - x_min) * top / (x_max - x_min)), top)


def uint_to_float(u: int, x_min: float, x_max: float, bits: int) -> float:
    return u * (x_max - x_min) / ((1 << bits) - 1) + x_min


def quantum(span: float, bits: int) -> float:
    """The step between two codes of a field of ``bits`` bits over ``span``."""
    return span / ((1 << bits) - 1)


def pack_command(motor: int, c: Command, r: Ranges) -> tuple[int, bytes]:
    """``(can_id, data)`` of a command to ``motor`` (1..0x7FF), fields clamped to the model's ranges."""
    p = float_to_uint(c.p, -r.p_max, r.p_max, P_BITS)
    v = float_to_uint(c.v, -r.v_max, r.v_max, V_BITS)
    kp = float_to_uint(c.kp, 0.0, KP_MAX, KP_BITS)
    kd = float_to_uint(c.kd, 0.0, KD_MAX, KD_BITS)
    t = float_to_uint(c.t, -r.t_max, r.t_max, T_BITS)
    return _id(motor), bytes((p >> 8, p & 0xFF, v >> 4, ((v & 0xF) << 4) | (kp >> 8), kp & 0xFF,
                              kd >> 4, ((kd & 0xF) << 4) | (t >> 8), t & 0xFF))


def torque_command(motor: int, t: float, r: Ranges) -> tuple[int, bytes]:
    """Pure torque mode: kp = kd = 0 (p and v then do not matter and are sent as 0)."""
    return pack_command(motor, Command(0.0, 0.0, 0.0, 0.0, t), r)


def unpack_command(can_id: int, data: bytes, r: Ranges) -> Command:
    """A command frame as the motor decodes it; a special frame is a FrameError here (see :func:`special_kind`)."""
    data = _expect(can_id, data, COMMAND_DLC)
    if data in SPECIAL:
        raise FrameError(can_id, f"special frame ({SPECIAL[data]}), not a command")
    p = (data[0] << 8) | data[1]
    v = (data[2] << 4) | (data[3] >> 4)
    kp = ((data[3] & 0xF) << 8) | data[4]
    kd = (data[5] << 4) | (data[6] >> 4)
    t = ((data[6] & 0xF) << 8) | data[7]
    return Command(uint_to_float(p, -r.p_max, r.p_max, P_BITS), uint_to_float(v, -r.v_max, r.v_max, V_BITS),
                   uint_to_float(kp, 0.0, KP_MAX, KP_BITS), uint_to_float(kd, 0.0, KD_MAX, KD_BITS),
                   uint_to_float(t, -r.t_max, r.t_max, T_BITS))


def pack_reply(master_id: int, motor: int, p: float, v: float, t: float, r: Ranges) -> tuple[int, bytes]:
    """``(can_id, data)`` of a motor's reply to the master at ``master_id``."""
    if not 0 <= motor <= 0xFF:
        raise ValueError(f"MIT driver id must be 0..255 (one byte), got {motor}")
    pi = float_to_uint(p, -r.p_max, r.p_max, P_BITS)
    vi = float_to_uint(v, -r.v_max, r.v_max, V_BITS)
    ti = float_to_uint(t, -r.t_max, r.t_max, T_BITS)
    return _id(master_id, low=0), bytes((motor, pi >> 8, pi & 0xFF, vi >> 4, ((vi & 0xF) << 4) | (ti >> 8),
                                         ti & 0xFF))


def reply_motor(can_id: int, data: bytes) -> int:
    """The driver id of a reply (byte 0), after its length is checked."""
    return _expect(can_id, data, REPLY_DLC)[0]


def unpack_reply(can_id: int, data: bytes, r: Ranges) -> Reply:
    data = _expect(can_id, data, REPLY_DLC)
    p = (data[1] << 8) | data[2]
    v = (data[3] << 4) | (data[4] >> 4)
    t = ((data[4] & 0xF) << 8) | data[5]
    return Reply(data[0], uint_to_float(p, -r.p_max, r.p_max, P_BITS),
                 uint_to_float(v, -r.v_max, r.v_max, V_BITS), uint_to_float(t, -r.t_max, r.t_max, T_BITS))


def special(motor: int, kind: str) -> tuple[int, bytes]:
    """An ``enter``, ``exit`` or ``zero`` frame to ``motor``."""
    frames = {v: k for k, v in SPECIAL.items()}
    if kind not in frames:
        raise ValueError(f"MIT special frame must be one of enter, exit, zero; got {kind!r}")
    return _id(motor), frames[kind]


def special_kind(can_id: int, data: bytes) -> str | None:
    """``enter``/``exit``/``zero`` for a special frame, None for a command; FrameError on a wrong DLC."""
    return SPECIAL.get(_expect(can_id, data, COMMAND_DLC))


def _expect(can_id: int, data, n: int) -> bytes:
    data = bytes(data)
    if len(data) != n:
        raise FrameError(can_id, f"payload of {len(data)} bytes, expected {n}")
    return data


def _id(value: int, low: int = 1) -> int:
    if not low <= value <= 0x7FF:
        raise ValueError(f"MIT CAN id must be {low}..0x7FF (11 bits), got {value}")
    return value
