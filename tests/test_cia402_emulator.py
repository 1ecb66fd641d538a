"""The CiA 402 drive emulator on a python-can virtual bus, spoken to frame by frame."""
from __future__ import annotations

import contextlib
import itertools
import time
from collections import Counter
from pathlib import Path

import can
import canopen
import pytest
from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st

from rtctl.drivers.can.cia402 import codec as co
from rtctl.emulators.cia402 import FAULT_KINDS, SYNC_COUNT_INDEX, inject_over_can
from rtctl.tools.emulate import build_emulator

from support import wait_for

REPO = Path(__file__).resolve().parents[1]
CAN_VIRTUAL = REPO / "config" / "can_virtual.yaml"
_channels = itertools.count()


class Client:
    """The test's end of the bus: send frames, wait for the emulator's answers."""

    def __init__(self, channel: str):
        self.bus = can.Bus(interface="virtual", channel=channel)

    def send(self, frame) -> None:
        cob_id, data = frame
        self.bus.send(can.Message(arbitration_id=cob_id, data=data, is_extended_id=False))

    def expect(self, cob_id: int, timeout: float = 2.0) -> bytes:
        """The payload of the next frame with ``cob_id`` (others are skipped)."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            msg = self.bus.recv(deadline - time.monotonic())
            if msg is not None and msg.arbitration_id == cob_id:
                return bytes(msg.data)
        raise AssertionError(f"no frame 0x{cob_id:03X} within {timeout} s")

    def sdo(self, frame) -> co.SdoReply:
        self.send(frame)
        return co.parse_sdo_reply(0x580 + (frame[0] - 0x600), self.expect(frame[0] - 0x80))

    def write(self, node, index, sub, value, size) -> co.SdoReply:
        return self.sdo(co.sdo_download(node, index, sub, value, size))

    def close(self):
        self.bus.shutdown()


@contextlib.contextmanager
def rig_with(*overrides: str):
    """An emulator of arm A's two drives (nodes 1, 2) on a virtual bus of its own, with ``overrides``
    of the run file, and a client."""
    channel = f"emu_test_{next(_channels)}_{time.monotonic_ns()}"
    emulator = build_emulator(CAN_VIRTUAL, [f"driver.bus.channel={channel}", *overrides]).start()
    client = Client(channel)
    try:
        yield emulator, client
    finally:
        client.close()
        emulator.stop()


@pytest.fixture
def rig():
    with rig_with() as both:
        yield both


def map_and_start(client: Client, node: int = 1, rpdo_type: int = 1) -> None:
    """The master's PDO set-up, reduced: TPDO1/2 and RPDO1 as in rtctl.drivers.can.cia402.codec, by
    CiA 301's procedure (PDO invalid, sub 0 = 0, the entries, sub 0 = their number, PDO valid), then NMT start."""
    def write(*args):
        reply = client.write(node, *args)
        assert reply.kind == "download", (args, reply)

    for comm, mapping, used, base in ((co.TPDO_COMM, co.TPDO_MAP, (co.TPDO1_MAP, co.TPDO2_MAP), co.TPDO_BASE),
                                      (co.RPDO_COMM, co.RPDO_MAP, (co.RPDO1_MAP,), co.RPDO_BASE)):
        for p, entries in enumerate(used):
            write(comm + p, 1, (base[p] + node) | co.PDO_COB_INVALID, 4)
            write(mapping + p, 0, 0, 1)
            for sub, (index, s, bits) in enumerate(entries, start=1):
                write(mapping + p, sub, co.pdo_mapping_entry(index, s, bits), 4)
            write(mapping + p, 0, len(entries), 1)
            write(comm + p, 2, rpdo_type if comm == co.RPDO_COMM else 1, 1)
            write(comm + p, 1, base[p] + node, 4)
    write(co.MODES_OF_OPERATION, 0, 10, 1)
    client.send(co.nmt(co.NMT_START, node))


def sync_tpdo1(client: Client, node: int = 1) -> tuple[int, int]:
    client.send(co.sync())
    return co.parse_tpdo1(0x180 + node, client.expect(0x180 + node))


