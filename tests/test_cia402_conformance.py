"""The can_servo master against a CiA 402 drive it was not written with (tests/cia402_drive.py).

The drive was written from CiA 301 and CiA 402 and shares no code with the
master or with rtctl's emulator.  First the drive itself is checked against
the standards through python-canopen's SDO client (an implementation of the
client side that is neither the drive's nor rtctl's), then the master runs
the paper's experiment through it on a python-can ``virtual`` bus of each
test's own, the drive serving in a thread of this process, on the simulated
clock (the arm moves one period per SYNC: runs are reproducible).

Each oddity of issue 12 has a test: TPDOs padded to 8 bytes, a 10:1 gear, a
rated torque whose int16 per-mille range cannot reach the robot's limit, a
0x6072 below the robot's limit, an informational EMCY.  Tests that fail only
for lack of the master's support are marked xfail (issue 12 item N).
"""
from __future__ import annotations

import functools
import itertools
import os
import signal
import time
from dataclasses import dataclass, replace
from pathlib import Path

import can
import canopen
import numpy as np
import pytest

from rtctl.model.errors import DriverError
from rtctl.runtime import runner
from rtctl.runtime.config import load_run

import cia402_drive as cd
from cia402_drive import DriveBus, DriveSpec, Scheduled
from support import arm_a_robot, wait_for

REPO = Path(__file__).resolve().parents[1]
CAN_VIRTUAL = REPO / "config" / "can_virtual.yaml"
DEFAULT = REPO / "config" / "default.yaml"
T = 0.0025
_unique = itertools.count()


def channel() -> str:
    return f"cia402_conformance_{os.getpid()}_{next(_unique)}"


def arm_a_drives(shoulder: dict | None = None, elbow: dict | None = None) -> list[DriveSpec]:
    """Arm A's two drives (nodes 1, 2; rated torques = the robot's limits), with per-joint changes."""
    return [replace(DriveSpec(1, 150.0), **(shoulder or {})), replace(DriveSpec(2, 15.0), **(elbow or {}))]


# The statusword's state coding, CiA 402 (mask, value): written here, not taken from the drive
STATE_CODING = ((0x4F, 0x00, cd.NOT_READY), (0x4F, 0x40, cd.SWITCH_ON_DISABLED), (0x6F, 0x21, cd.READY_TO_SWITCH_ON),
                (0x6F, 0x23, cd.SWITCHED_ON), (0x6F, 0x27, cd.OPERATION_ENABLED), (0x6F, 0x07, cd.QUICK_STOP_ACTIVE),
                (0x4F, 0x0F, cd.FAULT_REACTION_ACTIVE), (0x4F, 0x08, cd.FAULT))


def state_of(statusword: int) -> str:
    return next(state for mask, value, state in STATE_CODING if statusword & mask == value)


# ====================================================================== the drive alone, through canopen
class Client:
    """python-canopen's SDO client (and raw frames) against one drive of a DriveBus."""

    def __init__(self, drives: list[DriveSpec], period: float = T):
        ch = channel()
        self.drives = DriveBus(arm_a_robot(), period, {"interface": "virtual", "channel": ch}, drives).start()
        self.network = canopen.Network()
        self.network.NOTIFIER_CYCLE = 0.02          # so that disconnecting takes no longer
        self.network.connect(interface="virtual", channel=ch)
        self.remote = self.network.add_node(drives[0].node, canopen.ObjectDictionary())
        self.raw = can.Bus(interface="virtual", channel=ch)
        self.node = drives[0].node
        self.drive = self.drives.drives[0]

    def close(self) -> None:
        self.network.disconnect()
        self.raw.shutdown()
        self.drives.stop()

    def read(self, index: int, sub: int = 0, signed: bool = False) -> int:
        return int.from_bytes(self.remote.sdo.upload(index, sub), "little", signed=signed)

    def write(self, index: int, sub: int, value: int, size: int, force_segment: bool = False) -> None:
        raw = (value & ((1 << 8 * size) - 1)).to_bytes(size, "little")
        self.remote.sdo.download(index, sub, raw, force_segment=force_segment)

    def abort_of(self, action) -> int | None:
        try:
            action()
        except canopen.SdoAbortedError as exc:
            return exc.code
        return None

    def drain(self) -> None:
        while self.raw.recv(0.0) is not None:
            pass

    def exchange(self, data: bytes) -> bytes:
        """One raw SDO request; the drive's reply."""
        self.drain()
        self.raw.send(can.Message(arbitration_id=cd.SDO_RX_BASE + self.node, data=data, is_extended_id=False))
        deadline = time.monotonic() + 2.0
        while time.monotonic() < deadline:
            msg = self.raw.recv(0.1)
            if msg is not None and msg.arbitration_id == cd.SDO_TX_BASE + self.node:
                return bytes(msg.data)
        raise AssertionError("no SDO reply")

    def send(self, can_id: int, data: bytes = b"") -> None:
        self.raw.send(can.Message(arbitration_id=can_id, data=data, is_extended_id=False))

    def sync(self, n: int = 1) -> None:
        for _ in range(n):
            before = self.drives.syncs
            self.send(cd.SYNC_COB)
            assert wait_for(lambda: self.drives.syncs > before)

    def controlword(self, cw: int) -> str:
        self.write(cd.CONTROLWORD, 0, cw, 2)
        return state_of(self.read(cd.STATUSWORD))


