"""A drive's EDS (config/eds/): read with canopen, checked against the set-up plan before any SDO."""
from __future__ import annotations

import os
import queue
import re
from pathlib import Path

import pytest
from canopen.objectdictionary import datatypes as dt

from rtctl.drivers.can.cia402 import codec as co
from rtctl.drivers.can.cia402 import eds
from rtctl.drivers.can.cia402.eds import DriveDictionary, EdsMismatch, check_plan, describe, plan
from rtctl.drivers.can.cia402.master import CanServoOptions
from rtctl.drivers.can.cia402.setup import DriveSetup
from rtctl.drivers.can.cia402.units import JointScale
from rtctl.model.errors import ConfigError, DriverError

from support import CONFIG

EDS_DIR = CONFIG / "eds"
EMULATED = EDS_DIR / "rtctl_emulated_drive.eds"
EPOS4 = EDS_DIR / "epos4_50_15_can_ec90flat_gp52c_mile800_node1.dcf"
NODE, JOINT = 3, 1                       # messages: "node 3 (joint 2)"


def options(**kw) -> CanServoOptions:
    return CanServoOptions(bus={}, nodes=(NODE,), **kw)


def load(path: Path) -> DriveDictionary:
    return DriveDictionary.from_eds(path, node=NODE, joint=JOINT)


def prefix(path: Path) -> str:
    return f"can_servo: node {NODE} (joint {JOINT + 1}): {path}: "


# ---------------------------------------------------------------- editing a copy of our EDS
def sections(text: str) -> list[tuple[str, list[str]]]:
    out, name, body = [], None, []
    for line in text.splitlines():
        m = re.match(r"^\[(.+)\]\s*$", line)
        if m:
            out.append((name, body))
            name, body = m.group(1), []
        body.append(line)
    out.append((name, body))
    return out


def edited(tmp_path: Path, drop=(), set_=None, name="drive.eds") -> Path:
    """A copy of the emulated drive's EDS without the sections ``drop`` (a section and its
    subs: "6076", "60C2"; or one "1016sub1"), with ``set_`` {(section, key): value} changed."""
    set_ = dict(set_ or {})
    lines = []
    for section, body in sections(EMULATED.read_text()):
        if section is not None and any(section == d or section.startswith(d + "sub") for d in drop):
            continue
        for line in body:
            key = line.partition("=")[0]
            if (section, key) in set_:
                line = f"{key}={set_.pop((section, key))}"
            lines.append(line)
    assert not set_, f"no such key: {set_}"
    path = tmp_path / name
    path.write_text("\n".join(lines) + "\n")
    return path


# ---------------------------------------------------------------- the shipped files
def test_the_emulated_drive_eds_loads_and_passes_the_whole_plan():
    d = load(EMULATED)
    assert check_plan(d) == []                           # every object of PLAN, none missing
    assert check_plan(d, options(quick_stop_option=2)) == []
    assert d.device() == "rtctl rtctl emulated CiA 402 drive"
    assert d.name(co.RATED_TORQUE) == "Motor rated torque"
    assert d.label(co.INTERPOLATION_PERIOD, 1) == "0x60C2:01 'Interpolation time period value'"
    assert d.label(co.CONTROLWORD) == "0x6040 'Controlword'"
    assert d.variable(co.TPDO_COMM + 1, 1).default == 0x280 + NODE        # $NODEID resolved
    assert d.variable(co.RPDO_COMM + 3, 1).default == co.PDO_COB_INVALID | (0x500 + NODE)


def test_the_emulator_answers_from_the_shipped_eds():
    """The emulated drive's dictionary is this file (a LocalNode built from it): what the master's
    set-up is checked against is what the emulator answers."""
    from rtctl.emulators.cia402 import Cia402Drive
    drive = Cia402Drive(NODE, JointScale(4096.0, 4096.0, 1.0, 0), 2.0, 1000, 3)
    answered = {(v.index, v.subindex) for obj in drive.local.object_dictionary.values()
                for v in (obj.subindices.values() if hasattr(obj, "subindices") else [obj])}
    in_eds = {(v.index, v.subindex) for obj in load(EMULATED).od.values()
              for v in (obj.subindices.values() if hasattr(obj, "subindices") else [obj])}
    assert answered == in_eds


