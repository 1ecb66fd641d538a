"""What every drive emulator shares: a python-can bus, the arm, a serving thread, a safe shutdown.

A protocol's emulator (:mod:`rtctl.emulators.cia402`, :mod:`rtctl.emulators.mit`)
subclasses :class:`BusEmulator` and writes only ``on_frame`` (one received base data frame)
and ``periodic`` (what is due at a time, e.g. heartbeats and time-outs).  The
arm is ``self.arm``, the pymunk physics of the direct ``pymunk`` backend
(:class:`rtctl.drivers.sim.pymunk_arm.PymunkArm`), stepped by the emulator
through the physics protocol; :meth:`restart_arm` puts it back at its initial
state.  ``on_frame`` and ``periodic`` run under ``self._lock``, so fault
injection from another thread is safe.

Every frame received from the master is counted per kind in ``counters``
(``received_<kind>``), by the names the master counts what it sent by
(``sent_<kind>``, rtctl.drivers.can.bus): the protocol says which frames are
the master's, by :meth:`BusEmulator.received_kinds` (a table by CAN id) or
:meth:`BusEmulator.received_kind` (when the payload tells, as MIT's special
frames).  Counted as they arrive, before the protocol looks at them: a frame a
drive does not act on (a bus-off drive, a malformed one) was received all the
same.  A soak compares the two (docs/soak.md, the invariant ``frames``).
"""
from __future__ import annotations

import signal
import threading
import time
from collections import Counter, deque

import can
import numpy as np

from rtctl.drivers.can.bus import open_bus
from rtctl.drivers.sim.driver import initial_vector
from rtctl.drivers.sim.pymunk_arm import PymunkArm, PymunkPlantOptions
from rtctl.model.errors import ConfigError, RtctlError
from rtctl.model.robot import Robot


def check_fault_joints(faults, n_joints: int) -> None:
    """ConfigError naming the entry if a scheduled fault names a joint the robot does not have."""
    for k, fault in enumerate(faults):
        if fault.joint > n_joints:
            raise ConfigError(f"emulator.faults[{k}].joint: {fault.joint}, the robot has {n_joints} joints")


TRANSITIONS_KEPT = 200        # power-state transitions a drive's record keeps, the latest


class DriveRecord:
    """What one emulated drive received, sent and did, for a process that checks invariants over a long run.

    ``received`` and ``sent`` count frames per kind (the protocol names them);
    ``state`` is the power state, and setting it to another value notes the
    transition (wall time, from, to; the last :data:`TRANSITIONS_KEPT`) and the
    time spent in ``enabled`` (the state that puts torque on the joint: CiA 402's
    Operation enabled, the MIT motor mode), counted on the monotonic clock so
    that a clock step does not bend it.  ``torque_while_disabled`` is the
    protocol's to count: commands asking for torque that came while not enabled.
    """

    __slots__ = ("received", "sent", "enabled", "transitions", "enables", "torque_while_disabled",
                 "last_disable_wall", "_state", "_enabled_s", "_enabled_since")

    def __init__(self, state: str, enabled: str):
        self.received: Counter = Counter()
        self.sent: Counter = Counter()
        self.enabled = enabled
        self.transitions: deque = deque(maxlen=TRANSITIONS_KEPT)   # (time.time(), from, to)
        self.enables = 0                  # times it entered ``enabled``
        self.torque_while_disabled = 0
        self.last_disable_wall: float | None = None   # time.time() when it last left ``enabled``
        self._state = state
        self._enabled_s = 0.0             # closed spells in ``enabled``, s
        self._enabled_since: float | None = None       # monotonic, while in ``enabled``

    @property
    def state(self) -> str:
        return self._state

    @state.setter
    def state(self, new: str) -> None:
        old = self._state
        if new == old:
            return
        wall, now = time.time(), time.monotonic()
        self.transitions.append((wall, old, new))
        if new == self.enabled:
            self.enables += 1
            self._enabled_since = now
        elif old == self.enabled:
            self._enabled_s += now - self._enabled_since
            self._enabled_since = None
            self.last_disable_wall = wall
        self._state = new

    def enabled_s(self, now: float) -> float:
        """Seconds spent in ``enabled`` up to ``now`` (monotonic), the current spell included."""
        ongoing = now - self._enabled_since if self._enabled_since is not None else 0.0
        return self._enabled_s + ongoing

    def snapshot(self, joint: int, node: int, now: float) -> dict:
        """The record as plain data (JSON): ``joint`` from 1, ``node`` its bus id, ``now`` monotonic."""
        return {"joint": joint, "node": node, "state": self._state, "received": dict(self.received),
                "sent": dict(self.sent), "enabled_s": self.enabled_s(now), "enables": self.enables,
                "torque_while_disabled": self.torque_while_disabled, "last_disable_wall": self.last_disable_wall,
                "transitions": [list(t) for t in self.transitions]}