@pytest.fixture
def client():
    c = Client(arm_a_drives())
    yield c
    c.close()


def test_the_drive_serves_expedited_and_segmented_sdo_transfers(client):
    assert client.remote.sdo.upload(cd.DEVICE_NAME, 0).decode() == DriveSpec(1, 1.0).name     # segmented
    client.write(cd.PRODUCER_HEARTBEAT, 0, 20, 2, force_segment=True)                        # segmented
    assert client.read(cd.PRODUCER_HEARTBEAT) == 20                                          # expedited
    assert client.read(cd.DEVICE_TYPE) & 0xFFFF == 402
    # raw requests last: canopen's client would take their replies for its own
    # expedited, size not indicated (0x22): the object's own length is taken
    assert client.exchange(bytes((0x22, 0x17, 0x10, 0x00, 30, 0, 0, 0)))[0] == 0x60
    assert client.drive.value(cd.PRODUCER_HEARTBEAT) == 30
    # block upload is not offered: "command specifier not valid"
    reply = client.exchange(bytes((0xA4, 0x08, 0x10, 0x00, 127, 0, 0, 0)))
    assert reply[0] == 0x80 and int.from_bytes(reply[4:], "little") == cd.ABORT_COMMAND
    # a segment with the wrong toggle bit ends the transfer with 0x05030000
    assert client.exchange(bytes((0x21, 0x17, 0x10, 0x00, 2, 0, 0, 0)))[0] == 0x60
    reply = client.exchange(bytes((0x10 | 5 << 1 | 1, 40, 0, 0, 0, 0, 0, 0)))
    assert reply[0] == 0x80 and int.from_bytes(reply[4:], "little") == cd.ABORT_TOGGLE
    assert client.drive.value(cd.PRODUCER_HEARTBEAT) == 30


def test_every_upload_can_be_segmented():
    c = Client(arm_a_drives(shoulder={"segmented_uploads": True}))
    try:
        assert c.read(cd.DEVICE_TYPE) == 0x0002_0192 and c.read(cd.RATED_TORQUE) == 150_000
        assert c.exchange(bytes((0x40, 0x00, 0x10, 0x00, 0, 0, 0, 0)))[0] == 0x41     # segmented, size given
    finally:
        c.close()


REFUSED = [   # (what, index, sub-index, value written or None for a read, its size, abort code)
    ("no such object", 0x2000, 0, None, 0, cd.ABORT_NO_OBJECT),
    ("no such sub-index", cd.IDENTITY, 9, None, 0, cd.ABORT_NO_SUBINDEX),
    ("read-only", cd.STATUSWORD, 0, 0, 2, cd.ABORT_READ_ONLY),
    ("too long", cd.PRODUCER_HEARTBEAT, 0, 20, 4, cd.ABORT_LENGTH_HIGH),
    ("too short", cd.RATED_TORQUE, 0, 20, 2, cd.ABORT_LENGTH_LOW),
    ("a mode it lacks", cd.MODES, 0, 3, 1, cd.ABORT_VALUE),                  # profile velocity
    ("quick stop option 9", cd.QUICK_STOP_OPTION, 0, 9, 2, cd.ABORT_VALUE_HIGH),
    ("rated torque 0", cd.RATED_TORQUE, 0, 0, 4, cd.ABORT_VALUE_LOW),
    ("error history other than 0", cd.ERROR_FIELD, 0, 1, 1, cd.ABORT_VALUE),
    ("RTR-only TPDO", cd.TPDO_COMM, 2, 252, 1, cd.ABORT_VALUE),
]