def test_the_maxon_epos4_dcf_passes_the_plan_with_its_missing_objects_as_warnings():
    """A real CST drive: it has no 0x6072 (max torque: it limits its current in an object of its own)
    and no 0x1006; both are optional, so the set-up goes on and says so."""
    d = load(EPOS4)
    assert d.device() == "maxon motor ag EPOS4 Module 50/15"
    assert d.name(co.RATED_TORQUE) == "Motor rated torque"
    assert d.label(co.INTERPOLATION_PERIOD, 2) == "0x60C2:02 'Interpolation time index'"
    assert d.variable(co.TARGET_TORQUE).access_type == "rww"
    assert check_plan(d) == [
        prefix(EPOS4) + "object 0x6072 'Max torque' does not exist (the EDS has no 0x6072): optional, the set-up "
                        "goes on without it",
        prefix(EPOS4) + "object 0x1006 'Communication cycle period' does not exist (the EDS has no 0x1006): "
                        "optional, the set-up goes on without it"]


# ---------------------------------------------------------------- what a drive's EDS can lack
@pytest.mark.parametrize("drop, set_, message", [
    (("6076",), None, "object 0x6076 'Motor rated torque' does not exist (the EDS has no 0x6076)"),
    (("1016sub1",), None, ("object 0x1016:01 'Consumer heartbeat time' does not exist (the EDS's 0x1016 "
                          "'Consumer heartbeat time' has no sub-index 01)")),
    ((), {("60C2sub1", "AccessType"): "ro"}, "object 0x60C2:01 'Interpolation time period value' is read-only"),
    ((), {("1A00sub0", "AccessType"): "const"},
     "object 0x1A00:00 'Number of mapped application objects in TPDO1' is constant (read-only)"),
    ((), {("6061", "AccessType"): "wo"}, ("object 0x6061 'Modes of operation display' is write-only, the master "
                                         "reads it")),
    ((), {("6072", "AccessType"): "wo"}, "object 0x6072 'Max torque' is write-only, the master reads it back"),
    ((), {("6072", "DataType"): "0x0005"}, "object 0x6072 'Max torque' is UNSIGNED8, the master writes 2 bytes"),
    ((), {("6076", "DataType"): "0x0008"}, ("object 0x6076 'Motor rated torque' is REAL32, the master reads a "
                                           "4-byte integer")),
    ((), {("6077", "PDOMapping"): "0"}, ("object 0x6077 'Torque actual value' is not PDO-mappable (the master "
                                        "maps it into TPDO2)")),
    ((), {("6064", "DataType"): "0x0003"}, ("object 0x6064 'Position actual value' is INTEGER16, the master maps "
                                           "32 bits of it into TPDO1")),
    ((), {("6071", "AccessType"): "ro"}, ("object 0x6071 'Target torque' is read-only, the master maps it into "
                                         "RPDO1")),
    (("6041",), None, ("object 0x6041 'Statusword' does not exist (the EDS has no 0x6041); the master maps it "
                      "into TPDO1")),
    ((), {("1000", "DefaultValue"): "0x00000191"}, ("object 0x1000 'Device type' is 0x00000191 in the EDS: "
                                                   "device profile 401, not a CiA 402 drive")),
])
def test_an_eds_the_set_up_cannot_use_is_refused_naming_the_object(tmp_path, drop, set_, message):
    path = edited(tmp_path, drop, set_)
    with pytest.raises(EdsMismatch) as err:
        check_plan(load(path))
    assert str(err.value) == prefix(path) + message
    assert isinstance(err.value, DriverError) and isinstance(err.value, ConfigError)


def test_every_problem_of_a_file_is_named_at_once(tmp_path):
    path = edited(tmp_path, drop=("6076",), set_={("6077", "PDOMapping"): "0", ("1017", "AccessType"): "ro"})
    with pytest.raises(EdsMismatch) as err:
        check_plan(load(path))
    assert str(err.value) == prefix(path) + "; ".join((
        "object 0x6076 'Motor rated torque' does not exist (the EDS has no 0x6076)",
        "object 0x1017 'Producer heartbeat time' is read-only",
        "object 0x6077 'Torque actual value' is not PDO-mappable (the master maps it into TPDO2)"))