def enable(client: Client, node: int = 1) -> None:
    for cw in (co.CW_SHUTDOWN, co.CW_SWITCH_ON, co.CW_ENABLE_OPERATION):
        client.send(co.rpdo1(node, cw, 0))
        sync_tpdo1(client, node)


# ------------------------------------------------------------------ SDO server
def test_the_rated_torque_reads_back_in_mnm(rig):
    _, client = rig
    reply = client.sdo(co.sdo_upload(1, co.RATED_TORQUE, 0))
    assert int.from_bytes(reply.data, "little") == 150_000          # arm A's shoulder limit, 150 Nm


def test_mode_10_is_displayed_in_0x6061_after_writing_0x6060(rig):
    _, client = rig
    assert client.write(2, co.MODES_OF_OPERATION, 0, 10, 1).kind == "download"
    assert client.sdo(co.sdo_upload(2, co.MODES_OF_OPERATION_DISPLAY, 0)).data == b"\x0a"


def test_an_unknown_object_is_answered_with_an_abort(rig):
    _, client = rig
    reply = client.sdo(co.sdo_upload(1, 0x5FFF, 0))
    assert (reply.kind, reply.abort_code) == ("abort", co.ABORT_NO_OBJECT)
    for index, sub in ((co.STATUSWORD, 5), (co.TPDO_COMM, 7)):          # a variable's, a record's
        assert client.sdo(co.sdo_upload(1, index, sub)).abort_code == co.ABORT_NO_SUBINDEX
    assert client.write(1, co.CONTROLWORD, 1, 6, 2).abort_code == co.ABORT_NO_SUBINDEX


def test_writing_a_read_only_object_or_the_wrong_size_is_aborted(rig):
    _, client = rig
    assert client.write(1, co.STATUSWORD, 0, 0, 2).abort_code == co.ABORT_READ_ONLY
    assert client.write(1, co.PRODUCER_HEARTBEAT, 0, 20, 4).abort_code == co.ABORT_LENGTH


def test_a_segmented_download_to_a_read_only_object_or_a_truncated_request_is_aborted_and_nothing_breaks(rig):
    _, client = rig
    client.send((0x601, bytes.fromhex("21 00 10 00 04 00 00 00")))        # segmented download start, 0x1000
    reply = co.parse_sdo_reply(0x581, client.expect(0x581))
    assert (reply.kind, reply.abort_code) == ("abort", co.ABORT_READ_ONLY)  # at once, not after the segments
    client.send((0x601, bytes.fromhex("40 00 10")))                       # truncated
    assert co.parse_sdo_reply(0x581, client.expect(0x581)).kind == "abort"
    client.send((0x601, bytes.fromhex("60 00 10 00 00 00 00 00")))        # an upload segment, no transfer
    assert co.parse_sdo_reply(0x581, client.expect(0x581)).abort_code == co.ABORT_COMMAND
    client.send((0x601, bytes.fromhex("A4 00 10 00 7F 00 00 00")))        # block upload: not supported
    assert co.parse_sdo_reply(0x581, client.expect(0x581)).abort_code == co.ABORT_COMMAND
    assert client.sdo(co.sdo_upload(1, co.DEVICE_TYPE, 0)).kind == "upload"


@contextlib.contextmanager
def canopen_client(emulator):
    """canopen's SDO client on the emulator's virtual channel: node 1 and node 2 as RemoteNodes."""
    network = canopen.Network()
    network.connect(interface="virtual", channel=emulator.drive_options.bus["channel"])
    try:
        yield [network.add_node(node, canopen.ObjectDictionary()) for node in (1, 2)]
    finally:
        network.disconnect()


def test_an_object_longer_than_4_bytes_is_uploaded_in_segments(rig):
    """0x2002 (UNSIGNED64, the SYNCs a drive heard) through canopen's client: a segmented upload."""
    emulator, client = rig
    for _ in range(3):
        client.send(co.sync())
    with canopen_client(emulator) as (one, two):
        assert wait_for(lambda: emulator.counters["sync"] == 3)
        assert one.sdo.upload(SYNC_COUNT_INDEX, 0) == (3).to_bytes(8, "little")
        assert int.from_bytes(two.sdo.upload(SYNC_COUNT_INDEX, 0), "little") == 3
        assert one.sdo.upload(co.DEVICE_TYPE, 0) == (0x0002_0192).to_bytes(4, "little")    # expedited after it