@pytest.mark.parametrize("what, index, sub, value, size, abort", REFUSED, ids=[r[0] for r in REFUSED])
def test_the_drive_refuses_what_cia_301_refuses(client, what, index, sub, value, size, abort):
    if value is None:
        assert client.abort_of(lambda: client.read(index, sub)) == abort, what
    else:
        assert client.abort_of(lambda: client.write(index, sub, value, size)) == abort, what


def test_a_node_watched_twice_by_the_heartbeat_consumer_is_refused(client):
    client.write(cd.CONSUMER_HEARTBEAT, 1, 127 << 16 | 100, 4)
    assert client.abort_of(lambda: client.write(cd.CONSUMER_HEARTBEAT, 2, 127 << 16 | 200, 4)) == \
        cd.ABORT_INCOMPATIBLE


def test_pdo_mapping_follows_the_procedure_of_cia_301(client):
    c, tpdo1 = client, cd.TPDO_COMM
    # a valid PDO: neither its mapping nor its CAN-ID may change
    assert c.abort_of(lambda: c.write(cd.TPDO_MAP, 0, 0, 1)) == cd.ABORT_UNSUPPORTED_ACCESS
    assert c.abort_of(lambda: c.write(tpdo1, 1, 0x1A1, 4)) == cd.ABORT_VALUE
    c.write(tpdo1, 1, cd.COB_INVALID | 0x181, 4)                                  # 1: invalid
    assert c.abort_of(lambda: c.write(cd.TPDO_MAP, 1, cd.mapping(cd.TORQUE_ACTUAL, 0, 16), 4)) == \
        cd.ABORT_UNSUPPORTED_ACCESS                                               # sub 0 is not 0 yet
    c.write(cd.TPDO_MAP, 0, 0, 1)                                                 # 2: sub 0 = 0
    for entry in (cd.mapping(cd.MAX_TORQUE, 0, 16),        # an RPDO-only object
                  cd.mapping(cd.POSITION_ACTUAL, 0, 16),   # the wrong length
                  cd.mapping(cd.DEVICE_NAME, 0, 8),        # a string
                  cd.mapping(0x2000, 0, 16)):              # no such object
        assert c.abort_of(lambda: c.write(cd.TPDO_MAP, 1, entry, 4)) == cd.ABORT_NOT_MAPPABLE, hex(entry)
    for sub in (1, 2, 3):
        c.write(cd.TPDO_MAP, sub, cd.mapping(cd.POSITION_ACTUAL, 0, 32), 4)
    assert c.abort_of(lambda: c.write(cd.TPDO_MAP, 0, 3, 1)) == cd.ABORT_PDO_LENGTH     # 96 bits
    assert c.abort_of(lambda: c.write(cd.TPDO_MAP, 0, 9, 1)) == cd.ABORT_PDO_LENGTH
    c.write(cd.TPDO_MAP, 1, cd.mapping(cd.TORQUE_ACTUAL, 0, 16), 4)               # 3: the entries
    c.write(cd.TPDO_MAP, 2, cd.mapping(cd.STATUSWORD, 0, 16), 4)
    c.write(cd.TPDO_MAP, 0, 2, 1)                                                 # 4: sub 0 = count
    c.write(tpdo1, 2, 1, 1)                                                       # every SYNC
    assert c.abort_of(lambda: c.write(tpdo1, 1, 0x701, 4)) == cd.ABORT_VALUE      # a restricted CAN-ID
    c.write(tpdo1, 1, 0x1A1, 4)                                                   # 5: valid, another id
    for p in (1, 2, 3):
        c.write(tpdo1 + p, 1, cd.COB_INVALID | cd.TPDO_BASES[p] + 1, 4)
    # RPDO1: a dummy u16, then the target torque
    c.write(cd.RPDO_COMM, 1, cd.COB_INVALID | 0x201, 4)
    c.write(cd.RPDO_MAP, 0, 0, 1)
    c.write(cd.RPDO_MAP, 1, cd.mapping(0x0006, 0, 16), 4)
    c.write(cd.RPDO_MAP, 2, cd.mapping(cd.TARGET_TORQUE, 0, 16), 4)
    c.write(cd.RPDO_MAP, 0, 2, 1)
    c.write(cd.RPDO_COMM, 1, 0x201, 4)
    c.send(cd.NMT_COB, bytes((cd.NMT_START, 1)))
    assert wait_for(lambda: c.drive.nmt == cd.OPERATIONAL)
    c.send(0x201, (0xFFFF).to_bytes(2, "little") + (-123).to_bytes(2, "little", signed=True))
    assert wait_for(lambda: c.drive.value(cd.TARGET_TORQUE) == -123)
    c.drain()
    c.sync()
    frames = []
    while (msg := c.raw.recv(0.2)) is not None:
        frames.append(msg)
    tpdos = [m for m in frames if m.arbitration_id & 0x780 in (0x180, 0x280, 0x380, 0x480)]
    assert [m.arbitration_id for m in tpdos] == [0x1A1]
    assert state_of(int.from_bytes(tpdos[0].data[2:4], "little")) == cd.SWITCH_ON_DISABLED
    assert len(tpdos[0].data) == 4 and int.from_bytes(tpdos[0].data[:2], "little", signed=True) == 0