def test_missing_optional_objects_are_warnings(tmp_path):
    path = edited(tmp_path, drop=("1006", "60C2", "605A"))
    d = load(path)
    assert check_plan(d) == [prefix(path) + w for w in (
        ("object 0x1006 'Communication cycle period' does not exist (the EDS has no 0x1006): optional, the set-up "
        "goes on without it"),
        ("object 0x60C2:01 'Interpolation time period value' does not exist (the EDS has no 0x60C2): optional, "
        "the set-up goes on without it"),
        ("object 0x60C2:02 'Interpolation time index' does not exist (the EDS has no 0x60C2): optional, the "
        "set-up goes on without it"),
        ("object 0x605A 'Quick stop option code' does not exist (the EDS has no 0x605A): optional, the set-up "
        "goes on without it"))]
    assert len(check_plan(d, options())) == 3            # no quick_stop_option: 0x605A is not used


def test_an_optional_object_the_master_cannot_write_is_an_error(tmp_path):
    path = edited(tmp_path, set_={("605A", "AccessType"): "ro"})
    assert check_plan(load(path), options()) == []      # not written without quick_stop_option
    with pytest.raises(EdsMismatch, match=r"object 0x605A 'Quick stop option code' is read-only$"):
        check_plan(load(path), options(quick_stop_option=2))


def test_a_signedness_other_than_the_standards_is_a_warning(tmp_path):
    path = edited(tmp_path, set_={("6060", "DataType"): "0x0005"})
    assert check_plan(load(path)) == [prefix(path) + "object 0x6060 'Modes of operation' is UNSIGNED8, the "
                                      "standard's INTEGER8: the master writes it as INTEGER8"]


def test_the_heartbeat_consumer_is_checked_only_when_the_master_sets_it(tmp_path):
    path = edited(tmp_path, drop=("1016",))
    assert check_plan(load(path), options(drive_heartbeat_timeout_ms=0)) == []
    with pytest.raises(EdsMismatch, match=r"0x1016:01 'Consumer heartbeat time' does not exist"):
        check_plan(load(path), options())


def test_check_read_and_check_write_of_one_object():
    d = load(EMULATED)
    assert d.check_read(co.POSITION_ACTUAL, 0, 4).name == "Position actual value"
    assert d.check_write(co.INTERPOLATION_PERIOD, 2, 1).data_type == dt.INTEGER8
    with pytest.raises(EdsMismatch) as err:
        d.check_write(co.STATUSWORD, 0, 2)
    assert str(err.value) == prefix(EMULATED) + "object 0x6041 'Statusword' is read-only"
    with pytest.raises(EdsMismatch) as err:
        d.check_write(co.CONTROLWORD, 0, 4)
    assert str(err.value) == prefix(EMULATED) + "object 0x6040 'Controlword' is UNSIGNED16, the master writes 4 bytes"
    with pytest.raises(EdsMismatch) as err:
        d.check_read(0x7000, 0, 2)
    assert str(err.value) == prefix(EMULATED) + "object 0x7000 does not exist (the EDS has no 0x7000)"


def test_objects_are_named_by_the_standard_without_an_eds():
    assert describe(co.INTERPOLATION_PERIOD, 1) == "0x60C2:01 'Interpolation time period value'"
    assert describe(co.MAX_TORQUE) == "0x6072 'Max torque'"
    assert describe(co.TPDO_MAP, 0) == "0x1A00:00 'Number of mapped application objects in TPDO1'"
    assert describe(0x2345, 0) == "0x2345"
    assert describe(co.RATED_TORQUE, 0, load(EPOS4)) == "0x6076 'Motor rated torque'"


def test_an_eds_mismatch_exits_2_not_the_retried_3():
    from rtctl.cli import exit_code
    assert exit_code(EdsMismatch("x")) == 2