def test_a_segmented_download_is_taken_like_an_expedited_one(rig):
    emulator, _ = rig
    with canopen_client(emulator) as (one, _):
        one.sdo.download(co.CYCLE_PERIOD, 0, (2500).to_bytes(4, "little"), force_segment=True)
        one.sdo.download(co.MODES_OF_OPERATION, 0, bytes((10,)), force_segment=True)
        with pytest.raises(canopen.SdoAbortedError) as err:
            one.sdo.download(co.PRODUCER_HEARTBEAT, 0, bytes(4), force_segment=True)     # 4 bytes to a u16
    assert err.value.code == co.ABORT_LENGTH
    assert emulator.drives[0].get(co.CYCLE_PERIOD) == 2500
    assert emulator.drives[0].get(co.MODES_OF_OPERATION_DISPLAY) == 10                 # with its effect


def test_an_expedited_download_of_unindicated_size_writes_the_objects_size(rig):
    _, client = rig
    client.send((0x601, bytes((0x22,)) + bytes.fromhex("17 10 00") + (25).to_bytes(4, "little")))
    assert co.parse_sdo_reply(0x581, client.expect(0x581)).kind == "download"
    assert int.from_bytes(client.sdo(co.sdo_upload(1, co.PRODUCER_HEARTBEAT, 0)).data, "little") == 25


def test_pdo_mapping_follows_cia_301s_procedure(rig):
    _, client = rig
    entry = co.pdo_mapping_entry
    assert client.write(1, co.TPDO_MAP, 0, 0, 1).abort_code == co.ABORT_UNSUPPORTED_ACCESS      # PDO valid
    client.write(1, co.TPDO_COMM, 1, 0x181 | co.PDO_COB_INVALID, 4)
    assert client.write(1, co.TPDO_COMM, 1, 0x1FFF_FFFF & ~co.PDO_COB_INVALID | 1 << 29, 4).abort_code == \
        co.ABORT_VALUE_RANGE                                                                   # 29-bit CAN-ID
    assert client.write(1, co.TPDO_MAP, 0, 2, 1).abort_code == 0x0604_0041                    # sub 2 is empty
    assert client.write(1, co.TPDO_MAP, 1, entry(co.STATUSWORD, 0, 16), 4).kind == "download"
    assert client.write(1, co.TPDO_MAP, 0, 1, 1).kind == "download"
    assert client.write(1, co.TPDO_MAP, 1, entry(co.STATUSWORD, 0, 16), 4).abort_code == \
        co.ABORT_UNSUPPORTED_ACCESS                                                            # sub 0 not 0
    client.write(1, co.TPDO_MAP, 0, 0, 1)
    for wrong in (entry(co.MAX_TORQUE, 0, 16),            # PDOMapping=0 in the EDS
                  entry(co.STATUSWORD, 0, 32),            # not its length
                  entry(0x5FFF, 0, 16)):                  # no such object
        assert client.write(1, co.TPDO_MAP, 1, wrong, 4).abort_code == 0x0604_0041, hex(wrong)
    assert client.write(1, co.RPDO_MAP, 0, 0, 1).abort_code == co.ABORT_UNSUPPORTED_ACCESS      # RPDO1 valid
    for sub in (1, 2, 3):
        client.write(1, co.TPDO_MAP, sub, entry(co.POSITION_ACTUAL, 0, 32), 4)
    assert client.write(1, co.TPDO_MAP, 0, 3, 1).abort_code == 0x0604_0042                    # 96 bits
    assert client.write(1, co.TPDO_MAP, 0, 2, 1).kind == "download"
    client.write(1, co.TPDO_COMM, 2, 1, 1)                                                    # every SYNC
    client.write(1, co.TPDO_COMM, 1, 0x181, 4)
    assert client.write(1, co.TPDO_COMM, 1, 0x191, 4).abort_code == co.ABORT_VALUE_RANGE      # valid: keeps its id
    client.send(co.nmt(co.NMT_START, 1))
    client.send(co.sync())
    assert len(client.expect(0x181)) == 8                                                      # two positions


