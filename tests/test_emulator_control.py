"""``rtctl emulate --control PATH``: another process identifies the drives, injects faults and reads their record.

Where the bus matters the emulator is ``rtctl emulate`` in a process of its
own on udp_multicast (an interface-local group, a port of each test's own)
and the daemon a real run; where it does not, a DriveEmulator or MitEmulator
on a python-can ``virtual`` bus with the control server in this process.
The socket's folder is short (a Unix socket's path has 108 bytes).
"""
from __future__ import annotations

import contextlib
import itertools
import json
import os
import shutil
import signal
import socket
import subprocess
import tempfile
import threading
from collections import Counter
from pathlib import Path

import can
import numpy as np
import pytest

from rtctl.drivers.base import Measurement
from rtctl.drivers.can.cia402 import codec as co
from rtctl.drivers.can.mit import codec as mit
from rtctl.emulators.cia402 import FAULT_KINDS, inject_over_can
from rtctl.emulators.mit import FAULT_KINDS as MIT_FAULT_KINDS
from rtctl.runtime import runner
from rtctl.runtime.commands import MAX_REQUEST
from rtctl.runtime.config import load_run
from rtctl.tools.emulate import build_emulator
from rtctl.tools.emulator_control import ControlServer, ask

from support import CONFIG, LOCAL_GROUP, REPO, RTCTL, as_another_user, wait_for
from test_can_servo import can_run, enabled_drives

CAN_UDP = CONFIG / "can_udp.yaml"
CAN_VIRTUAL = CONFIG / "can_virtual.yaml"
MIT_VIRTUAL = CONFIG / "mit_virtual.yaml"
MIT_GROUP = "ff01::7279:6374:6d"
_unique = itertools.count()


def udp_port() -> int:
    """A port of this test's own: every udp_multicast bus on a port hears every other."""
    return 26000 + (os.getpid() * 13 + next(_unique)) % 8000


def channel() -> str:
    return f"emulator_control_{os.getpid()}_{next(_unique)}"


@pytest.fixture
def folder():
    """A short folder of the test's own for the socket."""
    path = Path(tempfile.mkdtemp(prefix="emuctl-", dir="/tmp"))
    yield path
    shutil.rmtree(path, ignore_errors=True)


@contextlib.contextmanager
def served(config: Path, path: Path, *overrides: str):
    """The emulator of ``config`` on a virtual bus of its own, serving, with its control socket at ``path``."""
    emulator = build_emulator(config, [f"driver.bus.channel={channel()}", *overrides]).start()
    try:
        with ControlServer(str(path), emulator) as server:
            yield emulator, server
    finally:
        emulator.stop()


def emulate(config: Path, control: Path, *overrides: str) -> subprocess.Popen:
    """``rtctl emulate CONFIG --control PATH`` in a process of its own; returns once it says it is serving."""
    sets = [arg for o in overrides for arg in ("--set", o)]
    proc = subprocess.Popen([*RTCTL, "emulate", str(config), "--control", str(control), *sets],
                            cwd=REPO, stderr=subprocess.PIPE, text=True)
    line = proc.stderr.readline()
    if f"control socket {control}" not in line:
        proc.kill()
        raise AssertionError(line + proc.stderr.read())
    return proc


def stop(proc: subprocess.Popen) -> str:
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=30)
    assert proc.returncode == 0, err
    return err


def exchange(path: Path, data: bytes) -> bytes:
    """Raw bytes as a request; everything the server sent back before closing."""
    with socket.socket(socket.AF_UNIX, socket.SOCK_STREAM) as s:
        s.settimeout(10.0)
        s.connect(str(path))
        with contextlib.suppress(BrokenPipeError, ConnectionResetError):
            s.sendall(data)
        reply = b""
        with contextlib.suppress(ConnectionResetError):    # closed with our request unread: the reply came first
            while chunk := s.recv(65536):
                reply += chunk
    return reply


def enabled(path: Path) -> bool:
    """Every drive of the emulator at ``path`` is in Operation enabled (or motor mode)."""
    drives = ask(str(path), {"command": "record"})["drives"]
    return all(d["state"] in (co.OPERATION_ENABLED, "motor mode") for d in drives)