def test_the_power_state_machine_takes_every_transition_of_cia_402(client):
    c = client
    c.write(cd.MODES, 0, cd.CYCLIC_SYNC_TORQUE, 1)
    assert state_of(c.read(cd.STATUSWORD)) == cd.SWITCH_ON_DISABLED                # 0, 1 at power-on
    walk = [(0x06, cd.READY_TO_SWITCH_ON),          # 2
            (0x00, cd.SWITCH_ON_DISABLED),          # 7, disable voltage
            (0x06, cd.READY_TO_SWITCH_ON), (0x02, cd.SWITCH_ON_DISABLED),       # 7, quick stop
            (0x06, cd.READY_TO_SWITCH_ON), (0x07, cd.SWITCHED_ON),              # 3
            (0x06, cd.READY_TO_SWITCH_ON), (0x07, cd.SWITCHED_ON),              # 6
            (0x00, cd.SWITCH_ON_DISABLED),          # 10, disable voltage
            (0x06, cd.READY_TO_SWITCH_ON), (0x07, cd.SWITCHED_ON), (0x02, cd.SWITCH_ON_DISABLED),   # 10, qs
            (0x06, cd.READY_TO_SWITCH_ON), (0x07, cd.SWITCHED_ON), (0x0F, cd.OPERATION_ENABLED),    # 4
            (0x07, cd.SWITCHED_ON), (0x0F, cd.OPERATION_ENABLED),              # 5
            (0x06, cd.READY_TO_SWITCH_ON), (0x0F, cd.OPERATION_ENABLED),       # 8, then 3 + 4 at once
            (0x00, cd.SWITCH_ON_DISABLED),          # 9
            (0x06, cd.READY_TO_SWITCH_ON), (0x0F, cd.OPERATION_ENABLED)]
    for cw, state in walk:
        assert c.controlword(cw) == state, (hex(cw), state)
    c.write(cd.QUICK_STOP_OPTION, 0, 6, 2)          # quick stop ramp, then stay in quick stop active
    assert c.controlword(0x02) == cd.QUICK_STOP_ACTIVE                                             # 11
    c.sync(2)
    assert state_of(c.read(cd.STATUSWORD)) == cd.QUICK_STOP_ACTIVE
    assert c.controlword(0x0F) == cd.OPERATION_ENABLED                                             # 16
    assert c.controlword(0x02) == cd.QUICK_STOP_ACTIVE
    assert c.controlword(0x00) == cd.SWITCH_ON_DISABLED                                            # 12
    # quick stop option 2 with torque acting: it ramps along 0x6087, then Switch on disabled (12)
    c.write(cd.QUICK_STOP_OPTION, 0, 2, 2)
    c.write(cd.TORQUE_SLOPE, 0, 40_000, 4)         # per mille per second: 100 per mille per SYNC
    c.write(cd.TARGET_TORQUE, 0, 400, 2)
    for cw in (0x06, 0x0F):
        c.controlword(cw)
    assert c.read(cd.STATUSWORD) & cd.SW_FOLLOWS_TARGET
    c.sync()
    assert c.read(cd.TORQUE_ACTUAL) == 400
    assert c.controlword(0x02) == cd.QUICK_STOP_ACTIVE
    seen = []
    for _ in range(5):
        c.sync()
        seen.append((c.read(cd.TORQUE_ACTUAL, signed=True), state_of(c.read(cd.STATUSWORD))))
    assert seen == [(300, cd.QUICK_STOP_ACTIVE), (200, cd.QUICK_STOP_ACTIVE), (100, cd.QUICK_STOP_ACTIVE),
                    (0, cd.SWITCH_ON_DISABLED), (0, cd.SWITCH_ON_DISABLED)]
    # quick stop option 0: straight to Switch on disabled
    c.write(cd.QUICK_STOP_OPTION, 0, 0, 2)
    for cw in (0x06, 0x0F):
        c.controlword(cw)
    assert c.controlword(0x02) == cd.SWITCH_ON_DISABLED


