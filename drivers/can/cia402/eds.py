"""A drive's object dictionary from its EDS (CiA 306), checked against what the master does with it.

A joint may name its drive's EDS (or DCF, an EDS with the values of one
device).  :meth:`DriveDictionary.from_eds` reads it with ``canopen.import_od``;
:func:`check_plan` then checks, before the first SDO, every object of the
set-up plan (:data:`PLAN`, the SDO reads and writes of
:class:`rtctl.drivers.can.cia402.setup.DriveSetup`, with their sizes): that it
exists, that it is readable or writable as the master uses it, and that its
data type has the size the master sends or expects; and that every object the
master maps into TPDO1, TPDO2 and RPDO1
(:data:`rtctl.drivers.can.cia402.codec.TPDO1_MAP` etc.) exists, is
PDO-mappable and has the mapped size.  The messages name each object by the
EDS's own name (``0x60C2:01 'Interpolation time period value'``).

Objects a drive may lack (:data:`PLAN` entries with ``optional``: 0x1006,
0x60C2, 0x605A; the set-up notes their absence and goes on) are a warning,
returned; every other problem is an :class:`EdsMismatch`, all of a file's at
once.  An EdsMismatch is a DriverError (the drive cannot be set up) that no
retry mends, so, like :class:`rtctl.model.errors.BusConfigError`, it is a
ConfigError too: exit code 2, not 3.

A file that is missing, not an EDS, or that canopen cannot read is a
ConfigError naming the file and, where it can be told, the line.

``driver.eds`` is a list of :class:`EdsFile` (``- file: PATH``, resolved like
every ``file`` key); :func:`load_for_joints` reads one per joint, or one for all.
Without an EDS nothing here runs: the fixed objects of
:mod:`rtctl.drivers.can.cia402.codec` are the default, and :func:`describe`
names objects by the standards' names (CiA 301 / CiA 402) alone.
"""
from __future__ import annotations

import configparser
import io
import os
import re
import stat
from dataclasses import dataclass

import canopen
from canopen import objectdictionary as cod
from canopen.objectdictionary import datatypes as dt

from rtctl.drivers.can.cia402 import codec as co
from rtctl.model.errors import ConfigError, DriveMismatch
from rtctl.model.schema import param

MAX_EDS_BYTES = 8 << 20          # 8 MiB: the largest vendor EDS files are about 1 MiB
SUFFIXES = (".eds", ".dcf")      # what canopen reads as CiA 306 (EPF is another format)


class EdsMismatch(DriveMismatch):
    """The drive's EDS says it cannot do what the master's set-up does: a
    :class:`rtctl.model.errors.DriveMismatch`, exit code 2."""


# ================================================================ the set-up plan
@dataclass(frozen=True)
class Use:
    """One object the master reads (``r``), writes (``w``) or both (``rw``) by SDO at set-up."""
    index: int
    sub: int
    size: int                 # bytes the master sends or expects
    access: str               # "r", "w" or "rw"
    name: str                 # the standard's name, for messages when the EDS lacks the object
    signed: bool = False      # the standard's type is an INTEGERn, not an UNSIGNEDn
    optional: bool = False    # a drive without it gets a note, not a failure (DriveSetup._write_optional)
    when: str = ""            # used only if this option is set (see :func:`plan`); "": always


def _pdo_uses() -> tuple[Use, ...]:
    """The PDO objects DriveSetup._map_pdos writes: COB-ID sub 1 of all four RPDOs and TPDOs
    (invalid while mapping, then valid or left invalid), and of the PDOs it maps (RPDO1;
    TPDO1, TPDO2) the mapping's count sub 0, its entries and the transmission type sub 2."""
    out = []
    for kind, comm, mapping, used in (("RPDO", co.RPDO_COMM, co.RPDO_MAP, (co.RPDO1_MAP,)),
                                      ("TPDO", co.TPDO_COMM, co.TPDO_MAP, (co.TPDO1_MAP, co.TPDO2_MAP))):
        for p in range(4):
            out.append(Use(comm + p, 1, 4, "w", f"COB-ID used by {kind}{p + 1}"))
            if p >= len(used):
                continue
            out.append(Use(mapping + p, 0, 1, "w", f"Number of mapped application objects in {kind}{p + 1}"))
            out.extend(Use(mapping + p, sub, 4, "w", f"Application object {sub} of {kind}{p + 1}")
                       for sub in range(1, len(used[p]) + 1))
            out.append(Use(comm + p, 2, 1, "w", f"Transmission type of {kind}{p + 1}"))
    return tuple(out)