class Spy:
    """A third listener on a udp_multicast bus: counts every frame by CAN id (NMT by its target node)."""

    def __init__(self, port: int):
        self.bus = can.Bus(interface="udp_multicast", channel=LOCAL_GROUP, port=port)
        self.counts: Counter = Counter()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._listen, daemon=True)
        self._thread.start()

    def _listen(self) -> None:
        while not self._stop.is_set():
            msg = self.bus.recv(0.05)
            if msg is not None:
                key = ("nmt", msg.data[1]) if msg.arbitration_id == co.NMT_ID else msg.arbitration_id
                self.counts[key] += 1

    def close(self) -> None:
        self._stop.set()
        self._thread.join(5.0)
        self.bus.shutdown()


# ====================================================================== identify
def test_identify_names_the_protocol_its_drives_and_their_fault_kinds(folder):
    with served(CAN_VIRTUAL, folder / "c.sock"):
        reply = ask(str(folder / "c.sock"), {"command": "identify"})
    assert reply["ok"] is True and reply["emulator"] == "cia402"
    assert reply["joints"] == 2 and reply["nodes"] == [1, 2]
    assert reply["fault_kinds"] == list(FAULT_KINDS) and reply["fault_kinds"][-1] == "jump"
    assert reply["pid"] == os.getpid() and reply["bus"]["interface"] == "virtual"
    assert isinstance(reply["rtctl_version"], str) and reply["rtctl_version"]


def test_mit_motors_identify_as_the_mit_emulator(folder):
    with served(MIT_VIRTUAL, folder / "c.sock"):
        reply = ask(str(folder / "c.sock"), {"command": "identify"})
    assert (reply["emulator"], reply["nodes"], reply["fault_kinds"]) == ("mit", [1, 2], list(MIT_FAULT_KINDS))


# ====================================================================== inject
def test_an_emcy_injected_over_the_socket_ends_a_daemon_run_with_a_driver_fault(folder):
    port, control = udp_port(), folder / "c.sock"
    proc = emulate(CAN_UDP, control, f"driver.bus.port={port}")
    try:
        run = subprocess.Popen([*RTCTL, "run", str(CAN_UDP), "--duration", "120", "--set", f"driver.bus.port={port}",
                                "--summary-json", str(folder / "run.json")], cwd=REPO, stdout=subprocess.PIPE,
                               stderr=subprocess.PIPE, text=True)
        try:
            assert wait_for(lambda: enabled(control), timeout=120, poll=0.05)
            assert ask(str(control), {"command": "inject", "kind": "emcy", "joint": 1, "code": 0x2310}) == {"ok": True}
            _, err = run.communicate(timeout=120)
        finally:
            run.kill()
        record = ask(str(control), {"command": "record"})
    finally:
        stop(proc)
    assert run.returncode == 1, err
    [fault] = json.loads((folder / "run.json").read_text())["faults"]
    assert fault["reason"] == "driver_fault" and "EMCY from node 1 (joint 1): EMCY code 0x2310" in fault["detail"]
    first = record["drives"][0]
    assert first["sent"]["emcy"] >= 1 and first["state"] == co.SWITCH_ON_DISABLED and first["enables"] == 1


def test_stop_replying_injected_over_the_socket_ends_a_mit_run_with_a_driver_fault(folder):
    port, control = udp_port(), folder / "c.sock"
    bus = ["driver.bus.interface=udp_multicast", f"driver.bus.channel={MIT_GROUP}", f"driver.bus.port={port}"]
    proc = emulate(MIT_VIRTUAL, control, *bus)
    try:
        parts = runner.build(load_run(MIT_VIRTUAL, [*bus, "loop.duration=60"]))
        original = parts.trajectory.evaluate

        def inject_at_tick_100(k, out):
            if k == 100:
                assert ask(str(control), {"command": "inject", "kind": "stop_replying", "joint": 2}) == {"ok": True}
            original(k, out)
        parts.trajectory.evaluate = inject_at_tick_100
        summary = runner.execute(parts, log=lambda message: None)
        # the safe stop's exit-motor-mode frames are on their way through the bus when the run returns
        left = wait_for(lambda: [d["state"] for d in ask(str(control), {"command": "record"})["drives"]]
                        == ["idle", "idle"], timeout=2.0)
        record = ask(str(control), {"command": "record"})
    finally:
        stop(proc)
    [fault] = summary["faults"]
    assert fault["reason"] == "driver_fault" and "reply of motor 2 (joint 2) missing" in fault["detail"]
    assert record["counters"]["reply_dropped"] >= 1
    assert left, [d["state"] for d in record["drives"]]                          # the safe stop left motor mode