class BusEmulator:
    thread_name = "bus-emulator"
    protocol = ""                 # what identify() calls the emulated drives: "cia402", "mit"
    fault_kinds: tuple = ()       # the kinds inject_fault() takes
    Fault: type = object          # the protocol's fault class (a config dataclass with kind, joint, at, ...)

    def __init__(self, robot: Robot, period: float, substeps: int, initial_q: tuple[float, ...],
                 bus_options: dict, bus: can.BusABC | None = None):
        """Move ``robot``'s arm (``substeps`` pymunk steps per ``period``, starting at rest at
        ``initial_q``) and serve ``bus``, or a bus opened from ``bus_options`` (``can.Bus``
        keyword arguments), which :meth:`stop` then shuts down."""
        self.arm = PymunkArm(robot, period, PymunkPlantOptions(substeps=substeps))
        self.q0 = initial_vector(initial_q, robot.n_joints, "emulator.initial_q")
        self.restart_arm()
        self.bus = bus if bus is not None else open_bus(bus_options, "emulate")
        self._own_bus = bus is None
        self.counters: Counter = Counter()
        # CAN id -> "received_<kind>"; the protocol's ids are set before this constructor runs
        self._received_keys = {can_id: f"received_{kind}" for can_id, kind in self.received_kinds().items()}
        self.steps = 0                                # plant periods simulated
        self.runs = 0                                 # runs ended (the master's safe stop seen)
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    def restart_arm(self) -> None:
        """The arm at its initial angles, at rest."""
        self.arm.reset(self.q0.copy(), np.zeros_like(self.q0))

    def handle(self, msg: can.Message, now: float) -> None:
        """One received frame.  Error, remote and extended frames are no protocol's here:
        counted, not handled; the rest are counted per kind when they are the master's
        (:meth:`received_kind`) and go to :meth:`on_frame`."""
        if msg.is_error_frame or msg.is_remote_frame or msg.is_extended_id:
            self.counters["ignored"] += 1
            return
        key = self.received_kind(msg)
        if key is not None:
            self.counters[key] += 1
        self.on_frame(msg, now)

    def received_kinds(self) -> dict[int, str]:
        """The kind of the master's frames on each CAN id (``{0x080: "sync", ...}``); the protocol's."""
        return {}

    def received_kind(self, msg: can.Message) -> str | None:
        """The counter key (``received_<kind>``) of a base data frame from the master, None for a frame
        that is not the master's (the drives' own, echoed; another node's).  By CAN id; a protocol whose
        payload tells the kind overrides it."""
        return self._received_keys.get(msg.arbitration_id)

    def on_frame(self, msg: can.Message, now: float) -> None:
        raise NotImplementedError

    def periodic(self, now: float) -> None:
        raise NotImplementedError

    def describe(self) -> str:
        """One line for the log: what is emulated."""
        return type(self).__name__

    def drive_records(self) -> list[tuple[int, DriveRecord]]:
        """(bus id, record) of each joint's drive, in joint order."""
        raise NotImplementedError

    def drive_extra(self, joint: int) -> dict:
        """What the protocol adds to a drive's record (e.g. CiA 402's NMT state); called under the lock."""
        return {}

    # -- seen from another process -----------------------------------------------------
    def identify(self) -> dict:
        """What the emulated drives are, for a client that must know before it injects faults."""
        return {"emulator": self.protocol, "joints": len(self.drive_records()),
                "nodes": [node for node, _ in self.drive_records()], "fault_kinds": list(self.fault_kinds)}

    def inject_fault(self, fault) -> None:
        """Inject ``fault`` (an instance of :attr:`Fault`; its ``at`` is not looked at) now; thread-safe.
        RtctlError if its joint is not one of the robot's."""
        n = len(self.drive_records())
        if not 1 <= fault.joint <= n:
            raise RtctlError(f"joint {fault.joint}: the emulated robot has {n} joint{'s' if n != 1 else ''}")
        with self._lock:
            self._inject(fault)

    def _inject(self, fault) -> None:
        raise NotImplementedError

    def record(self) -> dict:
        """What the emulator did so far, as plain data: plant periods simulated, runs ended, its frame
        counters and every drive's :class:`DriveRecord`, taken at one instant (under the lock)."""
        with self._lock:
            now = time.monotonic()
            drives = [{**r.snapshot(j + 1, node, now), **self.drive_extra(j + 1)}
                      for j, (node, r) in enumerate(self.drive_records())]
            return {"emulator": self.protocol, "steps": self.steps, "runs": self.runs,
                    "counters": dict(self.counters), "drives": drives}

    def serve(self, stop: threading.Event | None = None, poll: float = 0.005) -> None:
        """Answer frames until ``stop`` (or :meth:`stop`) is set."""
        stop = stop or self._stop
        while not stop.is_set() and not self._stop.is_set():
            msg = self.bus.recv(timeout=poll)
            now = time.monotonic()
            with self._lock:
                if msg is not None:
                    self.handle(msg, now)
                self.periodic(now)

    def start(self):
        """Serve in a daemon thread (tests, one process)."""
        self._thread = threading.Thread(target=self.serve, name=self.thread_name, daemon=True)
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
        if self._own_bus:
            self.bus.shutdown()

    def __enter__(self):
        return self.start()

    def __exit__(self, *exc):
        self.stop()
        return False


def serve_until_signalled(emulator: BusEmulator, log, also: str = "") -> int:
    """``rtctl emulate``: serve ``emulator`` in this process until SIGTERM or SIGINT.  ``also`` is
    added to the first log line (e.g. the control socket), which a parent process waits for."""
    stop = threading.Event()
    previous = {s: signal.signal(s, lambda *_: stop.set()) for s in (signal.SIGTERM, signal.SIGINT)}
    try:
        log(f"emulating {emulator.describe()}{'; ' + also if also else ''}; stop with SIGTERM or SIGINT")
        emulator.serve(stop)
    finally:
        emulator.stop()
        for s, handler in previous.items():
            signal.signal(s, handler)
    log(f"emulator stopped after {emulator.steps} steps; frames: {dict(emulator.counters)}")
    return 0