# Every SDO of DriveSetup.run, in its order.  A change of setup.py that reads or writes another
# object adds it here (tests/test_cia402_eds.py runs the set-up and compares).
PLAN: tuple[Use, ...] = (
    Use(co.DEVICE_TYPE, 0, 4, "r", "Device type"),
    Use(co.CONTROLWORD, 0, 2, "w", "Controlword"),
    Use(co.MODES_OF_OPERATION, 0, 1, "w", "Modes of operation", signed=True),
    Use(co.MODES_OF_OPERATION_DISPLAY, 0, 1, "r", "Modes of operation display", signed=True),
    Use(co.RATED_TORQUE, 0, 4, "r", "Motor rated torque"),
    Use(co.MAX_TORQUE, 0, 2, "rw", "Max torque", optional=True),   # an EPOS4 limits its current instead
    *_pdo_uses(),
    Use(co.PRODUCER_HEARTBEAT, 0, 2, "w", "Producer heartbeat time"),
    Use(co.CONSUMER_HEARTBEAT, 1, 4, "w", "Consumer heartbeat time", when="drive_heartbeat_timeout_ms"),
    Use(co.CYCLE_PERIOD, 0, 4, "rw", "Communication cycle period", optional=True),
    Use(co.INTERPOLATION_PERIOD, 1, 1, "rw", "Interpolation time period value", optional=True),
    Use(co.INTERPOLATION_PERIOD, 2, 1, "rw", "Interpolation time index", signed=True, optional=True),
    Use(co.QUICK_STOP_OPTION, 0, 2, "rw", "Quick stop option code", signed=True, optional=True,
        when="quick_stop_option"),
)

# The objects the master maps into its PDOs: (PDO, index, sub, bits, the master's access to it).
PDO_OBJECTS: tuple[tuple[str, int, int, int, str], ...] = tuple(
    (pdo, index, sub, bits, access)
    for pdo, entries, access in (("TPDO1", co.TPDO1_MAP, "r"), ("TPDO2", co.TPDO2_MAP, "r"),
                                 ("RPDO1", co.RPDO1_MAP, "w"))
    for index, sub, bits in entries)

# Names of the standards (CiA 301, CiA 402) for the objects the master uses, and the records
# among them (named with a sub-index even at sub 0).
STANDARD_NAMES: dict[tuple[int, int], str] = {(u.index, u.sub): u.name for u in PLAN}
STANDARD_NAMES.update({
    (co.STATUSWORD, 0): "Statusword", (co.POSITION_ACTUAL, 0): "Position actual value",
    (co.VELOCITY_ACTUAL, 0): "Velocity actual value", (co.TARGET_TORQUE, 0): "Target torque",
    (co.TORQUE_ACTUAL, 0): "Torque actual value", (co.ERROR_REGISTER, 0): "Error register",
    (co.ERROR_CODE, 0): "Error code", (co.ABORT_CONNECTION_OPTION, 0): "Abort connection option code",
    (co.CONSUMER_HEARTBEAT, 0): "Highest sub-index supported",
    (co.INTERPOLATION_PERIOD, 0): "Highest sub-index supported",
})
_RECORDS = {co.CONSUMER_HEARTBEAT, co.INTERPOLATION_PERIOD} | {
    base + p for base in (co.RPDO_COMM, co.RPDO_MAP, co.TPDO_COMM, co.TPDO_MAP) for p in range(4)}


def plan(options=None) -> tuple[Use, ...]:
    """The objects the set-up will use with ``options`` (a ``CanServoOptions``): 0x1016:01 only
    with a non-zero ``drive_heartbeat_timeout_ms``, 0x605A only with a ``quick_stop_option``.
    Without options, all of :data:`PLAN`."""
    if options is None:
        return PLAN
    def used(u: Use) -> bool:
        if not u.when:
            return True
        value = getattr(options, u.when)
        return value is not None if u.when == "quick_stop_option" else bool(value)
    return tuple(u for u in PLAN if used(u))