def test_nmt_reset_puts_the_objects_back_to_their_power_on_values():
    with rig_with("emulator.max_torque_permille=800") as (emulator, client):
        client.write(1, co.PRODUCER_HEARTBEAT, 0, 0, 2)
        client.write(1, co.CYCLE_PERIOD, 0, 2500, 4)
        client.write(1, co.MAX_TORQUE, 0, 300, 2)
        client.send(co.nmt(co.NMT_RESET_COMMUNICATION, 1))
        assert co.parse_heartbeat(0x701, client.expect(0x701)) == co.BOOT_UP
        drive = emulator.drives[0]
        assert (drive.get(co.CYCLE_PERIOD), drive.get(co.MAX_TORQUE)) == (0, 300)    # communication area only
        client.send(co.nmt(co.NMT_RESET_NODE, 1))
        client.expect(0x701)
        assert drive.get(co.MAX_TORQUE) == 800                                      # the run's power-on value


# ------------------------------------------------------------------ NMT, PDOs, heartbeat
def test_the_drive_produces_heartbeats_once_0x1017_is_set(rig):
    _, client = rig
    client.write(2, co.PRODUCER_HEARTBEAT, 0, 10, 2)
    assert co.parse_heartbeat(0x702, client.expect(0x702)) == co.PRE_OPERATIONAL
    client.send(co.nmt(co.NMT_START, 2))
    deadline = time.monotonic() + 2
    while co.parse_heartbeat(0x702, client.expect(0x702)) != co.OPERATIONAL:
        assert time.monotonic() < deadline


def test_no_pdos_before_nmt_start(rig):
    emulator, client = rig
    client.send(co.sync())
    with pytest.raises(AssertionError):
        client.expect(0x181, timeout=0.2)
    assert emulator.steps == 0                                         # the arm waits too


def test_the_power_state_machine_reaches_operation_enabled_by_rpdo(rig):
    emulator, client = rig
    map_and_start(client)
    sw, _ = sync_tpdo1(client)
    assert co.drive_state(sw) == co.SWITCH_ON_DISABLED
    enable(client)
    sw, _ = sync_tpdo1(client)
    assert co.drive_state(sw) == co.OPERATION_ENABLED
    assert emulator.drives[0].events[-1] == "switched on -> operation enabled"


def test_a_synchronous_command_acts_at_the_next_sync(rig):
    emulator, client = rig
    map_and_start(client)
    enable(client)
    client.send(co.rpdo1(1, co.CW_ENABLE_OPERATION, 100))
    time.sleep(0.05)
    assert emulator.drives[0].joint_torque() == 0.0
    sync_tpdo1(client)
    assert emulator.drives[0].joint_torque() == pytest.approx(15.0)  # 100 per-mille of 150 Nm


def test_the_drive_limits_its_torque_to_0x6072(rig):
    emulator, client = rig
    map_and_start(client)
    client.write(1, co.MAX_TORQUE, 0, 200, 2)
    enable(client)
    client.send(co.rpdo1(1, co.CW_ENABLE_OPERATION, 900))
    sync_tpdo1(client)
    assert emulator.drives[0].joint_torque() == pytest.approx(30.0)  # 200 per-mille of 150 Nm


def test_without_commands_the_drive_zeroes_its_torque_and_sends_emcy(rig):
    emulator, client = rig
    map_and_start(client)
    enable(client)
    client.send(co.rpdo1(1, co.CW_ENABLE_OPERATION, 100))
    sync_tpdo1(client)
    timeout_syncs = emulator.drives[0].timeout_syncs                 # 0.05 s at 2.5 ms: 20
    for _ in range(timeout_syncs):
        sync_tpdo1(client)
    assert co.parse_emcy(0x081, client.expect(0x081)).code == co.EMCY_PDO_TIMEOUT
    assert emulator.drives[0].joint_torque() == 0.0


