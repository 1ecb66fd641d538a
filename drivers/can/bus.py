"""What both CAN masters share: the bus and the cyclic machinery around it.

:func:`open_bus` opens python-can's bus from the config.  :class:`CyclicCanDriver`
is the base of :class:`rtctl.drivers.can.cia402.master.CanServo` and
:class:`rtctl.drivers.can.mit.master.MitServo`.  It owns:

- the bus: opened from ``options.bus`` at ``open`` (or given to the constructor,
  for tests), shut down at ``close`` only if it opened it;
- :meth:`~CyclicCanDriver.send`: one frame out, never raising; a failure is
  counted in ``counters["send_failed"]`` and latches a fault unless ``quiet``
  (the safe stop); a frame sent is counted per kind, ``counters["sent_<kind>"]``
  (the kinds are the master's, from its :meth:`~CyclicCanDriver._sent_kinds`
  table, looked up by CAN id; ``sent_other`` for an id not in it), so that a
  soak can check that the drives received every frame the master sent
  (docs/soak.md, the invariant ``frames``);
- :meth:`~CyclicCanDriver.drain` and :meth:`~CyclicCanDriver.collect`: the
  frames left from the last cycle (late ones), then the frames of this one until
  the master's cycle is complete or its deadline passes;
- each joint's misses in a row (:meth:`~CyclicCanDriver.count_misses`), which
  latch the master's own fault message at its limit;
- the dispatch of a received frame: error frames (bus-off latches a fault; the
  others are counted, and latch at ``bus_error_limit`` when the master has one, a
  leaky count losing one per clean cycle), extended and remote frames
  (``counters["unexpected"]``), malformed ones (:class:`FrameError`:
  ``counters["malformed"]`` and ``last_malformed``), never raising;
- ``counters`` and ``events`` (set-up and safe-stop steps, for logs and tests).

A master implements the protocol only, in the hooks of :class:`Driver` and
these narrower ones, as python-can's ``BusABC.recv`` leaves a backend only
``_recv_internal``: ``_setup`` and ``_teardown`` (its first and last frames on
the bus), ``_cycle`` (one read), ``_on_frame`` (what a frame means),
``_complete`` and ``_joint_in`` (what completes a cycle), ``_miss_fault`` (its
fault message), ``_sent_kinds`` (the kind of frame on each CAN id it sends on).
The frame layouts are in ``docs/can.md``.
"""
from __future__ import annotations

import time
from abc import abstractmethod

import can

from rtctl.drivers.base import Driver, Measurement
from rtctl.drivers.can.frames import CAN_ERR_BUSOFF, FrameError
from rtctl.model.errors import BusConfigError, DriverError
from rtctl.model.robot import Robot

# python-can's answers to arguments that no retry mends: an interface it does not know or whose
# library is missing (CanInterfaceNotImplementedError is a CanError too: checked first), bad arguments
_CONFIG_ERRORS = (NotImplementedError, ImportError, ValueError, TypeError)


def open_bus(kwargs: dict, backend: str) -> can.BusABC:
    """``can.Bus(**kwargs)``, the config's arguments unchanged.  Arguments python-can refuses are a
    BusConfigError, a bus that is in the config but not on the machine (no such device, down,
    refused) a DriverError; both name the arguments."""
    try:
        return can.Bus(**dict(kwargs))
    except _CONFIG_ERRORS as exc:
        raise BusConfigError(f"{backend}: cannot open the CAN bus {dict(kwargs)}: {exc}") from exc
    except (can.CanError, OSError) as exc:
        raise DriverError(f"{backend}: cannot open the CAN bus {dict(kwargs)}: {exc}") from exc