# ================================================================ data types
_TYPE_NAMES = {value: name for name, value in vars(dt).items()
               if name.isupper() and isinstance(value, int) and not name.endswith("_TYPES")}
_SIZES = {dt.BOOLEAN: 1, dt.INTEGER8: 1, dt.INTEGER16: 2, dt.INTEGER24: 3, dt.INTEGER32: 4, dt.INTEGER40: 5,
          dt.INTEGER48: 6, dt.INTEGER56: 7, dt.INTEGER64: 8, dt.UNSIGNED8: 1, dt.UNSIGNED16: 2,
          dt.UNSIGNED24: 3, dt.UNSIGNED32: 4, dt.UNSIGNED40: 5, dt.UNSIGNED48: 6, dt.UNSIGNED56: 7,
          dt.UNSIGNED64: 8, dt.REAL32: 4, dt.REAL64: 8}


def type_name(data_type: int | None) -> str:
    """UNSIGNED16 for 0x0006, as CiA 301 names its data types."""
    if data_type is None:
        return "of no data type"
    return _TYPE_NAMES.get(data_type, f"of data type 0x{data_type:04X}")


def describe(index: int, sub: int = 0, dictionary: DriveDictionary | None = None) -> str:
    """``0x60C2:01 'Interpolation time period value'``: by the EDS's name where there is one,
    else the standard's; a plain variable without its sub-index (``0x6040 'Controlword'``)."""
    if dictionary is not None:
        return dictionary.label(index, sub)
    return _label(index, sub, index in _RECORDS or sub != 0, STANDARD_NAMES.get((index, sub), ""))


def _label(index: int, sub: int, with_sub: bool, name: str) -> str:
    where = f"0x{index:04X}:{sub:02X}" if with_sub else f"0x{index:04X}"
    return f"{where} '{name}'" if name else where