def test_the_tpdos_report_position_in_counts_and_velocity_in_counts_per_second(rig):
    emulator, client = rig
    map_and_start(client)
    client.send(co.sync())
    _, pos = co.parse_tpdo1(0x181, client.expect(0x181))
    vel, torque = co.parse_tpdo2(0x281, client.expect(0x281))
    assert (pos, vel, torque) == (0, 0, 0)                          # at rest, hanging down, no torque


def test_a_geared_drive_puts_ratio_times_efficiency_times_its_motor_torque_on_the_joint():
    with rig_with("emulator.gear_ratio=[10, 1]", "emulator.gear_efficiency=[0.9, 1]",
                  "emulator.rated_torque=[5, 15]", "emulator.max_torque_permille=3500") as (emulator, client):
        map_and_start(client)
        enable(client)
        client.send(co.rpdo1(1, co.CW_ENABLE_OPERATION, 2000))
        sync_tpdo1(client)                                                             # it acts at this SYNC
        assert emulator.drives[0].joint_torque() == pytest.approx(2.0 * 5.0 * 10 * 0.9)   # 90 Nm at the joint
        sync_tpdo1(client)
        assert co.parse_tpdo2(0x281, client.expect(0x281))[1] == 2000                      # 0x6077: the motor's


def test_the_rated_torque_defaults_to_the_joints_limit_over_the_gear():
    with rig_with("emulator.gear_ratio=[10, 1]", "emulator.gear_efficiency=[0.9, 1]") as (_, client):
        reply = client.sdo(co.sdo_upload(1, co.RATED_TORQUE, 0))
        assert int.from_bytes(reply.data, "little") == round(150_000 / 9)         # mNm


def test_padded_tpdos_are_8_bytes_with_the_mapped_bytes_first():
    with rig_with("emulator.pad_tpdos=true") as (_, client):
        map_and_start(client)
        client.send(co.sync())
        data = client.expect(0x181)
        assert len(data) == 8 and co.parse_tpdo1(0x181, data[:6]) == (co.STATUSWORD_OF[co.SWITCH_ON_DISABLED], 0)


def test_short_tpdos_lose_their_last_two_bytes():
    with rig_with() as (emulator, client):
        map_and_start(client)
        emulator.inject("short_tpdo", joint=1)
        client.send(co.sync())
        assert (len(client.expect(0x181)), len(client.expect(0x281))) == (4, 4)


def test_a_drive_refusing_enable_stays_switched_on():
    with rig_with() as (emulator, client):
        map_and_start(client)
        emulator.inject("refuse_enable", joint=1)
        enable(client)
        assert co.drive_state(sync_tpdo1(client)[0]) == co.SWITCHED_ON


@pytest.mark.parametrize("option, state", [(0, co.OPERATION_ENABLED), (1, co.FAULT), (2, co.SWITCH_ON_DISABLED),
                                           (3, co.SWITCH_ON_DISABLED)])
def test_nmt_stop_does_what_the_abort_connection_option_0x6007_says(option, state):
    with rig_with(f"emulator.abort_connection_option={option}") as (emulator, client):
        map_and_start(client)
        enable(client)
        client.send(co.nmt(co.NMT_STOP, 1))
        drive = emulator.drives[0]
        assert wait_for(lambda: drive.nmt == co.STOPPED)
        assert drive.state == state
        assert drive.received[-1] == ("nmt", co.NMT_STOP)


def test_a_drive_records_what_it_received_repeats_once():
    with rig_with() as (emulator, client):
        map_and_start(client)
        enable(client)
        for _ in range(3):
            client.send(co.rpdo1(1, co.CW_ENABLE_OPERATION, 0))
            sync_tpdo1(client)
        assert emulator.drives[0].received == [("nmt", co.NMT_START), ("cw", co.CW_SHUTDOWN),
                                               ("cw", co.CW_SWITCH_ON), ("cw", co.CW_ENABLE_OPERATION)]


