"""MIT / mini-cheetah frames: exact bytes, round trips within one quantum, malformed frames."""
from __future__ import annotations

import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from rtctl.drivers.can.frames import FrameError
from rtctl.drivers.can.mit import codec as mit

AK = mit.AK80_9                                      # p 12.5 rad, v 50 rad/s, t 18 Nm


def hx(text: str) -> bytes:
    return bytes.fromhex(text)


# ------------------------------------------------------------------ golden frames
@pytest.mark.parametrize("frame, can_id, data", [
    # the well-known "zero command": mid-range p, v, t, no gains
    (mit.torque_command(1, 0.0, AK), 0x001, "7F FF 7F F0 00 00 07 FF"),
    (mit.pack_command(2, mit.Command(12.5, -50.0, 500.0, 5.0, 18.0), AK), 0x002, "FF FF 00 0F FF FF FF FF"),
    (mit.pack_command(3, mit.Command(-12.5, 50.0, 0.0, 0.0, -18.0), AK), 0x003, "00 00 FF F0 00 00 00 00"),
    # p 35388 = 0x8A3C, v 2129 = 0x851, kp 81 = 0x051, kd 819 = 0x333, t 2388 = 0x954 (truncated)
    (mit.pack_command(1, mit.Command(1.0, 2.0, 10.0, 1.0, 3.0), AK), 0x001, "8A 3C 85 10 51 33 39 54"),
    # out of range: clamped, as the firmware does; NaN is the field's minimum
    (mit.pack_command(1, mit.Command(99.0, -99.0, 9e9, -1.0, math.nan), AK), 0x001, "FF FF 00 0F FF 00 00 00"),
    (mit.special(1, "enter"), 0x001, "FF FF FF FF FF FF FF FC"),
    (mit.special(7, "exit"), 0x007, "FF FF FF FF FF FF FF FD"),
    (mit.special(1, "zero"), 0x001, "FF FF FF FF FF FF FF FE"),
    (mit.pack_reply(0, 1, 0.0, 0.0, 0.0, AK), 0x000, "01 7F FF 7F F7 FF"),
    (mit.pack_reply(0x10, 2, 12.5, -50.0, 18.0, AK), 0x010, "02 FF FF 00 0F FF"),
])
def test_frames_have_these_exact_bytes(frame, can_id, data):
    assert frame == (can_id, hx(data))


def test_a_reply_decodes_its_bit_fields():
    r = mit.unpack_reply(0x000, hx("02 FF FF 00 0F FF"), AK)
    assert (r.motor, r.p, r.v, r.t) == (2, 12.5, -50.0, 18.0)
    r = mit.unpack_reply(0x000, hx("05 00 00 FF F0 00"), AK)
    assert (r.motor, r.p, r.v, r.t) == (5, -12.5, 50.0, -18.0)


def test_a_command_decodes_as_the_motor_does():
    c = mit.unpack_command(0x001, hx("8A 3C 85 10 51 33 39 54"), AK)
    assert c.p == pytest.approx(35388 * 25 / 65535 - 12.5)
    assert c.v == pytest.approx(2129 * 100 / 4095 - 50)
    assert c.kp == pytest.approx(81 * 500 / 4095) and c.kd == pytest.approx(819 * 5 / 4095)
    assert c.t == pytest.approx(2388 * 36 / 4095 - 18)


def test_zero_torque_is_not_exactly_representable():
    """12 bits over [-t_max, t_max] have no code for 0: truncation gives minus half a quantum."""
    t = mit.unpack_command(*mit.torque_command(1, 0.0, AK), AK).t
    assert -mit.quantum(36.0, 12) < t < 0.0
    assert t == pytest.approx(-0.5 * mit.quantum(36.0, 12))


def test_special_frames_are_told_from_commands():
    assert mit.special_kind(1, mit.ENTER_MOTOR_MODE) == "enter"
    assert mit.special_kind(1, mit.EXIT_MOTOR_MODE) == "exit"
    assert mit.special_kind(1, mit.SET_ZERO) == "zero"
    assert mit.special_kind(1, hx("7F FF 7F F0 00 00 07 FF")) is None
    with pytest.raises(FrameError, match="special frame"):
        mit.unpack_command(1, mit.EXIT_MOTOR_MODE, AK)


