"""Orchestration of one run: build every part from the config, run, summarise.

The run's life: build (validate everything, construct driver, controller,
trajectory) -> warm up (compile every kernel, so no compilation happens
inside the loop) -> open and enable the drives -> loop -> disable and close
the drives, flush the telemetry, whatever happened in between.

The signal policy of a run.  ``rtctl run`` installs it first thing and keeps
it to its exit; :func:`execute`, called in the main thread without one (rtctl
compare, tune, the tests), installs it while the drives are open:

- SIGTERM (systemd's stop, ``kill``), SIGINT (Ctrl-C) and SIGHUP are a stop
  request, exit 0.  In the loop: the controlled stop (SS1 under feedback,
  rtctl.runtime.loop: the arm comes to rest, then the drives are disabled,
  at most safe_stop.stop_timeout later); a second request during it cuts
  the torque at once (STO).  Before the loop: the set-up stops where it is (a warm-up
  compile is abandoned at once) and no drive is enabled; once the drives
  are enabled, tick 0 cuts the torque (nothing was commanded yet).
- SIGHUP stops rather than reloads: a daemon has no terminal, so a hangup
  comes from the terminal or ssh session that ran ``rtctl run`` closing,
  and then nobody is watching the arm, or from someone who sent it on
  purpose; and rtctl has nothing to reload (a new config needs the drives
  set up again: restart the unit).
- SIGUSR1, SIGUSR2: ignored (the live state is on the status socket,
  ``rtctl status``); their default would kill the process with the torque on.
- SIGTSTP (Ctrl-Z), SIGTTIN, SIGTTOU: ignored; a stopped process would leave
  the drives holding its last command with no loop behind it.
- SIGPIPE: ignored by Python; a write to a stdout or stderr nobody reads
  fails with EPIPE, and :func:`rtctl.runtime.output.emit` then drops that stream's output: the
  run goes on.  (Telemetry into a pipe whose reader left is the fault
  telemetry_failed, as a full disk is.)
- SIGQUIT (Ctrl-\\) and SIGABRT (systemd's watchdog kill): Python's default,
  a core dump, kept on purpose: they ask for the core of a process that is
  hung or being debugged (a hung loop could not run a handler anyway); the
  drives then stop as for SIGKILL.
- SIGKILL (and SIGSTOP) cannot be caught: the drives stop on their own
  command time-out (docs/can.md: a CiA 402 drive zeroes its torque without
  an RPDO for command_timeout and faults without the master's heartbeat;
  the simulated plant ends with the process), and the telemetry keeps every
  row written.
"""
from __future__ import annotations

import json
import math
import os
import signal
import sys
import threading
import time
from contextlib import contextmanager, nullcontext
from dataclasses import dataclass, replace

from rtctl.control import controller_class
from rtctl.control.base import Controller
from rtctl.drivers import driver_class
from rtctl.drivers.base import Driver
from rtctl.model.errors import ConfigError, RtctlError
from rtctl.model.trajectory import Trajectory, build_trajectory, warm_up_playable
from rtctl.runtime import recording, weights
from rtctl.runtime.clock import RealtimeClock, SimulatedClock
from rtctl.runtime.config import RunConfig
from rtctl.runtime.loop import Loop, LoopResult, StopRequests, lifecycle
from rtctl.runtime.motion import Motion, motion_limits
from rtctl.runtime.notify import Notifier
from rtctl.runtime.output import emit
from rtctl.runtime.progress import ProgressBar, wanted
from rtctl.runtime.realtime import RealtimeSetup
from rtctl.runtime.states import STATE_NAMES
from rtctl.runtime.stats import SAT, TrackingStats
from rtctl.runtime.supervisor import Supervisor
from rtctl.runtime.telemetry import TelemetryWriter
from rtctl.runtime.watchdogs import Fault, Watchdogs

STOP_SIGNALS = (signal.SIGTERM, signal.SIGINT, signal.SIGHUP)
MAX_DRIVER_EVENTS = 200      # of the driver's events in the summary: an endless run must not grow it
IGNORED_SIGNALS = (signal.SIGUSR1, signal.SIGUSR2, signal.SIGTSTP, signal.SIGTTIN, signal.SIGTTOU)


@dataclass
class Parts:
    cfg: RunConfig
    driver: Driver
    controller: Controller
    trajectory: Trajectory
    watchdogs: Watchdogs
    n_ticks: int | None          # None: run until stopped
    warnings: tuple[str, ...] = ()   # what is allowed but unwise (rtctl check prints them)