# ---------------------------------------------------------------- the plan is the set-up's
class SdoServerInMemory:
    """The side of canopen's SdoClient the set-up uses (``responses``, ``send_request``, ``abort``,
    ``RESPONSE_TIMEOUT``), each request answered at once by CiA 301's rules from ``drive``'s objects:
    expedited downloads, expedited or segmented uploads."""

    RESPONSE_TIMEOUT = 0.3

    def __init__(self, drive: RecordingRemote):
        self.drive, self.responses, self._segments = drive, queue.Queue(), b""

    def send_request(self, request: bytes) -> None:
        command, mux = request[0], bytes(request[1:4])
        index, sub = int.from_bytes(mux[:2], "little"), mux[2]
        if command & 0xE0 == 0x40:                        # initiate upload
            raw = self.drive.upload(index, sub)
            if len(raw) <= 4:
                self._reply(bytes((0x43 | (4 - len(raw)) << 2,)) + mux + raw.ljust(4, b"\0"))
            else:
                self._segments = raw
                self._reply(bytes((0x41,)) + mux + len(raw).to_bytes(4, "little"))
        elif command & 0xE0 == 0x60:                      # upload segment, toggle in bit 4
            part, self._segments = self._segments[:7], self._segments[7:]
            last = 0 if self._segments else 1
            self._reply(bytes(((command & 0x10) | (7 - len(part)) << 1 | last,)) + part.ljust(7, b"\0"))
        elif command & 0xE0 == 0x20:                      # expedited download
            self.drive.download(index, sub, bytes(request[4:8 - ((command >> 2) & 3)]))
            self._reply(bytes((0x60,)) + mux + bytes(4))

    def abort(self, code: int) -> None:
        pass

    def _reply(self, frame: bytes) -> None:
        self.responses.put(frame)


class RecordingRemote:
    """A drive behind canopen's RemoteNode interface (``id``, ``sdo``: an SdoClient answered in memory),
    holding the EDS's default values, recording every SDO the set-up makes."""

    def __init__(self, d: DriveDictionary, values: dict):
        self.id = NODE
        self.sdo = SdoServerInMemory(self)
        self.used: list[tuple[int, int, int, str]] = []
        self.raw: dict[tuple[int, int], bytes] = {}
        for (index, sub), value in values.items():
            self.raw[(index, sub)] = value
        self.d = d

    def _size(self, index, sub):
        return eds._SIZES[self.d.variable(index, sub).data_type]

    def upload(self, index, sub):
        raw = self.raw.get((index, sub))
        if raw is None:
            var = self.d.variable(index, sub)
            default = var.default if isinstance(var.default, int) else 0
            raw = (default & ((1 << (8 * self._size(index, sub))) - 1)).to_bytes(self._size(index, sub), "little")
        self.used.append((index, sub, len(raw), "r"))
        return raw

    def download(self, index, sub, raw, force_segment=False):
        self.used.append((index, sub, len(raw), "w"))
        self.raw[(index, sub)] = bytes(raw)
        if index == co.MODES_OF_OPERATION:            # the drive takes the mode
            self.raw[(co.MODES_OF_OPERATION_DISPLAY, 0)] = bytes(raw)


def test_the_plan_is_every_sdo_the_set_up_makes():
    """DriveSetup against a drive made of the emulated EDS: every SDO it makes is in PLAN with
    that size and direction, and every entry of PLAN is made (the plan is not stale)."""
    d = load(EMULATED)
    remote = RecordingRemote(d, {(co.RATED_TORQUE, 0): (2000).to_bytes(4, "little")})    # 2 Nm
    o = options(quick_stop_option=2)
    # a 1.5 Nm joint limit needs 750 per mille: 0x6072 (1000) is lowered, so written too
    DriveSetup(remote, o, JOINT, 1.5, JointScale(4096.0, 4096.0, 1.0, 0), 0.001).run()
    planned = {(u.index, u.sub): u for u in plan(o)}
    outside = sorted({(f"0x{i:04X}:{s:02X}", n, a) for i, s, n, a in remote.used
                      if (i, s) not in planned or planned[(i, s)].size != n or a not in planned[(i, s)].access})
    assert outside == []
    unused = sorted(eds.describe(u.index, u.sub) for u in plan(o)
                    if not any((i, s) == (u.index, u.sub) for i, s, _, _ in remote.used))
    assert unused == []


# ---------------------------------------------------------------- files that are not an EDS
GOOD = "[6040]\nParameterName=Controlword\nObjectType=0x7\nDataType=0x0006\nAccessType=rw\nPDOMapping=1\n"