# ================================================================ the dictionary
class DriveDictionary:
    """One drive's object dictionary as its EDS describes it (``od``: canopen's ObjectDictionary).

    ``node`` and ``joint`` (from 0) start the messages as the set-up's do
    (``can_servo: node 3 (joint 2): drive.eds: ...``); ``node`` also resolves ``$NODEID``.
    """

    def __init__(self, od: cod.ObjectDictionary, path: str, node: int | None = None, joint: int | None = None):
        self.od, self.path, self.node, self.joint = od, path, node, joint

    @classmethod
    def from_eds(cls, path, node: int | None = None, joint: int | None = None) -> DriveDictionary:
        """Read ``path`` (an .eds or .dcf file) with canopen.import_od; ConfigError naming the file
        (and the line where it can be told) if it is missing, unreadable or malformed."""
        name = os.fspath(path)
        text = _read_text(name)
        source = io.StringIO(text)
        source.name = name                     # import_od picks its reader by the name's suffix
        try:
            od = canopen.import_od(source, node)
        except Exception as exc:   # noqa: BLE001 -- canopen and configparser fail in many ways on a bad file
            raise ConfigError(_parse_problem(name, text, exc)) from None
        if not any(True for _ in od):
            raise ConfigError(f"{name}: no object sections ([1000], [6040], ...): not an EDS file")
        return cls(od, name, node, joint)

    # -------------------------------------------------------------- look-up
    @property
    def where(self) -> str:
        """The start of every message about this file."""
        who = "can_servo: "
        if self.node is not None:
            who += f"node {self.node}" + (f" (joint {self.joint + 1})" if self.joint is not None else "") + ": "
        return f"{who}{self.path}: "

    def variable(self, index: int, sub: int = 0) -> cod.ODVariable | None:
        """The EDS's entry of ``index:sub``, or None if the EDS has none."""
        obj = self.od.get(index)
        if obj is None:
            return None
        if isinstance(obj, cod.ODVariable):
            return obj if sub == 0 else None
        var = obj.subindices.get(sub)
        if var is None and isinstance(obj, cod.ODArray) and sub > 0 and 1 in obj.subindices:
            # CompactSubObj: one description for subs 1..n, n the default of sub 0
            count = obj.subindices.get(0)
            if count is not None and isinstance(count.default, int) and sub <= count.default:
                var = obj[sub]
        return var

    def name(self, index: int, sub: int = 0) -> str:
        """The object's ParameterName in the EDS, or the standard's name if the EDS lacks it
        ("" if neither knows it)."""
        var = self.variable(index, sub)
        return var.name if var is not None else STANDARD_NAMES.get((index, sub), "")

    def label(self, index: int, sub: int = 0) -> str:
        """``0x60C2:01 'Interpolation time period value'`` (see :func:`describe`)."""
        obj = self.od.get(index)
        with_sub = not isinstance(obj, cod.ODVariable) if obj is not None else (index in _RECORDS or sub != 0)
        return _label(index, sub, with_sub, self.name(index, sub))

    # -------------------------------------------------------------- checks
    def check_write(self, index: int, sub: int, size: int) -> cod.ODVariable:
        """The entry the master writes ``size`` bytes to; EdsMismatch if it cannot."""
        return self._check_one(Use(index, sub, size, "w", STANDARD_NAMES.get((index, sub), "")))

    def check_read(self, index: int, sub: int, size: int) -> cod.ODVariable:
        """The entry the master reads ``size`` bytes from; EdsMismatch if it cannot."""
        return self._check_one(Use(index, sub, size, "r", STANDARD_NAMES.get((index, sub), "")))

    def _check_one(self, use: Use) -> cod.ODVariable:
        problems, warnings = [], []
        var = self._check(use, problems, warnings)
        if problems:
            raise EdsMismatch(self.where + "; ".join(problems))
        return var

    def check(self, uses=PLAN, pdo_objects=PDO_OBJECTS) -> list[str]:
        """Check every object of ``uses`` and ``pdo_objects``: raises one EdsMismatch naming every
        problem; returns the warnings (optional objects missing, signedness other than the standard's)."""
        problems: list[str] = []
        warnings: list[str] = []
        for use in uses:
            self._check(use, problems, warnings)
        for pdo, index, sub, bits, access in pdo_objects:
            self._check_pdo(pdo, index, sub, bits, access, problems)
        problems.extend(self._check_profile())
        if problems:
            raise EdsMismatch(self.where + "; ".join(dict.fromkeys(problems)))
        return [self.where + w for w in warnings]

    def _check(self, use: Use, problems: list[str], warnings: list[str]) -> cod.ODVariable | None:
        var = self.variable(use.index, use.sub)
        what = f"object {self.label(use.index, use.sub) if var is not None else self._standard_label(use)}"
        if var is None:
            missing = f"{what} does not exist ({self._absence(use.index, use.sub)})"
            if use.optional:
                warnings.append(f"{missing}: optional, the set-up goes on without it")
            else:
                problems.append(missing)
            return None
        if "w" in use.access and not var.writable:
            problems.append(f"{what} is {_access_words(var.access_type)}")
        if "r" in use.access and not var.readable:
            problems.append(f"{what} is {_access_words(var.access_type)}, the master reads it"
                            + (" back" if "w" in use.access else ""))
        verb = "writes" if "w" in use.access else "reads"
        size = _SIZES.get(var.data_type)
        if size != use.size:
            problems.append(f"{what} is {type_name(var.data_type)}, the master {verb} {use.size} "
                            f"byte{'s' if use.size > 1 else ''}")
        elif var.data_type not in dt.INTEGER_TYPES:
            problems.append(f"{what} is {type_name(var.data_type)}, the master {verb} a {use.size}-byte integer")
        elif (var.data_type in dt.SIGNED_TYPES) != use.signed:
            standard = f"{'INTEGER' if use.signed else 'UNSIGNED'}{8 * use.size}"
            warnings.append(f"{what} is {type_name(var.data_type)}, the standard's {standard}: the master "
                            f"{verb} it as {standard}")
        return var

    def _check_pdo(self, pdo: str, index: int, sub: int, bits: int, access: str, problems: list[str]) -> None:
        var = self.variable(index, sub)
        if var is None:
            what = _label(index, sub, sub != 0, STANDARD_NAMES.get((index, sub), ""))
            problems.append(f"object {what} does not exist ({self._absence(index, sub)}); the master maps "
                            f"it into {pdo}")
            return
        what = f"object {self.label(index, sub)}"
        if not var.pdo_mappable:
            problems.append(f"{what} is not PDO-mappable (the master maps it into {pdo})")
        if 8 * _SIZES.get(var.data_type, 0) != bits:
            problems.append(f"{what} is {type_name(var.data_type)}, the master maps {bits} bits of it into {pdo}")
        if access == "r" and not var.readable:
            problems.append(f"{what} is {_access_words(var.access_type)}, the master maps it into {pdo}")
        if access == "w" and not var.writable:
            problems.append(f"{what} is {_access_words(var.access_type)}, the master maps it into {pdo}")

    def _check_profile(self) -> list[str]:
        """The EDS's device type 0x1000, where it gives one, must say CiA 402."""
        var = self.variable(co.DEVICE_TYPE, 0)
        value = None if var is None else (var.value if isinstance(var.value, int) else var.default)
        if isinstance(value, int) and value & 0xFFFF != co.PROFILE_402:
            return [(f"object {self.label(co.DEVICE_TYPE, 0)} is 0x{value:08X} in the EDS: device profile "
                    f"{value & 0xFFFF}, not a CiA 402 drive")]
        return []

    def _standard_label(self, use: Use) -> str:
        return _label(use.index, use.sub, use.index in _RECORDS or use.sub != 0, use.name)

    def _absence(self, index: int, sub: int) -> str:
        obj = self.od.get(index)
        if obj is None:
            return f"the EDS has no 0x{index:04X}"
        if isinstance(obj, cod.ODVariable):
            return f"the EDS's 0x{index:04X} '{obj.name}' is a single variable, without sub-index {sub:02X}"
        return f"the EDS's 0x{index:04X} '{obj.name}' has no sub-index {sub:02X}"

    def device(self) -> str:
        """Vendor and product as the EDS's [DeviceInfo] gives them ("" if it does not)."""
        info = self.od.device_information
        return " ".join(part for part in (info.vendor_name, info.product_name) if part)