def test_the_cycle_objects_are_there_unless_the_drive_lacks_them():
    with rig_with("emulator.missing_objects=[0x60C2]") as (_, client):
        assert client.write(1, co.CYCLE_PERIOD, 0, 2500, 4).kind == "download"
        assert int.from_bytes(client.sdo(co.sdo_upload(1, co.CYCLE_PERIOD, 0)).data, "little") == 2500
        assert client.write(1, co.INTERPOLATION_PERIOD, 1, 25, 1).abort_code == co.ABORT_NO_OBJECT


def test_a_drive_with_a_fixed_interpolation_index_acknowledges_another_and_keeps_its_own():
    with rig_with("emulator.interpolation_index=-3") as (_, client):
        assert client.write(1, co.INTERPOLATION_PERIOD, 2, -4, 1).kind == "download"
        assert client.sdo(co.sdo_upload(1, co.INTERPOLATION_PERIOD, 2)).data == (-3).to_bytes(1, "little", signed=True)


# ------------------------------------------------------------------ faults on command
def test_a_fault_commanded_over_sdo_puts_the_drive_in_fault_with_emcy(rig):
    emulator, client = rig
    map_and_start(client)
    enable(client)
    inject_over_can(client.bus, 1, "fault")
    assert co.parse_emcy(0x081, client.expect(0x081)).code == co.EMCY_OVERCURRENT
    sw, _ = sync_tpdo1(client)
    assert co.drive_state(sw) == co.FAULT


def test_a_fault_is_left_only_by_a_fault_reset(rig):
    emulator, client = rig
    map_and_start(client)
    emulator.inject("fault", joint=1)
    for cw in (co.CW_SHUTDOWN, co.CW_ENABLE_OPERATION):
        client.send(co.rpdo1(1, cw, 0))
        assert co.drive_state(sync_tpdo1(client)[0]) == co.FAULT
    client.send(co.rpdo1(1, co.CW_FAULT_RESET, 0))
    sync_tpdo1(client)
    assert co.drive_state(sync_tpdo1(client)[0]) == co.SWITCH_ON_DISABLED


def expect_error_frame(client: Client) -> None:
    deadline = time.monotonic() + 2
    while True:
        msg = client.bus.recv(deadline - time.monotonic())
        assert msg is not None
        if msg.is_error_frame:
            return


def test_bus_off_sends_an_error_frame_then_silence_for_its_duration(rig):
    emulator, client = rig
    map_and_start(client, 1)
    map_and_start(client, 2)
    emulator.inject("bus_off", joint=1, duration=60.0)
    expect_error_frame(client)
    client.send(co.sync())
    client.expect(0x182)                                           # the other drive still answers
    with pytest.raises(AssertionError):
        client.expect(0x181, timeout=0.2)
    client.send(co.sdo_upload(1, co.STATUSWORD, 0))                # it hears nothing either
    with pytest.raises(AssertionError):
        client.expect(0x581, timeout=0.2)
    assert emulator.record()["drives"][0]["bus_off"] is True


def test_a_drive_back_from_bus_off_has_reset_its_communication_and_is_still_in_fault(rig):
    """Without a duration it is back after the default restart time: boot-up, EMCY 0x8140, Pre-operational
    with the power-on PDOs and heartbeat, its power stage in Fault (a fault reset leaves it)."""
    emulator, client = rig
    map_and_start(client, 1)
    enable(client, 1)
    emulator.inject("bus_off", joint=1)
    expect_error_frame(client)
    assert client.expect(0x701) == bytes((co.BOOT_UP,))
    emcy = co.parse_emcy(0x081, client.expect(0x081))
    assert (emcy.code, emcy.register) == (0x8140, 0x11)         # recovered from bus-off; generic + communication
    drive = emulator.drives[0]
    assert drive.nmt == co.PRE_OPERATIONAL and drive.state == co.FAULT
    assert drive.get(co.TPDO_MAP, 0) == 0 and drive.get(co.RPDO_MAP, 0) == 0     # the EDS's mappings, not ours
    assert drive.get(co.PRODUCER_HEARTBEAT) == 0 and drive.get(co.CONSUMER_HEARTBEAT, 1) == 0
    assert int.from_bytes(client.sdo(co.sdo_upload(1, co.ERROR_CODE, 0)).data, "little") == 0x8140
    statusword = int.from_bytes(client.sdo(co.sdo_upload(1, co.STATUSWORD, 0)).data, "little")
    assert co.drive_state(statusword) == co.FAULT
    assert emulator.record()["drives"][0]["bus_off"] is False


