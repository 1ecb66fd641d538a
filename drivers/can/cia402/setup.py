"""The SDO set-up of one CiA 402 drive at ``open``, through the ``canopen`` package.

:class:`DriveSetup` checks the device profile 0x1000 (402), sends Disable
voltage by SDO (0x6040 = 0: a drive an earlier session left in Operation
enabled lets go of the arm before anything else changes), puts the drive in
cyclic synchronous torque mode (0x6060 = 10, 0x6061 read back), reads the
rated torque 0x6076, lowers the max torque 0x6072 to what the joint's limit
needs and reads it back, maps TPDO1/2 and RPDO1
(:mod:`rtctl.drivers.can.cia402.codec`, the other PDOs disabled), sets the
heartbeat producer 0x1017 and the drive's consumer of the master's heartbeat
0x1016:1, the cycle objects 0x1006 (communication cycle period) and 0x60C2
(interpolation time period) to the loop's period, and the quick stop option
code 0x605A when the config sets one.

The torque the drive can apply (:class:`DriveLimits`): 0x6071 is an INTEGER16
per mille of the motor's rated torque, and the drive clamps it to 0x6072; at
the joint each per mille is rated * gear_ratio * gear_efficiency / 1000 Nm.
When either bound is below the robot's torque limit the set-up fails naming
the node, the joint and both numbers, or, with
``driver.allow_lower_torque_limit``, notes it and runs with the lower limit.

A drive without 0x1006 or 0x60C2 (SDO abort 0x06020000, object does not exist;
many drives lack 0x60C2) gets a note, not a failure; one that reads back
another value than was written fails.  Notes go to ``notes``, which the master
copies into its ``events``.  The master's state is left alone:
:class:`rtctl.drivers.can.cia402.master.CanServo` keeps it.

Every SDO transfer takes only the reply that answers it (CiA 301: the
command specifier, the multiplexer index:sub-index of an initiate reply or an
abort, the toggle bit of a segment).  Replies queued before the request, and
any other that comes while it waits, are stale: the drive's late answer to a
request that timed out (``_boot`` retries 0x1000 on a drive slow to answer),
a reply to an earlier session.  canopen's own upload and download take the
next reply whatever it answers, and once failed a set-up with "Unexpected
response 0x43" (docs/soak.md).  Stale replies are dropped and counted
(``stale``, a note), never taken and never a failure; the frames still go
through canopen's SdoClient (its queue of replies, its send, its abort).
"""
from __future__ import annotations

import logging
import math
import queue
import struct
import time
from dataclasses import dataclass

import canopen

from rtctl.drivers.can.cia402 import codec as co
from rtctl.drivers.can.cia402.eds import describe
from rtctl.model.errors import DriveMismatch, DriverError

MISSING = (co.ABORT_NO_OBJECT, co.ABORT_NO_SUBINDEX)    # SDO aborts of an object the drive lacks
NO_MAX_TORQUE = 0xFFFF       # DriveLimits.max_permille of a drive without 0x6072: beyond any int16 command
# CiA 301 SDO frames: the command byte (its top three bits the command specifier), then the multiplexer
_COMMAND, _TOGGLE, _LAST, _EXPEDITED, _SIZE_INDICATED = 0xE0, 0x10, 0x01, 0x02, 0x01
_DOWNLOAD, _UPLOAD, _UPLOAD_SEGMENT = 0x20, 0x40, 0x60            # the client's requests
_UPLOAD_REPLY, _DOWNLOAD_REPLY, _ABORT = 0x40, 0x60, 0x80         # the server's replies
_MUX, _MUX_REQUEST = struct.Struct("<HB"), struct.Struct("<BHB")
ABORT_TIMED_OUT, ABORT_OUT_OF_MEMORY = 0x0504_0000, 0x0504_0005
MAX_UPLOAD = 64              # bytes: the set-up reads objects of 4 at most; a segmented upload longer is aborted


@dataclass(frozen=True)
class DriveLimits:
    """What one drive was found to be at set-up."""
    rated: float          # the motor's rated torque 0x6076, Nm
    max_permille: int     # 0x6072 as read back, per mille of rated
    torque_limit: float   # Nm at the joint: the robot's limit, or less where the drive cannot reach it