def test_a_jump_injected_over_the_socket_is_one_tpdo_off_then_the_true_position_again(folder):
    with enabled_drives() as (driver, emulator), ControlServer(str(folder / "c.sock"), emulator):
        m, q = Measurement(driver.n_joints), []
        for k in range(4):
            if k == 2:
                assert ask(str(folder / "c.sock"), {"command": "inject", "kind": "jump", "joint": 2,
                                                    "offset": 0.3}) == {"ok": True}
            driver.read(m)
            driver.write(np.zeros(driver.n_joints))
            q.append(m.q.copy())
    count = 2 * np.pi / 1024000
    assert abs(q[2][1] - q[1][1] - 0.3) < 10 * count and abs(q[2][0] - q[1][0]) < 10 * count
    assert abs(q[3][1] - q[1][1]) < 10 * count


def test_a_jump_commanded_over_sdo_takes_its_offset_in_mrad(folder):
    with enabled_drives() as (driver, emulator):
        inject_over_can(driver.bus, 1, "jump", 0.25)
        assert wait_for(lambda: emulator.drives[0].jump == 0.25)
        emulator.drives[0].jump = 0.0
        inject_over_can(driver.bus, 1, "jump")
        assert wait_for(lambda: emulator.drives[0].jump == 0.5)                 # 0: the default


# ====================================================================== record
def test_the_record_counts_what_the_master_sent(folder):
    """Each drive's RPDOs, SDO requests, SYNCs and NMT commands, against a third listener on the bus and the
    daemon's summary: one RPDO per tick, and those of enabling and of the safe stop."""
    port, control = udp_port(), folder / "c.sock"
    spy = Spy(port)
    proc = emulate(CAN_UDP, control, f"driver.bus.port={port}")
    try:
        summary = runner.execute(runner.build(load_run(CAN_UDP, [f"driver.bus.port={port}", "loop.duration=0.5"])),
                                 log=lambda message: None)

        def drives() -> list:
            return ask(str(control), {"command": "record"})["drives"]
        # the last frames may still be in flight when the run returns
        assert wait_for(lambda: [d["received"].get("rpdo") for d in drives()] ==
                        [spy.counts[co.RPDO_BASE[0] + node] for node in (1, 2)], timeout=10)
        record = ask(str(control), {"command": "record"})
    finally:
        stop(proc)
        spy.close()
    assert summary["faults"] == []
    for d in record["drives"]:
        node, got = d["node"], d["received"]
        assert got["rpdo"] == spy.counts[co.RPDO_BASE[0] + node]
        assert summary["ticks"] + 3 <= got["rpdo"] <= summary["ticks"] + 100    # + enabling, + the safe stop
        assert got["sdo"] == spy.counts[co.SDO_RX_BASE + node] == d["sent"]["sdo"]   # each answered
        assert got["sync"] == spy.counts[co.SYNC_ID]
        assert got["nmt"] == spy.counts[("nmt", node)] + spy.counts[("nmt", 0)]
        assert 0 < got["heartbeat"] <= spy.counts[co.HEARTBEAT_BASE + 127]       # the master's, once watched
        assert d["sent"]["tpdo"] == spy.counts[co.TPDO_BASE[0] + node] + spy.counts[co.TPDO_BASE[1] + node]
        assert d["torque_while_disabled"] == 0
    assert record["runs"] == 1 and record["steps"] == 0          # the run is over: the arm is back at its start


