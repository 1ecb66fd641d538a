"""CiA 301/402 frames: exact bytes of every frame can_servo sends and parses, and malformed ones."""
from __future__ import annotations

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from rtctl.drivers.can.cia402 import codec as co
from rtctl.drivers.can.cia402.master import EmcyRule


def hx(text: str) -> bytes:
    return bytes.fromhex(text)


# ------------------------------------------------------------------ golden frames sent by the master
@pytest.mark.parametrize("frame, cob_id, data", [
    (co.nmt(co.NMT_START, 1), 0x000, "01 01"),
    (co.nmt(co.NMT_STOP, 2), 0x000, "02 02"),
    (co.nmt(co.NMT_PRE_OPERATIONAL, 0), 0x000, "80 00"),
    (co.sync(), 0x080, ""),
    (co.heartbeat(127, co.OPERATIONAL), 0x77F, "05"),
    (co.sdo_download(1, co.MODES_OF_OPERATION, 0, 10, 1), 0x601, "2F 60 60 00 0A 00 00 00"),
    (co.sdo_download(2, co.PRODUCER_HEARTBEAT, 0, 20, 2), 0x602, "2B 17 10 00 14 00 00 00"),
    (co.sdo_download(1, co.CONSUMER_HEARTBEAT, 1, (127 << 16) | 100, 4), 0x601, "23 16 10 01 64 00 7F 00"),
    (co.sdo_download(1, co.TPDO_MAP, 1, 0x60410010, 4), 0x601, "23 00 1A 01 10 00 41 60"),
    (co.sdo_download(1, co.TPDO_COMM, 1, 0x181 | co.PDO_COB_INVALID, 4), 0x601, "23 00 18 01 81 01 00 80"),
    (co.sdo_download(1, co.MODES_OF_OPERATION, 0, -1, 1), 0x601, "2F 60 60 00 FF 00 00 00"),
    (co.sdo_upload(1, co.RATED_TORQUE, 0), 0x601, "40 76 60 00 00 00 00 00"),
    (co.rpdo1(2, co.CW_ENABLE_OPERATION, -123), 0x202, "0F 00 85 FF"),
    (co.rpdo1(1, co.CW_QUICK_STOP, 0), 0x201, "02 00 00 00"),
    (co.rpdo1(1, co.CW_DISABLE_VOLTAGE, 0), 0x201, "00 00 00 00"),
])
def test_frames_the_master_sends_have_these_exact_bytes(frame, cob_id, data):
    assert frame == (cob_id, hx(data))


# ------------------------------------------------------------------ golden frames the master parses
def test_tpdo1_is_statusword_then_position_little_endian():
    assert co.parse_tpdo1(0x181, hx("37 02 E8 03 00 00")) == (0x0237, 1000)
    assert co.parse_tpdo1(0x181, hx("18 02 FF FF FF FF")) == (0x0218, -1)


def test_tpdo2_is_velocity_then_torque_actual():
    assert co.parse_tpdo2(0x282, hx("60 F0 FF FF 2C 01")) == (-4000, 300)


def test_a_tpdo_padded_beyond_its_mapping_parses_from_its_mapped_bytes():
    assert co.parse_tpdo1(0x181, hx("37 02 E8 03 00 00 55 AA")) == (0x0237, 1000)
    assert co.parse_tpdo2(0x282, hx("60 F0 FF FF 2C 01 00")) == (-4000, 300)


def test_a_tpdo_shorter_than_its_mapping_names_both_lengths():
    with pytest.raises(co.FrameError, match="0x181: PDO of 4 bytes, its mapping needs 6"):
        co.parse_tpdo1(0x181, hx("37 02 E8 03"))


def test_an_expedited_upload_reply_carries_its_value():
    reply = co.parse_sdo_reply(0x581, hx("43 76 60 00 F0 49 02 00"))
    assert (reply.kind, reply.index, reply.subindex, int.from_bytes(reply.data, "little")) == \
        ("upload", 0x6076, 0, 150_000)
    assert co.parse_sdo_reply(0x581, hx("4F 61 60 00 0A 00 00 00")).data == b"\x0a"