class CyclicCanDriver(Driver):
    """A master polling one drive per joint on one python-can bus, once per tick (see module doc).

    ``bus`` may be given already open (tests); ``bus_error_limit`` None: error
    frames other than bus-off are only counted.
    """

    backend: str                                 # the registry name, in messages
    # disable() ends with NMT stop / motor mode off: enabling again needs the set-up of open()
    reenable = False

    def __init__(self, robot: Robot, period: float, options, bus: can.BusABC | None = None,
                 bus_error_limit: int | None = None):
        super().__init__(robot, period, options)
        self.bus = bus
        self._own_bus = bus is None
        self.last_malformed = ""
        self._misses = [0] * self.n_joints       # per joint, cycles in a row it was not in
        self._bus_error_limit = bus_error_limit
        self._bus_errors = 0                     # leaky count of error frames
        self._sent_keys: dict[int, str] = {}     # CAN id -> "sent_<kind>": built at open, one lookup a frame

    # ================================================================ lifecycle
    def _open(self) -> None:
        if self.bus is None:
            self.bus = open_bus(self.options.bus, self.backend)
        self._sent_keys = {can_id: f"sent_{kind}" for can_id, kind in self._sent_kinds().items()}
        try:
            self._setup()
        except BaseException:
            self._close()                        # open failed: the base class will not call close()
            raise

    def _close(self) -> None:
        if self.bus is not None:
            self._teardown()
        if self._own_bus and self.bus is not None:
            self.bus.shutdown()
            self.bus = None

    def _read(self, out: Measurement) -> None:
        if self.bus is None:
            raise DriverError(f"{type(self).__name__}.read(): driver is closed, open it first")
        self._cycle(out)

    # ================================================================ bus i/o
    def send(self, can_id: int, data: bytes, quiet: bool = False, key: str | None = None) -> bool:
        """Send one base frame; a failure is counted and latches a bus fault (unless
        ``quiet``, in the safe stop, which must go on).  Never raises.  A frame sent counts
        in ``counters[key]``, by default its CAN id's ``sent_<kind>``: a key for frames that
        share an id but not a kind (MIT's special frames); a frame that failed counts only
        as ``send_failed``."""
        try:
            self.bus.send(can.Message(arbitration_id=can_id, data=data, is_extended_id=False))
        except (can.CanError, OSError) as exc:
            self.counters["send_failed"] += 1
            if not quiet:
                self._latch_fault(f"CAN bus error: cannot send frame 0x{can_id:03X}: {exc}")
            return False
        self.counters[key or self._sent_keys.get(can_id, "sent_other")] += 1
        return True

    def drain(self) -> None:
        """Handle every frame already received: each came after its cycle's deadline, so it is late."""
        bus = self.bus
        while True:
            msg = bus.recv(0.0)
            if msg is None:
                return
            self._dispatch(msg, late=True)

    def collect(self, deadline: float) -> bool:
        """Handle frames until the cycle is complete or ``deadline`` (monotonic) passes; True if complete.
        Frames already received count even when the deadline has passed by the time we look (the MIT
        master looks for a tick's replies a period after its commands went out)."""
        bus = self.bus
        while not self._complete():
            msg = bus.recv(max(0.0, deadline - time.monotonic()))
            if msg is None:
                break
            self._dispatch(msg, late=False)
        return self._complete()

    # ================================================================ cycle bookkeeping
    def clean_cycle(self) -> None:
        """A complete cycle: no joint has missed in a row, and one error frame is forgiven."""
        misses = self._misses
        for i in range(self.n_joints):           # in place: nothing allocated per tick
            misses[i] = 0
        if self._bus_errors:
            self._bus_errors -= 1

    def count_misses(self, counter: str, limit: int) -> None:
        """An incomplete cycle: each joint not in counts in ``counters[counter]`` and one
        more miss in a row, which latches the master's :meth:`_miss_fault` at ``limit``."""
        misses = self._misses
        for i in range(self.n_joints):
            if self._joint_in(i):
                misses[i] = 0
                continue
            misses[i] += 1
            self.counters[counter] += 1
            if misses[i] >= limit and self.fault is None:     # the message is built once
                self._latch_fault(self._miss_fault(i, misses[i]))

    # ================================================================ received frames
    def _dispatch(self, msg: can.Message, late: bool) -> None:
        """One received frame: counted, used, or turned into a latched fault; never raises."""
        if msg.is_error_frame:
            self._on_error_frame(msg.arbitration_id)
            return
        if msg.is_extended_id or msg.is_remote_frame:
            self.counters["unexpected"] += 1     # neither protocol here uses them
            return
        try:
            self._on_frame(msg.arbitration_id, msg.data, late)
        except FrameError as exc:
            self.counters["malformed"] += 1
            self.last_malformed = str(exc)

    def _on_error_frame(self, error_class: int) -> None:
        self.counters["error_frames"] += 1
        if error_class & CAN_ERR_BUSOFF:
            self._latch_fault(f"CAN bus-off (error frame, class 0x{error_class:03X})")
            return
        if self._bus_error_limit is None:
            return
        self._bus_errors += 1
        if self._bus_errors >= self._bus_error_limit:
            self._latch_fault(f"CAN bus errors: {self._bus_errors} error frames (leaky count)")

    # ================================================================ protocol hooks
    @abstractmethod
    def _setup(self) -> None:
        """The protocol's set-up on the open bus; raising closes the bus again."""

    def _teardown(self) -> None:
        """The protocol's last frames before the bus closes; quiet, never raises."""

    def _sent_kinds(self) -> dict[int, str]:
        """The kind of frame the master sends on each CAN id (e.g. ``{0x080: "sync"}``), counted as
        ``sent_<kind>`` by :meth:`send`; the emulated drives count what they receive by the same names.
        Called once at open, so that a send costs one lookup and one increment."""
        return {}

    @abstractmethod
    def _cycle(self, out: Measurement) -> None:
        """One read on the open bus: start the cycle, :meth:`collect`, fill ``out`` if complete."""

    @abstractmethod
    def _on_frame(self, can_id: int, data: bytearray, late: bool) -> None:
        """A base data frame: use or count it; a frame that does not fit raises FrameError."""

    @abstractmethod
    def _complete(self) -> bool:
        """Every frame of this cycle is in."""

    @abstractmethod
    def _joint_in(self, i: int) -> bool:
        """Every frame of joint ``i`` in this cycle is in."""

    @abstractmethod
    def _miss_fault(self, i: int, misses: int) -> str:
        """The fault of joint ``i`` not in for ``misses`` cycles in a row."""