@dataclass(frozen=True)
class EdsFile:
    """One entry of ``driver.eds``: the EDS of a joint's drive.  The key is named ``file`` so that
    the config loader resolves it against the YAML file that names it and refuses a FIFO or a
    device there (rtctl.runtime.config: keys named ``file``)."""

    file: str = param(doc="the drive's EDS or DCF (CiA 306, .eds / .dcf), relative to the YAML file")


def load_for_joints(files, nodes) -> list[DriveDictionary | None]:
    """The dictionary of each joint's drive: ``files`` (EdsFile entries or paths) empty, all None
    (today's fixed objects); one, every drive's; else one per joint.  ConfigError otherwise."""
    n = len(nodes)
    paths = [f.file if isinstance(f, EdsFile) else os.fspath(f) for f in files]
    if not paths:
        return [None] * n
    if len(paths) == 1:
        paths = paths * n
    if len(paths) != n:
        raise ConfigError(f"driver.eds: {len(paths)} files for {n} joints (give {n}, one for all, or none)")
    return [DriveDictionary.from_eds(path, node, joint) for joint, (path, node) in enumerate(zip(paths, nodes))]


def check_plan(dictionary: DriveDictionary, options=None) -> list[str]:
    """Check the whole set-up plan (:func:`plan` of ``options``) and the PDO objects up front,
    before any SDO: raises EdsMismatch naming every problem by name; returns the warnings."""
    return dictionary.check(plan(options))


def _access_words(access: str) -> str:
    return {"ro": "read-only", "const": "constant (read-only)", "wo": "write-only"}.get(
        access, f"of AccessType {access}")