def test_a_fault_reacts_faults_and_resets_as_cia_402_says(client):
    c = client
    c.write(cd.MODES, 0, cd.CYCLIC_SYNC_TORQUE, 1)
    c.write(cd.FAULT_REACTION_OPTION, 0, 2, 2)     # the quick stop ramp in Fault reaction active
    c.write(cd.TORQUE_SLOPE, 0, 80_000, 4)         # 200 per mille per SYNC
    c.write(cd.TARGET_TORQUE, 0, 400, 2)
    for cw in (0x06, 0x0F):
        c.controlword(cw)
    c.drives.fault(1, cd.ERROR_OVERCURRENT)                                                        # 13
    assert state_of(c.read(cd.STATUSWORD)) == cd.FAULT_REACTION_ACTIVE
    c.sync(2)
    assert state_of(c.read(cd.STATUSWORD)) == cd.FAULT and c.read(cd.TORQUE_ACTUAL) == 0            # 14
    assert c.read(cd.ERROR_CODE) == cd.ERROR_OVERCURRENT
    assert c.read(cd.ERROR_REGISTER) == cd.REGISTER_GENERIC | cd.REGISTER_CURRENT
    assert c.read(cd.ERROR_FIELD) == 1 and c.read(cd.ERROR_FIELD, 1) == cd.ERROR_OVERCURRENT
    assert c.controlword(0x0F) == cd.FAULT                      # nothing but a fault reset leaves Fault
    assert c.controlword(0x80) == cd.SWITCH_ON_DISABLED                                            # 15
    assert c.read(cd.ERROR_CODE) == 0 and c.read(cd.ERROR_REGISTER) == 0
    assert "emcy 0x2310" in c.drive.events and "emcy 0x0000" in c.drive.events


@pytest.mark.parametrize("option, state", [(0, cd.OPERATION_ENABLED), (1, cd.FAULT), (2, cd.SWITCH_ON_DISABLED),
                                           (3, cd.QUICK_STOP_ACTIVE)])
def test_a_lost_heartbeat_is_an_abort_connection_under_0x6007(client, option, state):
    c = client
    c.write(cd.MODES, 0, cd.CYCLIC_SYNC_TORQUE, 1)
    c.write(cd.ABORT_CONNECTION, 0, option, 2)
    c.write(cd.QUICK_STOP_OPTION, 0, 6, 2)
    c.write(cd.CONSUMER_HEARTBEAT, 1, 127 << 16 | 50, 4)
    for cw in (0x06, 0x0F):
        c.controlword(cw)
    c.send(cd.NMT_COB, bytes((cd.NMT_START, 1)))
    c.send(cd.HEARTBEAT_BASE + 127, bytes((cd.OPERATIONAL,)))        # monitoring starts, then silence
    assert wait_for(lambda: "heartbeat of node 127 lost" in c.drive.events)
    assert c.drive.state == state
    assert c.drive.nmt == cd.PRE_OPERATIONAL                         # 0x1029:1 = 0
    assert "emcy 0x8130" in c.drive.events


# ====================================================================== the master against the drive
@dataclass
class Run:
    summary: dict
    parts: runner.Parts
    bus: DriveBus
    pairs: list                   # with pair=True: (the master's applied, the joints' torque) per tick