def test_a_download_reply_and_an_abort_are_told_apart():
    assert co.parse_sdo_reply(0x582, hx("60 60 60 00 00 00 00 00")).kind == "download"
    abort = co.parse_sdo_reply(0x582, hx("80 60 60 00 30 00 09 06"))
    assert (abort.kind, abort.abort_code) == ("abort", co.ABORT_VALUE_RANGE)


def test_emcy_has_code_register_and_five_bytes():
    e = co.parse_emcy(0x081, hx("10 23 01 00 00 00 00 00"))
    assert (e.code, e.register, e.extra) == (0x2310, 0x01, bytes(5))
    assert co.emcy(1, 0x2310) == (0x081, hx("10 23 01 00 00 00 00 00"))


def test_heartbeat_states():
    assert co.parse_heartbeat(0x701, b"\x05") == co.OPERATIONAL
    assert co.parse_heartbeat(0x701, b"\x7f") == co.PRE_OPERATIONAL
    assert co.parse_heartbeat(0x701, b"\x84") == co.STOPPED           # toggle bit dropped


def test_frames_the_emulator_sends_round_trip_through_the_parsers():
    assert co.parse_sdo_request(*co.sdo_download(3, 0x6060, 0, 10, 1)).data == b"\x0a"
    assert co.parse_sdo_request(*co.sdo_upload(3, 0x6076, 0)).kind == "upload"
    assert co.sdo_upload_reply(1, 0x6076, 0, (150_000).to_bytes(4, "little")) == \
        (0x581, hx("43 76 60 00 F0 49 02 00"))
    assert co.sdo_abort(1, 0x1234, 5, co.ABORT_NO_OBJECT) == (0x581, hx("80 34 12 05 00 00 02 06"))
    assert co.tpdo1(1, 0x0237, 1000) == (0x181, hx("37 02 E8 03 00 00"))
    assert co.tpdo2(2, -4000, 300) == (0x282, hx("60 F0 FF FF 2C 01"))
    assert co.parse_nmt(*co.nmt(co.NMT_START, 0)) == (co.NMT_START, 0)


def test_pdo_mapping_entries_are_index_subindex_bits():
    assert co.pdo_mapping_entry(0x6041, 0, 16) == 0x60410010
    assert co.pdo_mapping_entry(0x6064, 0, 32) == 0x60640020


# ------------------------------------------------------------------ EMCY classes
@pytest.mark.parametrize("code, action", [
    (0x0000, "ignore"),                                   # error reset / no error
    (0x1000, "fault"), (0x2310, "fault"), (0x3210, "fault"), (0x4310, "fault"), (0x5530, "fault"),
    (0x6100, "fault"), (0x7305, "fault"), (0x8611, "fault"), (0xFF00, "fault"), (0xFF42, "fault"),
    (0x8110, "warn"), (0x8120, "warn"), (0x8130, "warn"), (0x8140, "warn"),      # communication
    (0x8250, "fault"),                                    # RPDO time-out: the drive dropped its command
    (0x9000, "fault"), (0xF001, "fault"), (0x0001, "fault"),                     # not a listed class: fault
])
def test_the_default_emcy_table_faults_on_the_drive_and_warns_on_communication(code, action):
    assert co.emcy_action(code) == action


def test_emcy_rules_are_tried_in_order_before_the_default_table():
    rules = (EmcyRule(0x8120, 0xFFFF, "fault"), EmcyRule(0x8100, 0xFF00, "ignore"), EmcyRule(0x2300, 0xFF00, "warn"))
    assert [co.emcy_action(c, rules) for c in (0x8120, 0x8110, 0x2310, 0x2110)] == ["fault", "ignore", "warn",
                                                                                     "fault"]


# ------------------------------------------------------------------ cycle objects
@pytest.mark.parametrize("period, value, index", [
    (0.0025, 25, -4), (0.001, 1, -3), (0.002, 2, -3), (0.0001, 1, -4), (0.00025, 25, -5), (1.0, 1, 0),
    (0.0033333, 33, -4),                                  # no u8 holds it exactly: the nearest, 3.3 ms
])
def test_the_interpolation_period_is_value_times_ten_to_the_index(period, value, index):
    assert co.interpolation_period(period) == (value, index)
    if period != 0.0033333:
        assert co.interpolation_seconds(value, index) == pytest.approx(period, rel=1e-12)