def with_overrides(cfg: RunConfig, duration: float | None = None, realtime: bool = False,
                   telemetry: str | None = None) -> RunConfig:
    """Apply the CLI's --duration, --realtime and --telemetry to a loaded config."""
    loop = cfg.loop
    if duration is not None:
        if not duration > 0:     # inf is allowed: run until stopped
            raise ConfigError(f"--duration: must be > 0 s (or inf), got {duration}")
        loop = replace(loop, duration=duration)
    if realtime:
        loop = replace(loop, clock="realtime")
    tel = replace(cfg.telemetry, path=telemetry) if telemetry is not None else cfg.telemetry
    return replace(cfg, loop=loop, telemetry=tel)


def build(cfg: RunConfig) -> Parts:
    """Construct every part (nothing is opened, nothing compiled): the deep check."""
    period = cfg.loop.period
    driver = driver_class(cfg.driver.name)(cfg.robot, period, cfg.driver.params)
    controller = controller_class(cfg.controller.name)(cfg.robot, cfg.controller.params, period)
    trajectory = build_trajectory(cfg.trajectory.params, cfg.robot.n_joints, period)
    watchdogs = Watchdogs(cfg.watchdogs, driver.torque_limit, period, cfg.robot.joint_limits(),
                          cfg.robot.encoder_counts(), cfg.plausibility.jump_margin)
    _check_motion_limits(cfg)
    if cfg.loop.duration < period:
        raise ConfigError(f"loop.duration: {cfg.loop.duration:g} s is shorter than one period ({period:g} s)")
    n_ticks = None if math.isinf(cfg.loop.duration) else int(round(cfg.loop.duration / period))
    return Parts(cfg, driver, controller, trajectory, watchdogs, n_ticks, config_warnings(cfg))


def config_warnings(cfg: RunConfig) -> tuple[str, ...]:
    """What a run file may leave out or keep, but a user should hear about."""
    found = []
    for i, link in enumerate(cfg.robot.links):
        missing = [k for k in ("q_min", "q_max", "dq_max") if getattr(link, k) is None]
        if missing:
            found.append(f"robot.links.{i}: no {', '.join(missing)}: nothing stops joint {i + 1} at an angle or "
                         "speed it must not reach, and no position step is implausible")
    if not cfg.watchdogs.max_tracking_error and cfg.loop.clock == "realtime":
        found.append("watchdogs.max_tracking_error: not set: a joint that does not follow its reference "
                     "(a frozen measurement, a collision) is not a fault")
    if cfg.safe_stop.ramp_time is not None:
        found.append("safe_stop.ramp_time: deprecated and ignored: the controlled stop runs under feedback "
                     "(safe_stop.rest_speed, rest_time, stop_timeout; motion.max_deceleration)")
    return tuple(found)


def make_loop(parts: Parts, clock, telemetry: TelemetryWriter | None = None, requests: StopRequests | None = None,
              wait: bool = False) -> Loop:
    """The Loop of the built parts on ``clock``, with its Motion, statistics and lifecycle (``wait``:
    a command socket, so STOPPED and FAULT wait for a command)."""
    cfg, driver, period = parts.cfg, parts.driver, parts.cfg.loop.period
    motion = Motion(parts.trajectory, period, *motion_limits(cfg.motion, cfg.robot))
    return Loop(driver, parts.controller, motion, parts.watchdogs, clock,
                TrackingStats(driver.torque_limit, period, parts.n_ticks), telemetry,
                life=lifecycle(cfg, period, wait=wait), requests=requests)


def _check_motion_limits(cfg: RunConfig) -> None:
    """motion.max_* lists give one value per joint."""
    n = cfg.robot.n_joints
    for key in ("max_speed", "max_acceleration", "max_deceleration"):
        got = len(getattr(cfg.motion, key))
        if got not in (0, n):
            raise ConfigError(f"motion.{key}: {got} values given, the robot has {n} joints (give {n} or none)")


def _log(message: str) -> None:
    emit(f"rtctl: {message}")


class StoppedDuringSetUp(BaseException):
    """A stop request ended the run before its first tick.  A BaseException, as KeyboardInterrupt is:
    it may be raised inside a compile, where an ``except Exception`` must not swallow it."""


class StopSignals:
    """The stop requests of one run, as the signal handler (:meth:`handle`) counts them.

    ``requests`` goes to the loop, which reads it every tick.  Before the loop,
    :meth:`checkpoint` and :meth:`abortable` end the set-up on a request by raising
    :class:`StoppedDuringSetUp`, which :func:`execute` turns into a run of no tick.
    """

    def __init__(self):
        self.requests = StopRequests()
        self._abortable = False

    def handle(self, signum, frame) -> None:
        self.requests()
        if self._abortable:         # in a warm-up compile, which may take seconds: end it now, once
            self._abortable = False
            raise StoppedDuringSetUp(signal.Signals(signum).name)

    def checkpoint(self) -> None:
        """Raises StoppedDuringSetUp if a stop was requested so far."""
        if self.requests.count:
            raise StoppedDuringSetUp("stop requested")

    @contextmanager
    def abortable(self):
        """A step that opens nothing (a compile): a request ends it at once instead of at its end."""
        self.checkpoint()
        self._abortable = True
        try:
            yield
        finally:
            self._abortable = False