def test_a_bus_off_commanded_over_sdo_lasts_its_parameter(rig):
    emulator, client = rig
    inject_over_can(client.bus, 1, "bus_off", 0.05)
    expect_error_frame(client)
    assert client.expect(0x701) == bytes((co.BOOT_UP,))
    assert emulator.drives[0].events[-2:] == ["bus-off", "recovered from bus-off"]


def test_delayed_tpdos_come_late_and_all_of_them_while_the_drive_goes_on_answering(rig):
    """A delay holds no thread: each SYNC's TPDOs queue and leave when due, the other drive's and the SDO
    server's answers do not wait for them, and once the delay's duration is over the TPDOs are prompt again."""
    emulator, client = rig
    map_and_start(client, 1)
    map_and_start(client, 2)
    emulator.inject("delay_tpdo", joint=1, duration=2.5 * emulator.period, delay=0.3)   # the next 2 SYNCs
    for _ in range(4):
        client.send(co.sync())
        client.expect(0x182)                                       # the other drive answers at once
    assert client.sdo(co.sdo_upload(1, co.STATUSWORD, 0)).kind == "upload"     # and so does its SDO server
    late = Counter()
    deadline = time.monotonic() + 3.0
    while sum(late.values()) < 4 and time.monotonic() < deadline:
        msg = client.bus.recv(0.1)
        if msg is not None and msg.arbitration_id in (0x181, 0x281):
            late[msg.arbitration_id] += 1
    assert late == {0x181: 2, 0x281: 2}                            # the 2 delayed SYNCs' TPDOs: none lost
    client.send(co.sync())
    client.expect(0x181, timeout=0.2)                              # the delay is over: prompt again


def test_a_scheduled_fault_happens_at_its_time(tmp_path):
    channel = f"emu_sched_{time.monotonic_ns()}"
    sets = [f"driver.bus.channel={channel}", "emulator.faults=[{kind: emcy, at: 0.01}]"]
    with build_emulator(CAN_VIRTUAL, sets) as emulator:
        client = Client(channel)
        map_and_start(client)
        for _ in range(3):
            sync_tpdo1(client)
        assert "inject emcy" not in emulator.drives[0].events
        sync_tpdo1(client)
        client.send(co.sync())                                  # the fifth SYNC: t = 4 periods = 0.01 s
        assert co.parse_emcy(0x081, client.expect(0x081)).code == co.EMCY_GENERIC
        client.expect(0x181)
        assert emulator.steps == 5
        client.close()


def test_an_unknown_fault_code_is_refused_with_an_abort(rig):
    emulator, client = rig
    assert client.write(1, 0x2000, 0, len(FAULT_KINDS) + 1, 1).abort_code == co.ABORT_VALUE_RANGE
    assert client.write(1, 0x2000, 0, 0, 1).kind == "download"                   # 0: none
    assert emulator.drives[0].events == []


def test_fault_kinds_are_the_documented_ones():
    assert FAULT_KINDS == ("drop_tpdo", "delay_tpdo", "stop_heartbeat", "emcy", "fault", "bus_off",
                           "leave_operational", "short_tpdo", "refuse_enable", "jump")