def test_a_drives_record_holds_its_power_state_transitions_and_its_time_enabled(folder):
    summary, _, emulator = can_run(duration=0.1)
    record = emulator.record()
    for d in record["drives"]:
        states = [(before, after) for _, before, after in d["transitions"]]
        assert (co.SWITCHED_ON, co.OPERATION_ENABLED) in states and states[-1][1] == co.SWITCH_ON_DISABLED
        assert d["enables"] == 1 and d["enabled_s"] > 0 and d["state"] == co.SWITCH_ON_DISABLED
        left = [t for t, before, _ in d["transitions"] if before == co.OPERATION_ENABLED]
        assert d["last_disable_wall"] == left[-1]
        assert d["nmt"] == "stopped" and d["bus_off"] is False
    json.dumps(record, allow_nan=False)                                        # plain JSON as it is


def test_an_rpdo_asking_for_torque_of_a_drive_not_enabled_is_counted(folder):
    with served(CAN_VIRTUAL, folder / "c.sock") as (emulator, _):
        for sub, entry in ((1, 0x60400010), (2, 0x60710010), (0, 2)):     # RPDO1: controlword, target torque
            emulator.drives[0].od[(co.RPDO_MAP, sub)][0] = entry            # (as the master's set-up maps it)
        bus = can.Bus(interface="virtual", channel=emulator.drive_options.bus["channel"])
        try:
            for can_id, data in (co.nmt(co.NMT_START, 1), co.rpdo1(1, co.CW_SHUTDOWN, 0),
                                 co.rpdo1(1, co.CW_SHUTDOWN, 100)):
                bus.send(can.Message(arbitration_id=can_id, data=data, is_extended_id=False))
            assert wait_for(lambda: emulator.drives[0].record.received["rpdo"] == 2)
        finally:
            bus.shutdown()
        first, second = ask(str(folder / "c.sock"), {"command": "record"})["drives"]
    assert first["torque_while_disabled"] == 1 and first["state"] == co.READY_TO_SWITCH_ON
    assert second["torque_while_disabled"] == 0 and second["received"] == {}


def test_a_mit_command_asking_for_torque_outside_motor_mode_is_counted(folder):
    with served(MIT_VIRTUAL, folder / "c.sock") as (emulator, _):
        ranges = emulator.motors[0].ranges
        bus = can.Bus(interface="virtual", channel=emulator.drive_options.bus["channel"])
        try:
            for frame in (mit.torque_command(1, 0.0, ranges), mit.torque_command(1, 5.0, ranges),
                          mit.special(1, "enter"), mit.torque_command(1, 5.0, ranges), mit.special(1, "exit")):
                bus.send(can.Message(arbitration_id=frame[0], data=frame[1], is_extended_id=False))
            assert wait_for(lambda: emulator.motors[0].record.received["exit"] == 1)
        finally:
            bus.shutdown()
        first = ask(str(folder / "c.sock"), {"command": "record"})["drives"][0]
    assert first["torque_while_disabled"] == 1                 # the 5 Nm before enter; zero torque is not counted
    assert first["received"] == {"command": 3, "enter": 1, "exit": 1} and first["sent"]["reply"] >= 2
    assert [(a, b) for _, a, b in first["transitions"]] == [("idle", "motor mode"), ("motor mode", "idle")]
    assert first["enables"] == 1 and first["last_disable_wall"] is not None


# ====================================================================== what is refused
def as_line(request: dict) -> bytes:
    return json.dumps(request).encode() + b"\n"