def install_signals(stop: StopSignals) -> dict:
    """Install the run's signal policy (module doc); returns the handlers it replaced.  Main thread only."""
    previous = {sig: signal.signal(sig, stop.handle) for sig in STOP_SIGNALS}
    previous.update({sig: signal.signal(sig, signal.SIG_IGN) for sig in IGNORED_SIGNALS})
    return previous


@contextmanager
def signal_policy(stop: StopSignals):
    """The run's signal policy while the block runs (nothing outside the main thread, where Python
    cannot install handlers), the previous handlers afterwards."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    previous = install_signals(stop)
    try:
        yield
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)


def execute(parts: Parts, started: float | None = None, load_weights: str | None = None,
            save_weights: str | None = None, log=_log, stop: StopSignals | None = None,
            progress: bool = False) -> dict:
    """Run the built parts; return the run summary (see README, --summary-json).

    ``load_weights`` starts the controller from a saved memory (a warm start);
    ``save_weights`` stores its memory at the end of the run (checked for
    writability first: ConfigError before anything is enabled; after a fault
    a failure to save is logged as a warning and the fault stays the
    outcome).  ``stop``: the run's stop requests, whose handlers the caller
    installed first thing (:func:`install_signals`: rtctl run); without it,
    :func:`signal_policy` holds while the drives are open only, as a caller
    such as rtctl compare keeps Python's own reactions around its runs.
    Whatever happens, the drives are disabled, the threads stopped and the
    telemetry flushed; a telemetry write that failed is the fault
    ``telemetry_failed``.  ``progress``: a progress bar on stderr where
    :func:`rtctl.runtime.progress.wanted` says so (rtctl run).
    """
    own_signals = stop is None
    stop = StopSignals() if own_signals else stop
    if save_weights:
        weights.check_save_path(save_weights)
    started = time.perf_counter() if started is None else started
    cfg, driver, controller = parts.cfg, parts.driver, parts.controller
    period, realtime = cfg.loop.period, cfg.loop.clock == "realtime"
    notifier = Notifier.from_environment()
    notifier.status("warming up: compiling kernels")
    telemetry = supervisor = setup = loop = result = lost = bar = None
    grants = []
    try:
        if cfg.telemetry.path:
            telemetry = recording.writer_for(cfg.telemetry, cfg, driver, controller)
        clock = RealtimeClock(period, cfg.realtime.spin_margin_us * 1e-6) if realtime else SimulatedClock(period)
        commands = os.path.expandvars(cfg.commands.socket) if realtime else ""
        loop = make_loop(parts, clock, telemetry, stop.requests, wait=bool(commands))
        with stop.abortable():
            controller.warmup()
            if load_weights:
                weights.load_weights(load_weights, controller)
            loop.warmup()
            if commands:
                warm_up_playable(driver.n_joints, period)    # `play` must compile nothing
        if realtime:
            supervisor = Supervisor(loop, notifier, log, os.path.expandvars(cfg.status.socket),
                                    command_path=commands, robot=cfg.robot, period=period)
            supervisor.start()
            setup = RealtimeSetup(cfg.realtime)
        with driver, signal_policy(stop) if own_signals else nullcontext():
            stop.checkpoint()           # the last moment a request leaves every drive as it was
            driver.enable()
            if setup is not None:
                # the loop thread takes SCHED_FIFO; the helpers that share its GIL run just below it
                grants = setup.enter([t.thread for t in (supervisor, telemetry) if t is not None])
                for grant in grants:
                    log(str(grant))
            notifier.ready(f"running {cfg.name or cfg.controller.name} on {cfg.robot.name}")
            if progress and wanted(sys.stderr, parts.n_ticks, realtime):
                bar = ProgressBar(loop, parts.n_ticks, period)
                bar.start()
            result = loop.run(parts.n_ticks)
    except StoppedDuringSetUp:
        result = LoopResult(ticks=0, fault=None, first_tick_at=time.perf_counter(),
                            stop=Fault("stop_requested", 0, 0.0, "stop requested during set-up: no drive "
                                                                 "was enabled"))
        loop.stop = result.stop
    finally:
        if bar is not None:
            bar.stop()
        driver.close()
        if setup is not None:
            setup.exit()
        if supervisor is not None:
            supervisor.stop()
        why = loop.stop.reason if loop is not None and loop.stop else "run complete"
        notifier.stopping(f"stopped: {why}")
        notifier.close()
        if result is None:              # an error is on its way out: it is what the run ends with
            if (lost := _close_telemetry(telemetry)) is not None:
                log(f"warning: {lost}")
        elif telemetry is not None:
            lost = telemetry.flush()    # every row written; the file stays open for the summary
    summary = None
    try:
        if lost is not None:
            result = _telemetry_lost_at_close(result, lost, period, log)
        if save_weights:
            _save_weights(save_weights, controller, result, log)
        summary = _summary(parts, result, loop, started, load_weights, grants)
    finally:
        if (late := _close_telemetry(telemetry, summary)) is not None:
            log(f"warning: {late}")     # the rows are written; the file's end (its index) is not
    return summary


def _close_telemetry(telemetry: TelemetryWriter | None, summary: dict | None = None) -> RtctlError | None:
    """Flush and close, the summary kept in the file where its format can; the write error nobody
    took yet, or None."""
    if telemetry is None:
        return None
    try:
        telemetry.close({recording.SUMMARY_METADATA: {"json": json.dumps(summary, default=str)}} if summary
                        else None)
    except RtctlError as exc:
        return exc
    return None


def _telemetry_lost_at_close(result: LoopResult, lost: RtctlError, period: float, log) -> LoopResult:
    """The last rows could not be written: the fault telemetry_failed, latched after the arm stopped."""
    if result.fault is not None:
        log(f"warning: {lost}")
        return result
    k = max(result.ticks - 1, 0)
    return replace(result, fault=Fault("telemetry_failed", k, k * period, str(lost)))


def _save_weights(path: str, controller: Controller, result: LoopResult, log) -> None:
    """Save the weights learned; after a fault a failure is a warning, so that the fault stays the
    run's outcome (exit 1, its line last); with no tick run there is nothing learned to save."""
    if result.ticks == 0:
        log(f"warning: {path}: weights not saved: no tick ran")
        return
    try:
        weights.save_weights(path, controller)
    except (RtctlError, OSError) as exc:
        if result.fault is None:
            raise
        why = exc if isinstance(exc, RtctlError) else f"{path}: weights not saved: {exc.strerror or exc}"
        log(f"warning: {why}")