# ================================================================ reading the file
def _read_text(name: str) -> str:
    """The text of ``name``, a regular file of at most MAX_EDS_BYTES; ConfigError if not."""
    if not name.lower().endswith(SUFFIXES):
        raise ConfigError(f"{name}: not an EDS file: the name must end in .eds or .dcf (CiA 306)")
    try:
        fd = os.open(name, os.O_RDONLY | getattr(os, "O_NONBLOCK", 0))   # a FIFO does not block the open
    except FileNotFoundError:
        raise ConfigError(f"{name}: EDS file not found") from None
    except OSError as exc:
        raise ConfigError(f"{name}: cannot read the EDS file: {exc.strerror or exc}") from None
    st = os.fstat(fd)
    if not stat.S_ISREG(st.st_mode):
        os.close(fd)
        raise ConfigError(f"{name}: not a regular file: cannot be an EDS file")
    with os.fdopen(fd, "rb") as f:
        if st.st_size > MAX_EDS_BYTES:
            raise ConfigError(f"{name}: larger than {MAX_EDS_BYTES >> 20} MiB: not an EDS file")
        try:
            raw = f.read(MAX_EDS_BYTES + 1)
        except OSError as exc:
            raise ConfigError(f"{name}: cannot read the EDS file: {exc.strerror or exc}") from None
    nul = raw.find(b"\0")
    if nul >= 0:
        raise ConfigError(f"{name}: binary data (a NUL byte at offset {nul}): not an EDS file")
    try:
        return raw.decode("utf-8-sig")
    except UnicodeDecodeError:
        return raw.decode("cp1252", errors="replace")   # CiA 306 says ASCII; vendor tools write Windows text


_SECTION = re.compile(r"^\s*\[([^\]]*)\]")
_SUB_SECTION = re.compile(r"^([0-9A-Fa-f]{4})[Ss]ub([0-9A-Fa-f]+)$")


def _sections(text: str) -> dict[str, int]:
    """Each section's name -> the line of its header (the first, 1-based)."""
    found: dict[str, int] = {}
    for number, line in enumerate(text.splitlines(), start=1):
        m = _SECTION.match(line)
        if m:
            found.setdefault(m.group(1), number)
    return found


def _parse_problem(name: str, text: str, exc: Exception) -> str:
    """What is wrong with the file, as precisely as the exception allows."""
    sections = _sections(text)
    if isinstance(exc, configparser.MissingSectionHeaderError):
        return f"{name}:{exc.lineno}: not an EDS file: {exc.line.strip()!r} comes before the first [section]"
    if isinstance(exc, configparser.ParsingError):
        lineno = exc.errors[0][0]
        lines = text.splitlines()
        line = lines[lineno - 1].strip() if 0 < lineno <= len(lines) else ""
        return f"{name}:{lineno}: malformed line {line!r}: not KEY=VALUE"
    if isinstance(exc, configparser.DuplicateSectionError):
        return f"{name}:{exc.lineno}: section [{exc.section}] appears twice"
    if isinstance(exc, configparser.DuplicateOptionError):
        return f"{name}:{exc.lineno}: {exc.option} appears twice in [{exc.section}]"
    if isinstance(exc, configparser.NoOptionError):
        line = sections.get(exc.section)
        return f"{name}:{line}: [{exc.section}] has no {exc.option}" if line else \
            f"{name}: [{exc.section}] has no {exc.option}"
    if isinstance(exc, configparser.NoSectionError):
        return f"{name}: no section [{exc.section}] (an object refers to it)"
    if isinstance(exc, KeyError):
        for section, line in sections.items():
            m = _SUB_SECTION.match(section)
            if m and not any(s.upper() == m.group(1).upper() for s in sections):
                return f"{name}:{line}: [{section}] is a sub-index of 0x{m.group(1).upper()}, which has no section"
        return f"{name}: an object is missing: {exc}"
    if isinstance(exc, ValueError):
        m = re.search(r"invalid literal for int\(\) with base \d+: '(.*)'$", str(exc))
        if m:
            for number, line in enumerate(text.splitlines(), start=1):
                key, eq, value = line.partition("=")
                if eq and value.split(";")[0].strip() == m.group(1):
                    return f"{name}:{number}: {key.strip()}={m.group(1)}: not a number"
            return f"{name}: {m.group(1)!r} is not a number"
    return f"{name}: malformed EDS: {type(exc).__name__}: {exc}"