BAD = {   # what is sent, what the error says
    "unknown kind": (as_line({"command": "inject", "kind": "melt", "joint": 1}), ("inject.kind", "melt")),
    "joint 9": (as_line({"command": "inject", "kind": "emcy", "joint": 9}), ("joint 9", "has 2 joints")),
    "at": (as_line({"command": "inject", "kind": "emcy", "joint": 1, "at": 2}), ("no field 'at'",)),
    "no joint": (as_line({"command": "inject", "kind": "emcy"}), ("needs the field 'joint'",)),
    "a float code": (as_line({"command": "inject", "kind": "emcy", "joint": 1, "code": 1.5}), ("inject.code",)),
    "unknown command": (as_line({"command": "reboot"}), ("unknown command 'reboot'",)),
    "a field of none": (as_line({"command": "record", "joint": 1}), ("record takes no field 'joint'",)),
    "not JSON": (b"{nope\n", ("not JSON",)),
    "NaN": (b'{"command": "inject", "kind": "emcy", "joint": 1, "code": NaN}\n', ("NaN",)),
    "a key twice": (b'{"command": "identify", "command": "record"}\n', ("'command' twice",)),
    "two lines": (b'{"command": "identify"}\n{"command": "record"}\n', ("more than one line",)),
    "not UTF-8": (b"\xff\xfe\n", ("not UTF-8",)),
    "too long": (b"{" + b" " * MAX_REQUEST, (f"over {MAX_REQUEST} bytes",)),
}


@pytest.mark.parametrize("request_line, expected", BAD.values(), ids=BAD.keys())
def test_a_bad_request_is_one_error_line_and_the_emulator_goes_on(folder, request_line, expected):
    with served(CAN_VIRTUAL, folder / "c.sock") as (emulator, server):
        reply = exchange(folder / "c.sock", request_line)
        [line] = reply.decode().splitlines()
        answer = json.loads(line)
        assert answer["ok"] is False and set(answer) == {"ok", "error"}
        for text in expected:
            assert text in answer["error"], answer["error"]
        assert ask(str(folder / "c.sock"), {"command": "identify"})["ok"] is True
        assert emulator._thread.is_alive() and emulator.drives[0].events == []   # nothing was injected
        assert server.counters()["refused"] == 1


def test_a_client_that_sends_no_complete_line_is_refused_and_dropped(folder):
    with served(CAN_VIRTUAL, folder / "c.sock") as (_, server):
        server.read_deadline = 0.2
        with socket.socket(socket.AF_UNIX, socket.SOCK_STREAM) as s:
            s.settimeout(10.0)
            s.connect(str(folder / "c.sock"))
            s.sendall(b'{"command": ')
            reply = json.loads(s.recv(65536))
        assert reply["ok"] is False and "no complete request line" in reply["error"]
        assert wait_for(lambda: server.counters()["dropped"] == 1)     # counted once the reply has gone out


def as_user(path: Path, uid: int, data: bytes) -> dict:
    """What a process of ``uid`` (and group) gets for ``data``."""
    return json.loads(as_another_user(uid, uid, [], lambda: exchange(path, data)))


@pytest.mark.skipif(os.geteuid() != 0, reason="connecting as another user needs root")
def test_another_user_is_refused_even_where_the_file_lets_it_connect(folder):
    with served(CAN_VIRTUAL, folder / "c.sock") as (emulator, _):
        folder.chmod(0o711)
        (folder / "c.sock").chmod(0o666)       # the file's mode is the first gate: open, so the uid is the only one
        reply = as_user(folder / "c.sock", 65534, as_line({"command": "inject", "kind": "emcy", "joint": 1}))
        assert reply == {"ok": False, "error": "uid 65534 is neither root nor the emulator's user"}
        assert emulator.drives[0].events == []


# ====================================================================== the socket's life
def test_the_socket_is_removed_when_rtctl_emulate_stops_on_sigterm(folder):
    control = folder / "c.sock"
    proc = emulate(CAN_UDP, control, f"driver.bus.port={udp_port()}")
    try:
        assert ask(str(control), {"command": "identify"})["ok"] is True
    finally:
        err = stop(proc)
    assert not control.exists()
    assert "control socket closed: 1 answered, 0 refused, 0 dropped" in err


def test_rtctl_emulate_refuses_a_control_path_that_holds_a_file(folder):
    (folder / "c.sock").write_text("mine")
    done = subprocess.run([*RTCTL, "emulate", str(CAN_UDP), "--control", str(folder / "c.sock"),
                           "--set", f"driver.bus.port={udp_port()}"], cwd=REPO, capture_output=True, text=True,
                          timeout=60)
    assert done.returncode == 2
    [line] = done.stderr.splitlines()
    assert "--control" in line and "a regular file is there" in line
    assert (folder / "c.sock").read_text() == "mine"