@pytest.mark.parametrize("text, message", [
    ("just words\n" + GOOD, r":1: not an EDS file: 'just words' comes before the first \[section\]$"),
    (GOOD + "no equals sign here\n", r":7: malformed line 'no equals sign here': not KEY=VALUE$"),
    (GOOD + GOOD, r":7: section \[6040\] appears twice$"),
    (GOOD + "AccessType=ro\n", r":7: AccessType appears twice in \[6040\]$"),
    (GOOD.replace("DataType=0x0006\n", ""), r":1: \[6040\] has no DataType$"),
    (GOOD + "\n[7000sub1]\nParameterName=x\nDataType=0x0005\nAccessType=rw\n",
     r":8: \[7000sub1\] is a sub-index of 0x7000, which has no section$"),
    (GOOD.replace("0x0006", "0xZZ"), r":4: DataType=0xZZ: not a number$"),
    ("", r": no object sections \(\[1000\], \[6040\], ...\): not an EDS file$"),
    ("[FileInfo]\nFileName=x.eds\n", r": no object sections"),
    ("[6040]\0\n", r": binary data \(a NUL byte at offset 6\): not an EDS file$"),
])
def test_a_malformed_eds_is_a_config_error_naming_the_file_and_line(tmp_path, text, message):
    path = tmp_path / "drive.eds"
    path.write_text(text)
    with pytest.raises(ConfigError) as err:
        DriveDictionary.from_eds(path)
    assert not isinstance(err.value, DriverError)
    assert str(err.value).startswith(str(path))
    assert re.search(message, str(err.value)), str(err.value)


def test_a_missing_or_unreadable_eds_is_a_config_error(tmp_path):
    with pytest.raises(ConfigError, match=r"drive\.eds: EDS file not found$"):
        DriveDictionary.from_eds(tmp_path / "drive.eds")
    (tmp_path / "folder.eds").mkdir()
    with pytest.raises(ConfigError, match=r"folder\.eds: not a regular file: cannot be an EDS file$"):
        DriveDictionary.from_eds(tmp_path / "folder.eds")
    (tmp_path / "drive.xdd").write_text(GOOD)
    with pytest.raises(ConfigError, match=r"drive\.xdd: not an EDS file: the name must end in \.eds or \.dcf"):
        DriveDictionary.from_eds(tmp_path / "drive.xdd")
    fifo = tmp_path / "fifo.eds"
    os.mkfifo(fifo)                                          # no writer: opening must not wait for one
    with pytest.raises(ConfigError, match=r"fifo\.eds: not a regular file"):
        DriveDictionary.from_eds(fifo)


def test_a_windows_encoded_eds_is_read(tmp_path):
    path = tmp_path / "drive.eds"
    path.write_bytes(GOOD.replace("Controlword", "Controlword \xb0").encode("cp1252").replace(b"\n", b"\r\n"))
    assert DriveDictionary.from_eds(path).name(co.CONTROLWORD) == "Controlword \xb0"


def test_one_eds_for_every_joint_or_one_each_or_none():
    assert eds.load_for_joints((), (1, 2)) == [None, None]
    both = eds.load_for_joints((eds.EdsFile(str(EMULATED)),), (4, 5))
    assert [(d.node, d.joint) for d in both] == [(4, 0), (5, 1)]
    assert both[1].where == f"can_servo: node 5 (joint 2): {EMULATED}: "
    assert both[1].variable(co.TPDO_COMM, 1).default == 0x180 + 5
    mixed = eds.load_for_joints((EMULATED, EPOS4), (1, 2))
    assert [d.device() for d in mixed] == ["rtctl rtctl emulated CiA 402 drive", "maxon motor ag EPOS4 Module 50/15"]
    with pytest.raises(ConfigError, match=r"^driver\.eds: 2 files for 3 joints \(give 3, one for all, or none\)$"):
        eds.load_for_joints((EMULATED, EPOS4), (1, 2, 3))


# ---------------------------------------------------------------- in a run file
def test_a_run_file_naming_an_eds_the_set_up_cannot_use_is_refused_at_build_before_the_bus_opens(tmp_path):
    from rtctl.runtime import runner
    from rtctl.runtime.config import load_run
    bad = edited(tmp_path, drop=("6076",))
    with pytest.raises(EdsMismatch, match=r"node 1 \(joint 1\): .*drive.eds: object 0x6076 'Motor rated torque' "
                                          r"does not exist"):
        runner.build(load_run(CONFIG / "can_virtual.yaml", [f"driver.eds=[{{file: {bad}}}]"]))


def test_the_shipped_can_run_file_names_the_emulated_drives_eds():
    from rtctl.runtime import runner
    from rtctl.runtime.config import load_run
    parts = runner.build(load_run(CONFIG / "can_virtual.yaml", []))
    assert [Path(d.path).name for d in parts.driver.dictionaries] == ["rtctl_emulated_drive.eds"] * 2