def _summary(parts: Parts, result, loop: Loop, started: float, load_weights, grants) -> dict:
    cfg, period = parts.cfg, parts.cfg.loop.period
    wall = time.perf_counter() - result.first_tick_at
    return {
        "ticks": result.ticks,
        "period_s": period,
        "faults": [f.as_dict() for f in result.faults] if result.faults else
                  ([result.fault.as_dict()] if result.fault else []),
        "fault": result.fault.as_dict() if result.fault else None,
        "stop": result.stop.as_dict() if result.stop else None,
        "safe_stop": {"action": result.action, "stop_ticks": result.stop_ticks},
        "state": STATE_NAMES[loop.state] if loop is not None else "stopped",
        "warnings": [w.as_dict() for w in parts.watchdogs.warnings],
        # the driver's own record: set-up notes (a drive without 0x1006), warnings (an EMCY of class warn)
        "driver_events": parts.driver.events[:MAX_DRIVER_EVENTS],
        "driver_counters": dict(parts.driver.counters),
        "warning_count": parts.watchdogs.warning_count,
        "overruns": parts.watchdogs.overruns,
        # the periods the loop skipped (stalls), by which the reference waited for the arm (rtctl.runtime.loop)
        "reference_lag_s": loop.lag * period if loop is not None else 0.0,
        "joints": _joints(loop, parts.controller),
        "timing": loop.timing.summary(),
        "realtime": [{"item": g.item, "granted": g.granted, "detail": g.detail} for g in grants],
        "startup_s": result.first_tick_at - started,
        "wall_s": wall,
        "sim_speed_x": result.ticks * period / wall if wall > 0 else math.inf,
        "robot": cfg.robot.name,
        "driver": cfg.driver.name,
        "controller": cfg.controller.name,
        "trajectory": cfg.trajectory.name,
        "clock": cfg.loop.clock,
        "warm_start": bool(load_weights),
    }


def _joints(loop: Loop, controller: Controller) -> list[dict]:
    """The statistics' figures per joint, and ``ticks_at_limit``: the ticks it spent at each limit that
    can bind, ``torque_limit`` (commands at or beyond what the driver clamps them to, over the ticks the
    statistics count) and the controller's own (:meth:`Controller.limit_counts`, by their keys: DNBS's
    ``alpha.output_limit``, the velocity command, and ``u.output_limit``).  A clip that decides the
    result shows here even where the torque never saturates."""
    joints = loop.stats.joints()
    own = controller.limit_counts()
    for i, joint in enumerate(joints):
        joint["ticks_at_limit"] = {"torque_limit": int(loop.stats.acc[i, SAT]),
                                   **{key: counts[i] for key, counts in own.items()}}
    return joints
