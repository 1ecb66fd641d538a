"""What every drive emulator shares: a python-can bus, the arm, a serving thread, a safe shutdown.

A protocol's emulator (:mod:`rtctl.emulators.cia402`, :mod:`rtctl.emulators.mit`)
subclasses :class:`BusEmulator` and writes only ``on_frame`` (one received base data frame)
and ``periodic`` (what is due at a time, e.g. heartbeats and time-outs).  The
arm is ``self.arm``, the pymunk physics of the direct ``pymunk`` backend
(:class:`rtctl.drivers.sim.pymunk_arm.PymunkArm`), stepped by the emulator
through the physics protocol; :meth:`restart_arm` puts it back at its initial
state.  ``on_frame`` and ``periodic`` run under ``self._lock``, so fault
injection from another thread is safe.
"""
from __future__ import annotations

import signal
import threading
import time
from collections import Counter

import can
import numpy as np

from rtctl.drivers.can.bus import open_bus
from rtctl.drivers.sim.driver import initial_vector
from rtctl.drivers.sim.pymunk_arm import PymunkArm, PymunkPlantOptions
from rtctl.model.errors import ConfigError
from rtctl.model.robot import Robot


def check_fault_joints(faults, n_joints: int) -> None:
    """ConfigError naming the entry if a scheduled fault names a joint the robot does not have."""
    for k, fault in enumerate(faults):
        if fault.joint > n_joints:
            raise ConfigError(f"emulator.faults[{k}].joint: {fault.joint}, the robot has {n_joints} joints")


class BusEmulator:
    thread_name = "bus-emulator"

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
        self.steps = 0                                # plant periods simulated
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    def restart_arm(self) -> None:
        """The arm at its initial angles, at rest."""
        self.arm.reset(self.q0.copy(), np.zeros_like(self.q0))

    def handle(self, msg: can.Message, now: float) -> None:
        """One received frame.  Error, remote and extended frames are no protocol's here:
        counted, not handled; the rest go to :meth:`on_frame`."""
        if msg.is_error_frame or msg.is_remote_frame or msg.is_extended_id:
            self.counters["ignored"] += 1
        else:
            self.on_frame(msg, now)

    def on_frame(self, msg: can.Message, now: float) -> None:
        raise NotImplementedError

    def periodic(self, now: float) -> None:
        raise NotImplementedError

    def describe(self) -> str:
        """One line for the log: what is emulated."""
        return type(self).__name__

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


def serve_until_signalled(emulator: BusEmulator, log) -> int:
    """``rtctl emulate``: serve ``emulator`` in this process until SIGTERM or SIGINT."""
    stop = threading.Event()
    previous = {s: signal.signal(s, lambda *_: stop.set()) for s in (signal.SIGTERM, signal.SIGINT)}
    try:
        log(f"emulating {emulator.describe()}; stop with SIGTERM or SIGINT")
        emulator.serve(stop)
    finally:
        emulator.stop()
        for s, handler in previous.items():
            signal.signal(s, handler)
    log(f"emulator stopped after {emulator.steps} steps; frames: {dict(emulator.counters)}")
    return 0
