"""What every CAN protocol here shares: the frame error, the bus-off flag, a frame's bits on the wire."""
from __future__ import annotations

# SocketCAN error class in the id of an error frame: the controller went bus-off
CAN_ERR_BUSOFF = 0x040


class FrameError(ValueError):
    """A frame whose id or payload does not fit what was expected of it."""

    def __init__(self, can_id: int, problem: str):
        super().__init__(f"CAN id 0x{can_id:03X}: {problem}")
        self.can_id = can_id


def frame_bits(dlc: int) -> int:
    """Bits on the wire of a classic base-format data frame of ``dlc`` bytes:
    44 + 8 dlc, plus worst-case stuff bits (34 + 8 dlc - 1) / 4, plus 3 bits of interframe space."""
    return 44 + 8 * dlc + (34 + 8 * dlc - 1) // 4 + 3
