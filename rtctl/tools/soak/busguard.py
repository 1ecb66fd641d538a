"""A soak injects faults only where no real drive can hear them.

Fault injection (a drive's EMCY, lost TPDOs, a jump of the measurement) is
for the emulated drives of ``rtctl emulate``; on a bus that a real drive
shares, the daemon would command that drive through faults nobody meant for
it.  So a campaign with ``drives: emulate`` runs on a bus that cannot reach a
drive, checked before the emulator starts:

- the bus is one no hardware is on: ``udp_multicast`` (the campaign loader
  accepts only interface-local ``ff01::/16`` groups) or SocketCAN on a virtual
  device (``vcan``, under ``/sys/devices/virtual/net``).  A physical adapter
  (SocketCAN ``can0``, PCAN, Kvaser, ...) is refused: real drives may be on it,
  and MIT motors, which speak only when spoken to, cannot be heard first;
- nothing else talks on it: for ``LISTEN_S`` before the emulator starts, any
  frame heard means another node is there (a CiA 402 drive sends its
  heartbeat every 20-1000 ms), and the soak refuses, naming the frame ids.

A soak's own udp_multicast port (``rtctl soak`` picks a free one) is its own
by construction and is not listened on.
"""
from __future__ import annotations

import time
from collections import Counter
from pathlib import Path

from rtctl.drivers.can.bus import open_bus
from rtctl.model.errors import ConfigError

LISTEN_S = 1.2              # longer than the slowest heartbeat a drive is set up with here (1 s)
VIRTUAL_NET = Path("/sys/devices/virtual/net")
NO_HARDWARE = ("udp_multicast", "virtual")


def check_bus_for_emulation(bus: dict, where: str, listen: bool = True, listen_s: float = LISTEN_S) -> None:
    """ConfigError unless ``bus`` (the ``can.Bus`` keyword arguments at config key ``where``) can carry
    injected faults: no hardware on it and, when ``listen``, no frame heard for ``listen_s``."""
    if not bus:                     # not a CAN driver: rtctl emulate refuses it on its own
        return
    interface = str(bus.get("interface", ""))
    channel = str(bus.get("channel", ""))
    if interface not in NO_HARDWARE and not (interface == "socketcan" and is_virtual_netdev(channel)):
        raise ConfigError(f"{where}: {interface} {channel}: a campaign with drives: emulate injects faults, and "
                          f"this bus may reach real drives; run it on udp_multicast (ff01::) or a vcan device, "
                          f"or use drives: bus with operator commands only")
    if listen:
        heard = frames_heard(bus, listen_s)
        if heard:
            ids = ", ".join(f"0x{i:03X} ({n})" for i, n in sorted(heard.items())[:8])
            raise ConfigError(f"{where}: {interface} {channel}: other nodes talk on this bus before the emulator "
                              f"started (frame id (count): {ids}); fault injection needs a bus of its own")


def is_virtual_netdev(name: str) -> bool:
    """A network device of no hardware (vcan, veth, ...): the kernel lists it under virtual/net."""
    return bool(name) and "/" not in name and (VIRTUAL_NET / name).exists()


def frames_heard(bus: dict, listen_s: float) -> Counter:
    """Frame id -> count of every frame received on ``bus`` within ``listen_s``."""
    heard: Counter = Counter()
    b = open_bus(bus, "soak")
    try:
        deadline = time.monotonic() + listen_s
        while (left := deadline - time.monotonic()) > 0:
            msg = b.recv(left)
            if msg is None:
                break
            heard[msg.arbitration_id] += 1
    finally:
        b.shutdown()
    return heard