def test_wrong_lengths_are_frame_errors_naming_the_can_id():
    with pytest.raises(FrameError, match=r"CAN id 0x000: payload of 5 bytes, expected 6"):
        mit.unpack_reply(0x000, bytes(5), AK)
    with pytest.raises(FrameError, match=r"CAN id 0x003: payload of 7 bytes, expected 8"):
        mit.unpack_command(0x003, bytes(7), AK)
    with pytest.raises(FrameError, match=r"CAN id 0x001"):
        mit.special_kind(0x001, b"")


def test_ids_and_ranges_out_of_bounds_are_value_errors():
    with pytest.raises(ValueError):
        mit.torque_command(0, 0.0, AK)               # 0 is the master's
    with pytest.raises(ValueError):
        mit.pack_reply(0, 256, 0.0, 0.0, 0.0, AK)    # the driver id is one byte
    with pytest.raises(ValueError):
        mit.Ranges(0.0, 1.0, 1.0)
    with pytest.raises(ValueError):
        mit.special(1, "reboot")


# ------------------------------------------------------------------ round trips
ranges = st.builds(mit.Ranges, st.floats(0.1, 100.0), st.floats(0.1, 500.0), st.floats(0.1, 500.0))


@settings(max_examples=200, deadline=None)
@given(ranges, st.floats(0, 1), st.floats(0, 1), st.floats(0, 1), st.floats(0, 1), st.floats(0, 1))
def test_a_command_round_trips_within_one_quantum_and_never_above(r, fp, fv, fkp, fkd, ft):
    c = mit.Command(r.p_max * (2 * fp - 1), r.v_max * (2 * fv - 1), 500.0 * fkp, 5.0 * fkd, r.t_max * (2 * ft - 1))
    d = mit.unpack_command(*mit.pack_command(1, c, r), r)
    for got, want, span, bits in ((d.p, c.p, 2 * r.p_max, 16), (d.v, c.v, 2 * r.v_max, 12),
                                  (d.kp, c.kp, 500.0, 12), (d.kd, c.kd, 5.0, 12), (d.t, c.t, 2 * r.t_max, 12)):
        q = mit.quantum(span, bits)
        assert want - q * (1 + 1e-9) <= got <= want + q * 1e-9


@settings(max_examples=200, deadline=None)
@given(ranges, st.integers(0, 255), st.floats(-1, 1), st.floats(-1, 1), st.floats(-1, 1))
def test_a_reply_round_trips_within_one_quantum(r, motor, fp, fv, ft):
    p, v, t = r.p_max * fp, r.v_max * fv, r.t_max * ft
    d = mit.unpack_reply(*mit.pack_reply(0, motor, p, v, t, r), r)
    assert d.motor == motor
    assert abs(d.p - p) <= mit.quantum(2 * r.p_max, 16) * (1 + 1e-9)
    assert abs(d.v - v) <= mit.quantum(2 * r.v_max, 12) * (1 + 1e-9)
    assert abs(d.t - t) <= mit.quantum(2 * r.t_max, 12) * (1 + 1e-9)


@settings(max_examples=100, deadline=None)
@given(st.integers(0, 0xFFFF), st.integers(0, 0xFFF), st.integers(0, 0xFFF))
def test_a_decoded_code_encodes_back_to_itself_or_one_below(p, v, t):
    """The firmware truncates: a decoded value a rounding error below its code re-encodes one code lower."""
    data = bytes((9, p >> 8, p & 0xFF, v >> 4, ((v & 0xF) << 4) | (t >> 8), t & 0xFF))
    d = mit.unpack_reply(0, data, AK)
    again = mit.pack_reply(0, d.motor, d.p, d.v, d.t, AK)[1]
    fields = lambda b: ((b[1] << 8) | b[2], (b[3] << 4) | (b[4] >> 4), ((b[4] & 0xF) << 8) | b[5])
    for code, back in zip(fields(data), fields(again)):
        assert back in (code, code - 1)


# ------------------------------------------------------------------ malformed frames
@settings(max_examples=300, deadline=None)
@given(st.integers(0, 0x7FF), st.binary(max_size=12))
def test_any_payload_decodes_or_raises_frame_error_never_anything_else(can_id, data):
    for decode in (lambda: mit.unpack_reply(can_id, data, AK), lambda: mit.reply_motor(can_id, data),
                   lambda: mit.unpack_command(can_id, data, AK), lambda: mit.special_kind(can_id, data)):
        try:
            decode()
        except FrameError as exc:
            assert f"0x{can_id:03X}" in str(exc)