# ------------------------------------------------------------------ CiA 402 state machine
@pytest.mark.parametrize("statusword, state", [
    (0x0240, co.SWITCH_ON_DISABLED), (0x0231, co.READY_TO_SWITCH_ON), (0x0233, co.SWITCHED_ON),
    (0x0237, co.OPERATION_ENABLED), (0x0217, co.QUICK_STOP_ACTIVE), (0x0218, co.FAULT),
    (0x021F, co.FAULT_REACTION_ACTIVE), (0x0000, co.NOT_READY), (0x1637, co.OPERATION_ENABLED),
])
def test_statusword_decodes_to_the_power_state(statusword, state):
    assert co.drive_state(statusword) == state


def test_the_controlwords_lead_from_switch_on_disabled_to_operation_enabled():
    assert co.next_controlword(co.SWITCH_ON_DISABLED) == co.CW_SHUTDOWN
    assert co.next_controlword(co.READY_TO_SWITCH_ON) == co.CW_SWITCH_ON
    assert co.next_controlword(co.SWITCHED_ON) == co.CW_ENABLE_OPERATION
    assert co.next_controlword(co.OPERATION_ENABLED) is None


def test_a_fault_is_reset_only_on_request():
    with pytest.raises(ValueError, match="explicitly"):
        co.next_controlword(co.FAULT)
    assert co.next_controlword(co.FAULT, fault_reset=True) == co.CW_FAULT_RESET


def test_cob_ids_classify_by_function_and_node():
    assert co.function_of(0x181) == ("tpdo1", 1)
    assert co.function_of(0x77F) == ("heartbeat", 127)
    assert co.function_of(0x080) == ("sync", 0)
    assert co.function_of(0x7FF) == ("unknown", 0)            # function code 0xF is not predefined
    assert co.function_of(0x100) == ("unknown", 0)


def test_a_6_byte_frame_takes_103_bits_at_worst():
    assert co.frame_bits(6) == 44 + 48 + (34 + 48 - 1) // 4 + 3
    assert co.frame_bits(0) == 44 + 8 + 3


# ------------------------------------------------------------------ malformed
@pytest.mark.parametrize("parser, can_id, data", [
    (co.parse_tpdo1, 0x181, hx("37 02 E8 03 00")),
    (co.parse_tpdo2, 0x281, hx("60 F0 FF")),
    (co.parse_tpdo2, 0x281, bytes(9)),                              # longer than a classic frame
    (co.parse_emcy, 0x081, hx("10 23")),
    (co.parse_heartbeat, 0x701, b""),
    (co.parse_sdo_reply, 0x581, hx("43 76 60")),                    # truncated SDO reply
    (co.parse_sdo_reply, 0x581, hx("41 08 10 00 10 00 00 00")),     # segmented upload start
    (co.parse_heartbeat, 0x701, b"\x33"),                           # not an NMT state
])
def test_a_malformed_frame_raises_a_frame_error_naming_its_id(parser, can_id, data):
    with pytest.raises(co.FrameError, match=f"0x{can_id:03X}"):
        parser(can_id, data)


PARSERS = (co.parse_tpdo1, co.parse_tpdo2, co.parse_rpdo1, co.parse_emcy, co.parse_heartbeat, co.parse_sdo_reply,
           co.parse_sdo_request, co.parse_nmt)


@settings(max_examples=300, deadline=None)
@given(can_id=st.integers(0, 0x7FF), data=st.binary(max_size=8))
def test_any_frame_either_parses_or_raises_a_frame_error(can_id, data):
    co.function_of(can_id)
    for parse in PARSERS:
        try:
            parse(can_id, data)
        except co.FrameError as exc:
            assert exc.can_id == can_id


@given(torque=st.integers(-10**6, 10**6))
def test_a_target_torque_beyond_int16_saturates(torque):
    _, data = co.rpdo1(1, co.CW_ENABLE_OPERATION, torque)
    assert co.parse_rpdo1(0x201, data)[1] == min(max(torque, -32768), 32767)