def setup(*overrides: str, duration: float = 1.0):
    """The paper's run through CAN on a virtual bus of its own: (built parts, the bus's can.Bus arguments)."""
    ch = channel()
    cfg = load_run(CAN_VIRTUAL, [f"driver.bus.channel={ch}", f"loop.duration={duration}", *overrides])
    return runner.build(cfg), {"interface": "virtual", "channel": ch}


def drive_bus(parts, bus: dict, drives: list[DriveSpec] | None = None) -> DriveBus:
    return DriveBus(parts.cfg.robot, parts.cfg.loop.period, bus, drives or arm_a_drives())


def run(*overrides: str, drives: list[DriveSpec] | None = None, duration: float = 1.0, pair: bool = False,
        stop_at: int | None = None) -> Run:
    """The run through ``drives`` (default: arm A's), once every drive has taken the master's NMT stop.
    ``pair``: record the applied torques tick by tick; ``stop_at``: a stop request (SIGTERM) at that tick."""
    parts, bus = setup(*overrides, duration=duration)
    stop = runner.StopSignals() if stop_at is not None else None
    with drive_bus(parts, bus, drives) as drive_bus_:
        pairs = pair_applied(parts, drive_bus_) if pair else []
        if stop is not None:
            stop_request_at(parts, stop_at, stop)
        summary = runner.execute(parts, log=lambda message: None, stop=stop)
        wait_for(lambda: all(d.nmt == cd.STOPPED for d in drive_bus_.drives))
    return Run(summary, parts, drive_bus_, pairs)


@functools.lru_cache(maxsize=None)
def direct_rms(duration: float) -> tuple[float, ...]:
    cfg = runner.with_overrides(load_run(DEFAULT, []), duration)
    summary = runner.execute(runner.build(cfg), log=lambda message: None)
    assert summary["faults"] == []
    return tuple(j["rms"] for j in summary["joints"])


def rms(summary) -> np.ndarray:
    return np.array([j["rms"] for j in summary["joints"]])


def pair_applied(parts, bus: DriveBus) -> list:
    """Records, tick by tick, (the master's ``applied`` after its write at tick k, the torque the drives
    put on the joints over period k): the master's read at tick k + 1 returns once the drives have
    answered SYNC k + 1, after moving the arm over period k."""
    driver, pairs, last = parts.driver, [], []
    read, write = driver.read, driver.write

    def read_then_pair(out):
        read(out)
        if last:
            pairs.append((last.pop(), bus.last_period_torque.copy()))

    def write_then_note(tau):
        write(tau)
        last[:] = [driver.applied.copy()]
    driver.read, driver.write = read_then_pair, write_then_note
    return pairs


def stop_request_at(parts, tick: int, stop: runner.StopSignals) -> None:
    """SIGTERM as rtctl run's handler takes it (StopSignals.handle), right after tick ``tick``'s read."""
    driver, read, seen = parts.driver, parts.driver.read, itertools.count()

    def read_then_signal(out):
        read(out)
        if next(seen) == tick:
            stop.handle(signal.SIGTERM, None)
    driver.read = read_then_signal


def torques(pairs) -> tuple[np.ndarray, np.ndarray]:
    """(the master's applied torques, the drives' joint torques), one row per tick."""
    master, drive = zip(*pairs)
    return np.array(master), np.array(drive)


# ---------------------------------------------------------------------- set-up and tracking
@pytest.mark.parametrize("segmented", [False, True], ids=["expedited", "segmented-uploads"])
def test_set_up_and_enable_succeed(segmented):
    r = run(drives=arm_a_drives({"segmented_uploads": segmented}, {"segmented_uploads": segmented}), duration=0.05)
    assert r.summary["faults"] == [] and r.summary["ticks"] == 20
    np.testing.assert_allclose(r.parts.driver.rated, [150.0, 15.0])            # 0x6076, mNm
    for d in r.bus.drives:
        assert d.value(cd.MODES) == d.value(cd.MODES_DISPLAY) == cd.CYCLIC_SYNC_TORQUE
        assert any("-> operation enabled" in e for e in d.events)
        # the drive's power-on PDOs are not the master's: what it mapped is what the drive now sends
        assert not d.value(cd.TPDO_COMM, 1) & cd.COB_INVALID and not d.value(cd.TPDO_COMM + 1, 1) & cd.COB_INVALID
        assert d.value(cd.TPDO_COMM + 2, 1) & cd.COB_INVALID and d.value(cd.TPDO_COMM + 3, 1) & cd.COB_INVALID
        assert {i for p in (0, 1) for i, _, _ in d.mapped(cd.TPDO_MAP + p)} == \
            {cd.STATUSWORD, cd.POSITION_ACTUAL, cd.VELOCITY_ACTUAL, cd.TORQUE_ACTUAL}
        assert [i for i, _, _ in d.mapped(cd.RPDO_MAP)] == [cd.CONTROLWORD, cd.TARGET_TORQUE]
        assert d.value(cd.PRODUCER_HEARTBEAT) == 20
        assert d.value(cd.CONSUMER_HEARTBEAT, 1) == 127 << 16 | 1000