class DriveSetup:
    """The SDO configuration of one drive through a canopen RemoteNode.

    ``options`` is the master's ``CanServoOptions``; ``joint`` counts from 0; ``torque_limit``
    the joint's, Nm; ``scale`` its :class:`rtctl.drivers.can.cia402.units.JointScale` (the gear);
    ``period`` the loop's, s; ``dictionary`` the drive's EDS
    (:class:`rtctl.drivers.can.cia402.eds.DriveDictionary`, checked already), which names the
    objects in messages and says which optional ones the drive lacks; None: the fixed objects.
    """

    def __init__(self, remote, options, joint: int, torque_limit: float, scale, period: float,
                 dictionary=None):
        self.remote, self.options, self.torque_limit = remote, options, torque_limit
        self.joint, self.scale, self.period = joint, scale, period
        self.dictionary = dictionary
        self.node = remote.id
        self.notes: list[str] = []
        self.stale = 0                       # SDO replies dropped: they answered no request of ours
        self._last_stale = b""

    def run(self) -> DriveLimits:
        """Configure the drive.  A drive that does not fit raises DriverError.  Stale SDO replies
        dropped on the way are noted."""
        try:
            return self._configure()
        finally:
            if self.stale:
                self.notes.append(f"can_servo: node {self.node}: SDO set-up{self._stale_note()}")

    def _configure(self) -> DriveLimits:
        device = self._boot()
        if device & 0xFFFF != co.PROFILE_402:
            raise DriveMismatch(f"can_servo: node {self.node}: device type 0x{device:08X} is not a CiA 402 drive")
        self.write(co.CONTROLWORD, 0, co.CW_DISABLE_VOLTAGE, 2)
        self.write(co.MODES_OF_OPERATION, 0, co.CYCLIC_SYNC_TORQUE, 1)
        mode = self.read(co.MODES_OF_OPERATION_DISPLAY, 0, signed=True)
        if mode != co.CYCLIC_SYNC_TORQUE:
            raise DriveMismatch(f"can_servo: node {self.node}: 0x6061 reads {mode} after 0x6060 = 10; the drive "
                              "does not take cyclic synchronous torque mode")
        rated_mnm = self.read(co.RATED_TORQUE, 0)
        if rated_mnm <= 0:
            raise DriveMismatch(f"can_servo: node {self.node}: rated torque 0x6076 reads {rated_mnm} mNm")
        rated = rated_mnm / 1000.0
        max_permille = self._max_torque(rated)
        limit = self._reach(rated, max_permille)
        self._map_pdos()
        o = self.options
        self.write(co.PRODUCER_HEARTBEAT, 0, o.heartbeat_ms, 2)
        if o.drive_heartbeat_timeout_ms:
            self.write(co.CONSUMER_HEARTBEAT, 1, (o.master_node << 16) | o.drive_heartbeat_timeout_ms, 4)
        self._cycle_objects()
        self._quick_stop_option()
        return DriveLimits(rated, max_permille, limit)

    def _boot(self) -> int:
        """Device type 0x1000, retried until the drive answers or ``boot_timeout`` passes."""
        deadline = time.monotonic() + self.options.boot_timeout
        quiet = logging.getLogger("canopen.sdo.client")   # it logs every abort of a time-out while we wait
        level = quiet.level
        quiet.setLevel(logging.CRITICAL)
        try:
            while True:
                try:
                    return int.from_bytes(self._upload(co.DEVICE_TYPE, 0), "little")
                except canopen.SdoCommunicationError as exc:
                    if time.monotonic() > deadline:
                        raise DriverError(f"can_servo: node {self.node} does not answer SDO (0x1000) within "
                                          f"{self.options.boot_timeout:g} s: {exc}") from exc
                except Exception as exc:    # noqa: BLE001 -- an abort, a malformed reply
                    raise self._sdo_error("SDO read 0x1000", exc) from exc
        finally:
            quiet.setLevel(level)

    # ================================================================ torque
    def _max_torque(self, rated: float) -> int:
        """0x6072 lowered to what the joint's limit needs (never raised: it may guard the motor), read
        back.  A drive without 0x6072 (a maxon EPOS4 limits its current in an object of its own) gets
        a note, and only the int16 range of 0x6071 counts: NO_MAX_TORQUE."""
        needed = math.ceil(self.torque_limit / (rated * self.scale.torque_gain) * 1000.0 - 1e-9)
        if not self._has(co.MAX_TORQUE, 0, "max torque: the drive's own torque limit is not known to the master"):
            return NO_MAX_TORQUE
        if self.read(co.MAX_TORQUE, 0) > needed:
            self.write(co.MAX_TORQUE, 0, min(needed, 0xFFFF), 2)
        return self.read(co.MAX_TORQUE, 0)

    def _reach(self, rated: float, max_permille: int) -> float:
        """The joint's limit as this drive can apply it: a set-up error (or, allowed, a note and a lower
        limit) when the int16 range of 0x6071 or 0x6072 as read back is below the robot's."""
        per_permille = rated * self.scale.torque_gain / 1000.0      # Nm at the joint
        int16, drive = co.INT16_MAX * per_permille, max_permille * per_permille
        reach = min(int16, drive)
        if reach >= self.torque_limit * (1.0 - 1e-9):
            return self.torque_limit
        s = self.scale
        what = (f"the target torque 0x6071 (INTEGER16, per mille) reaches {int16:.6g} Nm" if int16 <= drive
                else f"max torque 0x6072 reads {max_permille} per mille: {drive:.6g} Nm")
        problem = (f"can_servo: node {self.node} (joint {self.joint + 1}): {what} at the joint (rated torque "
                   f"0x6076 {rated:g} Nm x gear {s.gear:g} x efficiency {s.efficiency:g}), below its torque "
                   f"limit {self.torque_limit:g} Nm")
        if not self.options.allow_lower_torque_limit:
            raise DriveMismatch(f"{problem}; raise the drive's limit, lower the robot's, or set "
                              "driver.allow_lower_torque_limit: true")
        self.notes.append(f"{problem}: the joint's limit is lowered to {reach:.6g} Nm "
                          "(driver.allow_lower_torque_limit)")
        return reach

    # ================================================================ PDOs
    def _map_pdos(self) -> None:
        maps = {co.TPDO_COMM: (co.TPDO_MAP, co.TPDO_BASE, (co.TPDO1_MAP, co.TPDO2_MAP)),
                co.RPDO_COMM: (co.RPDO_MAP, co.RPDO_BASE, (co.RPDO1_MAP,))}
        for comm, (mapping, bases, used) in maps.items():
            for p in range(4):
                cob = bases[p] + self.node
                self.write(comm + p, 1, cob | co.PDO_COB_INVALID, 4)   # COB-ID invalid while mapping
                if p >= len(used):
                    continue
                self.write(mapping + p, 0, 0, 1)
                for sub, (index, subindex, bits) in enumerate(used[p], start=1):
                    self.write(mapping + p, sub, co.pdo_mapping_entry(index, subindex, bits), 4)
                self.write(mapping + p, 0, len(used[p]), 1)
                self.write(comm + p, 2, self._transmission_type(comm), 1)
                self.write(comm + p, 1, cob, 4)

    def _transmission_type(self, comm: int) -> int:
        if comm == co.RPDO_COMM and self.options.command_timing == "on_arrival":
            return co.ASYNC_EVENT
        return co.SYNC_EVERY_CYCLE

    # ================================================================ cycle objects, quick stop
    def _cycle_objects(self) -> None:
        """0x1006 and 0x60C2 to the loop's period, each read back; a drive lacking one gets a note."""
        us = round(self.period * 1e6)
        if self._write_optional(co.CYCLE_PERIOD, 0, us, 4, "communication cycle period"):
            got = self.read(co.CYCLE_PERIOD, 0)
            if got != us:
                raise DriveMismatch(f"can_servo: node {self.node}: 0x1006 (communication cycle period) reads "
                                  f"{got} us after {us} us was written")
        value, index = co.interpolation_period(self.period)
        what = "interpolation time period"
        if abs(co.interpolation_seconds(value, index) - self.period) > 1e-9 * self.period:
            self.notes.append(f"can_servo: node {self.node}: 0x60C2 ({what}) cannot hold {self.period:g} s exactly: "
                              f"{value} x 10^{index} s written")
        if not (self._write_optional(co.INTERPOLATION_PERIOD, 1, value, 1, what)
                and self._write_optional(co.INTERPOLATION_PERIOD, 2, index, 1, what)):
            return
        got = self.read(co.INTERPOLATION_PERIOD, 1), self.read(co.INTERPOLATION_PERIOD, 2, signed=True)
        if abs(co.interpolation_seconds(*got) - co.interpolation_seconds(value, index)) > 1e-9 * self.period:
            raise DriveMismatch(f"can_servo: node {self.node}: 0x60C2 (interpolation time period) reads "
                              f"{got[0]} x 10^{got[1]} s after {value} x 10^{index} s (the loop's period, "
                              f"{self.period * 1e3:g} ms) was written")

    def _quick_stop_option(self) -> None:
        option = self.options.quick_stop_option
        if option is None:
            return                                   # the drive's own, as its integrator set it
        self.write(co.QUICK_STOP_OPTION, 0, option, 2)
        got = self.read(co.QUICK_STOP_OPTION, 0, signed=True)
        if got != option:
            raise DriveMismatch(f"can_servo: node {self.node}: 0x605A (quick stop option code) reads {got} after "
                              f"{option} was written")

    # ================================================================ SDO
    def read(self, index: int, sub: int, signed: bool = False) -> int:
        try:
            return int.from_bytes(self._upload(index, sub), "little", signed=signed)
        except Exception as exc:    # noqa: BLE001 -- a malformed reply fails in its own ways
            raise self._sdo_error(f"SDO read {describe(index, sub, self.dictionary)}", exc) from exc

    def write(self, index: int, sub: int, value: int, size: int) -> None:
        try:
            self._download(index, sub, _raw(value, size))
        except Exception as exc:    # noqa: BLE001
            raise self._sdo_error(f"SDO write {describe(index, sub, self.dictionary)} = {value}", exc) from exc

    def _has(self, index: int, sub: int, what: str) -> bool:
        """Whether the drive has an optional object (one upload of it); False, and a note, if not."""
        return self._optional(index, sub, what, lambda: self._upload(index, sub), "SDO read")

    def _write_optional(self, index: int, sub: int, value: int, size: int, what: str) -> bool:
        """Write an object the drive may lack: False, and a note, if it does."""
        return self._optional(index, sub, what, lambda: self._download(index, sub, _raw(value, size)),
                              "SDO write", f" = {value}", "; not set")

    def _optional(self, index: int, sub: int, what: str, transfer, action: str, value: str = "",
                  not_done: str = "") -> bool:
        """Run the SDO ``transfer`` of an object the drive may lack: False, and a note, if it lacks
        it, by its EDS (without asking the drive) or by its SDO abort; any other failure raises."""
        if self.dictionary is not None and self.dictionary.variable(index, sub) is None:
            self.notes.append(f"can_servo: node {self.node}: no 0x{index:04X}:{sub:02X} ({what}) in its EDS{not_done}")
            return False
        try:
            transfer()
            return True
        except canopen.SdoAbortedError as exc:
            if exc.code not in MISSING:
                raise self._sdo_error(f"{action} {describe(index, sub, self.dictionary)}{value}", exc) from exc
            self.notes.append(f"can_servo: node {self.node}: no 0x{index:04X}:{sub:02X} ({what}): {exc}{not_done}")
            return False
        except Exception as exc:    # noqa: BLE001 -- a malformed reply fails in its own ways
            raise self._sdo_error(f"{action} {describe(index, sub, self.dictionary)}{value}", exc) from exc

    def _sdo_error(self, action: str, exc: Exception) -> DriverError:
        if isinstance(exc, (canopen.SdoAbortedError, canopen.SdoCommunicationError)):
            return DriverError(f"can_servo: node {self.node}: {action}: {exc}")
        return DriverError(f"can_servo: node {self.node}: {action}: malformed reply: {exc!r}")

    # ================================================================ SDO transfers, each reply matched
    # (module doc): canopen's SdoClient carries the frames, its queue fed by the network's notifier
    def _upload(self, index: int, sub: int) -> bytes:
        """An SDO upload, expedited or segmented as the drive answers (CiA 301)."""
        mux = _MUX.pack(index, sub)
        first = self._exchange(_MUX_REQUEST.pack(_UPLOAD, index, sub) + bytes(4), mux,
                               lambda r: r[0] & _COMMAND == _UPLOAD_REPLY and r[1:4] == mux)
        command = first[0]
        if command & _EXPEDITED:
            return bytes(first[4:8 - ((command >> 2) & 3) if command & _SIZE_INDICATED else 8])
        data, toggle = b"", 0
        while True:
            reply = self._exchange(bytes((_UPLOAD_SEGMENT | toggle,)) + bytes(7), mux,
                                   lambda r, t=toggle: r[0] & (_COMMAND | _TOGGLE) == t)
            data += reply[1:8 - ((reply[0] >> 1) & 7)]
            if reply[0] & _LAST:
                return data
            if len(data) > MAX_UPLOAD:
                self.remote.sdo.abort(ABORT_OUT_OF_MEMORY)
                raise canopen.SdoCommunicationError(f"segmented upload longer than {MAX_UPLOAD} bytes")
            toggle ^= _TOGGLE

    def _download(self, index: int, sub: int, raw: bytes) -> None:
        """An expedited SDO download of 1 to 4 bytes (every object the set-up writes)."""
        mux = _MUX.pack(index, sub)
        command = _DOWNLOAD | _EXPEDITED | _SIZE_INDICATED | (4 - len(raw)) << 2
        self._exchange(_MUX_REQUEST.pack(command, index, sub) + raw.ljust(4, b"\0"), mux,
                       lambda r: r[0] & _COMMAND == _DOWNLOAD_REPLY and r[1:4] == mux)

    def _exchange(self, request: bytes, mux: bytes, answers) -> bytes:
        """Send ``request`` and return its reply, the first frame that ``answers`` it; an abort of
        this transfer (its multiplexer ``mux``) raises SdoAbortedError.  Replies already queued are
        stale, and so is every other frame that comes meanwhile.  No reply within the SDO time-out
        is an SdoCommunicationError, after our abort of the transfer (as canopen does)."""
        sdo = self.remote.sdo
        replies = sdo.responses
        while not replies.empty():
            self._stale(replies.get_nowait())
        sdo.send_request(request)
        deadline = time.monotonic() + sdo.RESPONSE_TIMEOUT
        while True:
            try:
                reply = replies.get(timeout=max(0.0, deadline - time.monotonic()))
            except queue.Empty:
                sdo.abort(ABORT_TIMED_OUT)
                raise canopen.SdoCommunicationError(f"No SDO response received{self._stale_note()}") from None
            if len(reply) != 8:
                raise ValueError(f"SDO reply of {len(reply)} bytes ({reply.hex(' ')}), not 8")
            if reply[0] & _COMMAND == _ABORT and reply[1:4] == mux:
                raise canopen.SdoAbortedError(int.from_bytes(reply[4:8], "little"))
            if answers(reply):
                return reply
            self._stale(reply)

    def _stale(self, reply: bytes) -> None:
        """A reply that answers no request of ours: counted, the last kept for the note."""
        self.stale += 1
        self._last_stale = reply

    def _stale_note(self) -> str:
        """": 2 stale SDO replies dropped (the last 0x43 for 0x1000:00)", or nothing."""
        if not self.stale:
            return ""
        r = self._last_stale
        names_object = len(r) >= 4 and r[0] & _COMMAND in (_UPLOAD_REPLY, _DOWNLOAD_REPLY, _ABORT)
        what = f" for 0x{int.from_bytes(r[1:3], 'little'):04X}:{r[3]:02X}" if names_object else ""
        return (f": {self.stale} stale SDO repl{'y' if self.stale == 1 else 'ies'} dropped (the last "
                f"0x{r[0]:02X}{what})")


def _raw(value: int, size: int) -> bytes:
    """``value`` as ``size`` little-endian bytes, two's complement if negative."""
    return (value & ((1 << (8 * size)) - 1)).to_bytes(size, "little")
