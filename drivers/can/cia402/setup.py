"""The SDO set-up of one CiA 402 drive at ``open``, through the ``canopen`` package.

:class:`DriveSetup` checks the device profile 0x1000 (402), puts the drive in
cyclic synchronous torque mode (0x6060 = 10, 0x6061 read back), reads the
rated torque 0x6076, lowers the max torque 0x6072 to the robot's limit, maps
TPDO1/2 and RPDO1 (:mod:`rtctl.drivers.can.cia402.codec`, the other PDOs
disabled) and sets the heartbeat producer 0x1017 and the drive's consumer of
the master's heartbeat 0x1016:1.  It returns the rated torque and leaves the
master's state alone: :class:`rtctl.drivers.can.cia402.master.CanServo` keeps it.
"""
from __future__ import annotations

import logging
import math
import time

import canopen

from rtctl.drivers.can.cia402 import codec as co
from rtctl.model.errors import DriverError


class DriveSetup:
    """The SDO configuration of one drive through a canopen RemoteNode.

    ``options`` is the master's ``CanServoOptions``; ``torque_limit`` the joint's, Nm.
    """

    def __init__(self, remote, options, torque_limit: float):
        self.remote, self.options, self.torque_limit = remote, options, torque_limit
        self.node = remote.id

    def run(self) -> float:
        """Configure the drive; its rated torque (Nm).  A drive that does not fit raises DriverError."""
        device = self._boot()
        if device & 0xFFFF != co.PROFILE_402:
            raise DriverError(f"can_servo: node {self.node}: device type 0x{device:08X} is not a CiA 402 drive")
        self.write(co.MODES_OF_OPERATION, 0, co.CYCLIC_SYNC_TORQUE, 1)
        mode = self.read(co.MODES_OF_OPERATION_DISPLAY, 0, signed=True)
        if mode != co.CYCLIC_SYNC_TORQUE:
            raise DriverError(f"can_servo: node {self.node}: 0x6061 reads {mode} after 0x6060 = 10; the drive "
                              "does not take cyclic synchronous torque mode")
        rated_mnm = self.read(co.RATED_TORQUE, 0)
        if rated_mnm <= 0:
            raise DriverError(f"can_servo: node {self.node}: rated torque 0x6076 reads {rated_mnm} mNm")
        rated = rated_mnm / 1000.0
        own_limit = math.ceil(self.torque_limit / rated * 1000.0)
        self.write(co.MAX_TORQUE, 0, min(self.read(co.MAX_TORQUE, 0), own_limit, 0xFFFF), 2)
        self._map_pdos()
        o = self.options
        self.write(co.PRODUCER_HEARTBEAT, 0, o.heartbeat_ms, 2)
        if o.drive_heartbeat_timeout_ms:
            self.write(co.CONSUMER_HEARTBEAT, 1, (o.master_node << 16) | o.drive_heartbeat_timeout_ms, 4)
        return rated

    def _boot(self) -> int:
        """Device type 0x1000, retried until the drive answers or ``boot_timeout`` passes."""
        deadline = time.monotonic() + self.options.boot_timeout
        quiet = logging.getLogger("canopen.sdo.client")   # it warns of every time-out while we wait
        level = quiet.level
        quiet.setLevel(logging.CRITICAL)
        try:
            while True:
                try:
                    return int.from_bytes(self.remote.sdo.upload(co.DEVICE_TYPE, 0), "little")
                except canopen.SdoCommunicationError as exc:
                    if time.monotonic() > deadline:
                        raise DriverError(f"can_servo: node {self.node} does not answer SDO (0x1000) within "
                                          f"{self.options.boot_timeout:g} s: {exc}") from exc
                except canopen.SdoAbortedError as exc:
                    raise DriverError(f"can_servo: node {self.node}: SDO read 0x1000: {exc}") from exc
        finally:
            quiet.setLevel(level)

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

    def read(self, index: int, sub: int, signed: bool = False) -> int:
        try:
            return int.from_bytes(self.remote.sdo.upload(index, sub), "little", signed=signed)
        except (canopen.SdoAbortedError, canopen.SdoCommunicationError) as exc:
            raise DriverError(f"can_servo: node {self.node}: SDO read 0x{index:04X}:{sub:02X}: {exc}") from exc
        except Exception as exc:    # noqa: BLE001 -- canopen can fail on a malformed reply in its own ways
            raise DriverError(f"can_servo: node {self.node}: SDO read 0x{index:04X}:{sub:02X}: malformed "
                              f"reply: {exc!r}") from exc

    def write(self, index: int, sub: int, value: int, size: int) -> None:
        raw = (value & ((1 << (8 * size)) - 1)).to_bytes(size, "little")
        try:
            self.remote.sdo.download(index, sub, raw)
        except (canopen.SdoAbortedError, canopen.SdoCommunicationError) as exc:
            raise DriverError(f"can_servo: node {self.node}: SDO write 0x{index:04X}:{sub:02X} = {value}: "
                              f"{exc}") from exc
        except Exception as exc:    # noqa: BLE001
            raise DriverError(f"can_servo: node {self.node}: SDO write 0x{index:04X}:{sub:02X}: malformed "
                              f"reply: {exc!r}") from exc
