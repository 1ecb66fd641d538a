"""What the CAN drivers (:mod:`rtctl.drivers.can.cia402.master`, :mod:`rtctl.drivers.can.mit.master`) share:
opening python-can's bus from the config, and sending a frame without raising."""
from __future__ import annotations

import can

from rtctl.model.errors import DriverError

_OPEN_ERRORS = (can.CanError, OSError, ValueError, TypeError, ImportError, NotImplementedError)


def open_bus(kwargs: dict, backend: str) -> can.BusABC:
    """``can.Bus(**kwargs)``, the config's arguments unchanged; a failure is a DriverError naming them."""
    try:
        return can.Bus(**dict(kwargs))
    except _OPEN_ERRORS as exc:
        raise DriverError(f"{backend}: cannot open the CAN bus {dict(kwargs)}: {exc}") from exc


def send(driver, can_id: int, data: bytes, quiet: bool = False) -> bool:
    """Send one frame on ``driver.bus``; a failure is counted in ``driver.counters`` and
    latches a bus fault (unless ``quiet``, in the safe stop).  Never raises."""
    try:
        driver.bus.send(can.Message(arbitration_id=can_id, data=data, is_extended_id=False))
        return True
    except (can.CanError, OSError) as exc:
        driver.counters["send_failed"] += 1
        if not quiet:
            driver._latch_fault(f"CAN bus error: cannot send frame 0x{can_id:03X}: {exc}")
        return False