def test_the_paper_trajectory_tracks_through_the_drive_as_on_the_direct_backend():
    """2 s of the paper's run: the per-mille torque steps (0.15 / 0.015 Nm) cost a few per cent of RMS."""
    r = run(duration=2.0)
    assert r.summary["faults"] == [] and r.summary["ticks"] == 800
    np.testing.assert_allclose(rms(r.summary), direct_rms(2.0), rtol=0.1)


def test_drives_mounted_the_other_way_round_with_their_zero_elsewhere_track_alike():
    """Each drive's positive sense against its joint's, and its encoder's zero: the master's units keys."""
    r = run("driver.direction=[-1, -1]", "driver.zero_offset=[5000, -700]",
            drives=arm_a_drives({"direction": -1, "zero_offset": 5000}, {"direction": -1, "zero_offset": -700}))
    assert r.summary["faults"] == []
    assert r.bus.drives[0].value(cd.POSITION_ACTUAL) != 0            # counts about the offset, not 0
    np.testing.assert_allclose(rms(r.summary), direct_rms(1.0), rtol=0.1)


def test_a_stop_request_leaves_every_drive_disabled_and_nmt_stopped():
    r = run(duration=2.0, stop_at=100)
    assert r.summary["faults"] == [] and r.summary["stop"]["reason"] == "stop_requested"
    assert r.summary["stop"]["tick"] == 100 and r.summary["ticks"] < 800
    for d in r.bus.drives:
        assert d.nmt == cd.STOPPED, d.events
        assert d.state in (cd.SWITCH_ON_DISABLED, cd.READY_TO_SWITCH_ON), d.events
        assert d.joint_torque() == 0.0


def test_a_drive_fault_ends_the_run_in_the_safe_stop():
    """Node 2 faults (overcurrent) at 0.25 s, its fault reaction taking the torque off at once (0x605E = 0:
    a ramping reaction runs on SYNC time, which stands still once the master stops sending SYNC)."""
    r = run(drives=arm_a_drives(elbow={"scheduled": (Scheduled(0.25, cd.ERROR_OVERCURRENT, fault=True),)}))
    assert len(r.summary["faults"]) == 1 and "node 2 (joint 2)" in r.summary["faults"][0]["detail"]
    assert r.summary["ticks"] < 400
    shoulder, elbow = r.bus.drives
    assert elbow.state == cd.FAULT and shoulder.state == cd.SWITCH_ON_DISABLED
    assert all(d.nmt == cd.STOPPED and d.joint_torque() == 0.0 for d in r.bus.drives)


# ---------------------------------------------------------------------- the oddities
def test_tpdos_padded_to_8_bytes_are_taken_on_their_mapped_bytes():
    r = run(drives=arm_a_drives({"pad_tpdos": True}, {"pad_tpdos": True}))
    assert r.summary["faults"] == [] and r.summary["ticks"] == 400
    np.testing.assert_allclose(rms(r.summary), direct_rms(1.0), rtol=0.1)


def test_a_10_to_1_gear_tracks_and_the_applied_torque_is_the_joints():
    """Shoulder: a 20 Nm motor behind a 10:1 gear of efficiency 0.9 (180 Nm at the joint at 1000 per
    mille); its encoder counts 102400 a motor turn, 1024000 a joint turn (the robot's)."""
    r = run("driver.gear_ratio=[10, 1]", "driver.gear_efficiency=[0.9, 1]", duration=2.0, pair=True,
            drives=arm_a_drives(shoulder={"rated_torque": 20.0, "gear_ratio": 10.0, "gear_efficiency": 0.9}))
    assert r.summary["faults"] == [] and r.summary["ticks"] == 800
    # steps of 0.18 Nm at the shoulder (a per mille of 20 Nm, times 9) instead of 0.15
    np.testing.assert_allclose(rms(r.summary), direct_rms(2.0), rtol=0.25)
    master, drive = torques(r.pairs)
    assert np.abs(drive[:, 0]).max() > 20.0                            # more than the motor's rated torque
    np.testing.assert_allclose(master, drive, rtol=1e-9, atol=1e-9)    # applied = the joint's torque