# ------------------------------------------------------------------ never a crash
@settings(max_examples=200, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(can_id=st.integers(0, 0x7FF), data=st.binary(max_size=8), extended=st.booleans())
# frames random ids seldom hit: SDO requests good and bad, NMT, SYNC, RPDOs, a frame for no drive
@example(can_id=0x601, data=co.sdo_upload(1, co.STATUSWORD, 0)[1], extended=False)
@example(can_id=0x602, data=co.sdo_download(2, co.RATED_TORQUE, 0, 1, 4)[1], extended=False)
@example(can_id=0x601, data=co.sdo_download(1, 0x5FFF, 3, 1, 1)[1], extended=False)
@example(can_id=0x601, data=co.sdo_download(1, co.MAX_TORQUE, 0, 500, 4)[1], extended=False)
@example(can_id=0x602, data=bytes((0x21, 0x41, 0x60, 0x00, 0, 0, 0, 0)), extended=False)
@example(can_id=0x601, data=bytes((0x40, 0x41, 0x60, 0x00, 0x00)), extended=False)
@example(can_id=0x602, data=bytes((0x40, 0x41)), extended=False)
@example(can_id=0x601, data=co.sdo_upload(1, co.STATUSWORD, 0)[1], extended=True)
@example(can_id=0x000, data=co.nmt(co.NMT_START, 1)[1], extended=False)
@example(can_id=0x080, data=b"", extended=False)
@example(can_id=0x201, data=bytes(3), extended=False)
@example(can_id=0x201, data=co.rpdo1(1, co.CW_SHUTDOWN, 0)[1], extended=False)
@example(can_id=0x000, data=co.nmt(co.NMT_STOP, 2)[1], extended=False)
@example(can_id=0x602, data=co.sdo_upload(2, co.STATUSWORD, 0)[1], extended=False)
@example(can_id=0x185, data=bytes(6), extended=False)
@example(can_id=0x005, data=bytes(2), extended=False)
def test_any_frame_is_handled_or_counted_never_raised(rig, can_id, data, extended):
    emulator, _ = rig
    msg = can.Message(arbitration_id=can_id, data=data, is_extended_id=extended and can_id > 0)
    client = rig[1]
    while client.bus.recv(0) is not None:          # what earlier examples made the drives send
        pass
    fn, node = co.function_of(can_id)
    drive = emulator.by_node.get(node)
    masters = {d.master_node() for d in emulator.drives}
    asks_sdo = (not msg.is_extended_id and fn == "sdo_rx" and drive is not None and drive.nmt != co.STOPPED
                and node not in emulator._silent)
    kinds = ("ignored", "malformed", "sync", "bad_rpdo", "own", "unknown")
    before = Counter({k: emulator.counters[k] for k in kinds})
    with emulator._lock:
        emulator.handle(msg, time.monotonic())
    counted = Counter({k: emulator.counters[k] for k in kinds}) - before
    # a frame is counted once at most, and a frame nobody can use is counted
    assert sum(counted.values()) <= 1, (msg, counted)
    if msg.is_extended_id:
        assert counted == {"ignored": 1}, (msg, counted)
    elif fn == "sync":
        assert counted == {"sync": 1}, (msg, counted)
    elif fn == "unknown" or (drive is None and fn != "nmt" and not (fn == "heartbeat" and node in masters)):
        assert counted == {"unknown": 1}, (msg, counted)
    # an SDO request to a drive that is not NMT-stopped gets exactly one reply or abort, for its object
    sdo_replies = []
    while (frame := client.bus.recv(0)) is not None:
        if co.SDO_TX_BASE < frame.arbitration_id <= co.SDO_TX_BASE + 0x7F:
            sdo_replies.append(frame)
    if asks_sdo:
        assert [f.arbitration_id for f in sdo_replies] == [co.SDO_TX_BASE + node], (msg, sdo_replies)
        reply = co.parse_sdo_reply(sdo_replies[0].arbitration_id, bytes(sdo_replies[0].data))
        mux = (int.from_bytes(data[1:3], "little"), data[3]) if len(data) >= 4 else (0, 0)
        assert (reply.index, reply.subindex) == mux, (msg, reply)
        if len(data) != 8:
            assert reply.kind == "abort" and reply.abort_code == co.ABORT_COMMAND, (msg, reply)
    else:
        assert sdo_replies == [], (msg, sdo_replies)
    # every drive is in a CiA 402 state and an NMT state, and puts no torque out unless Operation enabled
    for d in emulator.drives:
        assert d.state in co.STATUSWORD_OF and d.nmt in (co.PRE_OPERATIONAL, co.OPERATIONAL, co.STOPPED)
        assert d.torque_permille == 0 or d.state == co.OPERATION_ENABLED, (d.node, d.state, d.torque_permille)
        assert d.joint_torque() == 0.0 or (d.state == co.OPERATION_ENABLED and d.nmt == co.OPERATIONAL)