def test_a_rated_torque_whose_int16_range_cannot_reach_the_robots_limit_is_a_set_up_error():
    """0x6076 = 1 Nm: +-32767 per mille reach 32.8 Nm at most, the shoulder's limit is 150 Nm (the drive
    takes any 0x6072, so that the int16 range of 0x6071 is what falls short)."""
    with pytest.raises(DriverError) as err:
        run(drives=arm_a_drives(shoulder={"rated_torque": 1.0, "max_torque_permille": 65535}), duration=0.05)
    message = str(err.value)
    assert "joint 1" in message and "150" in message and "32.7" in message, message


def test_the_masters_applied_torque_never_exceeds_what_a_lower_0x6072_lets_the_drive_apply():
    """The shoulder's drive caps 0x6072 at 230 per mille of 150 Nm: 34.5 Nm, below the robot's 150 Nm
    and below the 36 Nm the first 2 s of the paper's trajectory ask for.  The master refuses such a
    drive at set-up unless told to run under the drive's limit (driver.allow_lower_torque_limit)."""
    r = run("driver.allow_lower_torque_limit=true", drives=arm_a_drives(shoulder={"max_torque_permille": 230}),
            duration=2.0, pair=True)
    shoulder = r.bus.drives[0]
    assert shoulder.value(cd.MAX_TORQUE) == 230 and shoulder.joint_limit() == pytest.approx(34.5)
    master, drive = torques(r.pairs)
    assert np.abs(drive[:, 0]).max() == pytest.approx(34.5)            # the drive did limit
    assert np.all(np.abs(master) <= np.abs(drive) + 1e-9), np.abs(master).max(axis=0)
    assert r.summary["faults"] == []


def test_an_informational_emcy_0x8120_from_a_drive_that_stays_enabled_does_not_stop_the_run():
    """CAN error passive at 0.25 s (error register: generic + communication), over at 0.5 s (EMCY 0x0000)."""
    r = run(drives=arm_a_drives(elbow={"scheduled": (Scheduled(0.25, cd.ERROR_CAN_PASSIVE, until=0.5),)}))
    elbow = r.bus.drives[1]
    assert "emcy 0x8120" in elbow.events and "emcy 0x0000" in elbow.events
    assert not any("-> fault" in e for e in elbow.events)
    assert r.summary["faults"] == [] and r.summary["ticks"] == 400


# ---------------------------------------------------------------------- exit paths and the cycle objects
def test_enable_failing_part_way_leaves_the_enabled_drive_disabled_though_0x6007_is_no_action():
    """The elbow has no main power (it stays in Ready to switch on); the shoulder, whose abort connection
    option is "no action", reached Operation enabled: NMT stop alone would leave it there."""
    parts, bus = setup("driver.enable_timeout=0.3", duration=0.5)
    with drive_bus(parts, bus, arm_a_drives({"abort_connection_option": 0}, {"main_power": False})) as drives:
        with pytest.raises(DriverError):
            runner.execute(parts, log=lambda message: None)
        assert wait_for(lambda: all(d.nmt == cd.STOPPED for d in drives.drives))
        shoulder, elbow = drives.drives
        assert any("-> operation enabled" in e for e in shoulder.events)
        assert not any("-> switched on" in e for e in elbow.events)
        assert elbow.state in (cd.SWITCH_ON_DISABLED, cd.READY_TO_SWITCH_ON), elbow.events
        assert shoulder.state in (cd.SWITCH_ON_DISABLED, cd.READY_TO_SWITCH_ON), shoulder.events


def test_the_master_writes_the_cycle_objects_and_the_drive_holds_the_loops_period():
    r = run(duration=0.05)
    for d in r.bus.drives:
        assert d.value(cd.CYCLE_PERIOD) == 2500
        assert d.cycle_ok(), (d.value(cd.INTERPOLATION_PERIOD, 1), d.value(cd.INTERPOLATION_PERIOD, 2))
