"""``rtctl soak CAMPAIGN``: the daemon as a real process against its drives for the campaign's duration, events
played on schedule, every reaction checked, invariants over the whole soak, a report.

The daemon runs as the systemd unit runs it (``rtctl run RUN --realtime``,
``$STATE_DIRECTORY`` and ``$RUNTIME_DIRECTORY`` set, here to the soak's own
folders), and is restarted the way systemd would, ``restart_sec`` after it
exits.  Its drives are ``rtctl emulate RUN`` in a process of their own with a
control socket (fault injection, and their record of what they received), or
the real drives on the run file's bus.  Both get the campaign's overrides,
and on udp_multicast a port of the soak's own, so that two soaks on one
machine do not hear each other.

Each event: the daemon's tick count is read, the event is done, and its
expectation is polled on the status socket until it holds or ``within``
ticks have passed (an exit: that long in time; a restart: after the new
process is ready).  Then the analysis (rtctl.tools.soak.invariants) and the
report (rtctl.tools.soak.report).

Between two daemon processes (before the first, after the last) the emulated
drives' counts of the master's frames (``received_*``) are read, once they
have stopped changing (the last frames of a safe stop may be on their way):
the end of one segment and the start of the next, so that the invariant
``frames`` compares each segment's ``sent_*`` (its summary) with what the
drives received in it.  ``kill_drives`` marks its segment as one two
emulators served (not comparable), its drives' record read before the kill.

SIGINT ends the soak early: what ran is analysed and reported.
"""
from __future__ import annotations

import os
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

from rtctl.model.errors import ConfigError, RtctlError
from rtctl.runtime.commands import build_request, send_command
from rtctl.runtime.config import load_run
from rtctl.runtime.status import query
from rtctl.tools.emulator_control import ask
from rtctl.tools.soak import analysis
from rtctl.tools.soak.analysis import ENABLED_STATES
from rtctl.tools.soak.busguard import check_bus_for_emulation
from rtctl.tools.soak.campaign import OPERATOR, STALL, Campaign, Planned, describe, expected, load_campaign, schedule

# run in the soak's own folder, as systemd runs the unit outside any checkout: `python -m` puts the working
# directory first on sys.path, and a checkout's rtctl/ is not the installed package (its drivers/ beside it)
RTCTL = [sys.executable, "-m", "rtctl"]
POLL = 0.02                 # s between status queries while an expectation is awaited
EXIT_HARDWARE = 3           # rtctl's exit code for hardware unavailable at set-up
DRIVES_PRIORITY = 70        # SCHED_FIFO of the emulated drives: below the daemon's loop (80) and its helpers (79)
START_RETRIES = 5           # the unit's StartLimitBurst=6 starts in its interval: the first and 5 more
SETTLE = 1.0                # s at most for the drives' counts of the master's frames to stop changing
SETTLE_POLL = 0.05          # s between two looks at them
RECEIVED = "received_"      # the drives' counters of the master's frames, per kind (rtctl.emulators.bus)


@dataclass
class Segment:
    """One daemon process: from its start to its exit."""

    index: int
    pid: int
    started_s: float
    ready_s: float | None = None
    ended_s: float | None = None
    exit_code: int | None = None
    last_ticks: int = 0             # the tick count last seen on the status socket
    killed: bool = False
    setup_failed: bool = False      # exit 3 before its first tick: the unit's retry, not a run
    files: list[str] = field(default_factory=list)
    # the emulated drives' counts of the master's frames (RECEIVED...) before it started and after it ended
    received_before: dict | None = None
    received_after: dict | None = None
    received_unread: str = ""       # why one of them could not be read
    received_settled: bool = True   # both read once the counts had stopped changing (else after SETTLE s)
    drives_replaced: bool = False   # kill_drives during it: two emulators counted its frames
    received_at_kill: dict | None = None   # the killed drives' counts, read just before


class Soak:
    """The processes of one soak and what was seen of them."""

    def __init__(self, campaign: Campaign, base: Path, work: Path, log):
        self.c, self.base, self.work, self.log = campaign, base.resolve(), work.resolve(), log
        self.state_dir, self.runtime_dir = work / "state", work / "runtime"
        for d in (self.state_dir, self.runtime_dir):
            d.mkdir(mode=0o750, parents=True, exist_ok=True)
        self.run_file = str((base / campaign.run).resolve())
        # the run as the campaign has it; what the soak adds below (a port, the retention) changes none of
        # what is read from it here
        cfg = load_run(self.run_file, list(campaign.overrides))
        self.bus = dict(getattr(cfg.driver.params, "bus", {}))
        port = _private_port(self.run_file, self.bus, list(campaign.overrides))
        self.own_port = bool(port)          # a free port picked here: nobody else is on that bus
        # every segment's recording is read at the end: the run file's retention (keep: 40 in the soak's files,
        # for a robot PC) would delete the first ones of a long soak before then
        keep = [] if any(o.startswith("telemetry.keep=") for o in campaign.overrides) else ["telemetry.keep=0"]
        self.overrides = list(campaign.overrides) + port + keep
        self.period = cfg.loop.period
        self.chunk_rows = cfg.telemetry.chunk_rows
        self.status_path = os.path.expandvars(cfg.status.socket.replace("$RUNTIME_DIRECTORY", str(self.runtime_dir)))
        self.command_path = cfg.commands.socket.replace("$RUNTIME_DIRECTORY", str(self.runtime_dir))
        if not cfg.status.socket or not cfg.commands.socket or not cfg.telemetry.path:
            raise ConfigError(f"{self.run_file}: a soak needs the run file's status.socket, commands.socket and "
                              f"telemetry.path (as config/daemon.yaml has them)")
        self.emulator_path = str(self.runtime_dir / "emulator.sock")
        self.emulator_kind = ""         # the emulated drives' protocol, as they identify
        self.t0 = time.monotonic()
        self.daemon: subprocess.Popen | None = None
        self.drives: subprocess.Popen | None = None
        self.segments: list[Segment] = []
        self.hogs: list[tuple[subprocess.Popen, float]] = []
        self.events: list[dict] = []
        self.unexpected: list[dict] = []      # exits no event made
        self.start_retries: list[dict] = []   # starts that ended in exit 3 (set-up failed) and were retried
        self.final_record: dict | None = None  # the emulated drives' record once the daemon has stopped

    def now(self) -> float:
        return time.monotonic() - self.t0

    def rebase(self) -> None:
        """Time 0 of the schedule is when the first daemon is ready (its warm-up is not the campaign's)."""
        shift = self.now()
        self.t0 += shift
        for seg in self.segments:
            seg.started_s -= shift
            seg.ready_s = None if seg.ready_s is None else seg.ready_s - shift

    # --- processes ------------------------------------------------------------------------------------------

    def _env(self) -> dict:
        env = dict(os.environ, STATE_DIRECTORY=str(self.state_dir), RUNTIME_DIRECTORY=str(self.runtime_dir),
                   PYTHONUNBUFFERED="1")
        return env

    def start_drives(self) -> None:
        if self.c.drives != "emulate":
            return
        if self.drives is None:             # the first drives: the bus must be one no real drive is on
            check_bus_for_emulation(self.bus, "driver.bus", listen=not self.own_port)
        cmd = [*RTCTL, "emulate", self.run_file, *_sets(self.overrides), "--control", self.emulator_path]
        err = open(self.work / "emulator.log", "ab")
        self.drives = subprocess.Popen(cmd, stdout=err, stderr=err, env=self._env(), cwd=self.work)
        self._drives_realtime()
        deadline = time.monotonic() + self.c.ready_timeout
        while time.monotonic() < deadline:
            if self.drives.poll() is not None:
                raise RtctlError(f"rtctl emulate exited ({self.drives.returncode}); see {self.work / 'emulator.log'}")
            try:
                self.emulator_kind = self.emulator({"command": "identify"})["emulator"]
                return
            except RtctlError:
                time.sleep(0.05)
        raise RtctlError(f"rtctl emulate did not answer on {self.emulator_path} within {self.c.ready_timeout:g} s")

    def _drives_realtime(self) -> None:
        """The emulated drives answer each SYNC as real drives do, within the cycle: their process gets
        SCHED_FIFO just below the daemon's loop, where the machine allows it (else they run as they are,
        and a tight tpdo_deadline will see late TPDOs: noted in the log)."""
        try:
            os.sched_setscheduler(self.drives.pid, os.SCHED_FIFO, os.sched_param(DRIVES_PRIORITY))
        except (OSError, AttributeError) as exc:
            self.log(f"the emulated drives run without SCHED_FIFO: {exc}")

    def emulator(self, request: dict) -> dict:
        """One request to the emulated drives' control socket; RtctlError when it cannot be made or is refused."""
        reply = ask(self.emulator_path, request)
        if not reply.get("ok"):
            raise RtctlError(f"the emulated drives refused {request.get('command')}: {reply.get('error')}")
        return reply

    def received(self, record: dict | None = None) -> dict:
        """The drives' counts of the master's frames per kind (``received_*``), of ``record`` or read now
        (RtctlError when the drives cannot be asked)."""
        counters = (record if record is not None else self.emulator({"command": "record"}))["counters"]
        return {k: v for k, v in counters.items() if k.startswith(RECEIVED)}

    def settled_record(self) -> tuple[dict, bool]:
        """The drives' record once their counts of the master's frames are the same at two looks
        :data:`SETTLE_POLL` apart (a daemon's last frames may still be on their way), or after
        :data:`SETTLE` s; and whether they had settled.  RtctlError when the drives cannot be asked."""
        deadline = time.monotonic() + SETTLE
        record = self.emulator({"command": "record"})
        while time.monotonic() < deadline:
            time.sleep(SETTLE_POLL)
            again = self.emulator({"command": "record"})
            if self.received(again) == self.received(record):
                return again, True
            record = again
        return record, False

    def _drives_between(self, record: dict | None = None, why: str = "",
                        settled: bool = True) -> tuple[dict | None, str, bool]:
        """The drives' counts of the master's frames between two daemon processes, ``record``'s or read once
        settled: noted as the last segment's end, returned for the next one's start, with why they could
        not be read ("": they were, or there are no emulated drives) and whether they had settled."""
        if self.c.drives != "emulate":
            return None, "", True
        if record is None and not why:
            try:
                record, settled = self.settled_record()
            except RtctlError as exc:
                why = str(exc)
        counts = None if record is None else self.received(record)
        if self.segments:
            last = self.segments[-1]
            last.received_after = counts
            last.received_settled = last.received_settled and settled
            if counts is None and not last.received_unread:
                last.received_unread = f"the drives' record after it ended: {why}"
        return counts, why, settled

    def start_daemon(self, retries: int = START_RETRIES) -> Segment:
        k = len(self.segments)
        received_before, why, settled = self._drives_between()
        out = open(self.work / f"daemon-{k}.log", "ab")
        before = set(os.listdir(self.state_dir))
        self.daemon = subprocess.Popen([*RTCTL, "run", self.run_file, "--realtime", *_sets(self.overrides)],
                                       stdout=out, stderr=out, env=self._env(), cwd=self.work)
        seg = Segment(k, self.daemon.pid, self.now(), received_before=received_before, received_settled=settled,
                      received_unread=f"the drives' record before it started: {why}" if why else "")
        seg.files = sorted(before)          # replaced by the new files at its end
        self.segments.append(seg)
        deadline = time.monotonic() + self.c.ready_timeout
        while time.monotonic() < deadline:
            if self.daemon.poll() is not None:
                self._ended(seg)
                seg.setup_failed = self.daemon.returncode == EXIT_HARDWARE and seg.last_ticks == 0
                if seg.setup_failed and retries:
                    # the unit restarts on exit 3 (hardware unavailable at set-up), as here; noted all the same
                    self.start_retries.append({"segment": k, "at_s": round(self.now(), 3),
                                               "detail": _last_error(self.work / f"daemon-{k}.log")})
                    time.sleep(self.c.restart_sec)
                    return self.start_daemon(retries - 1)
                raise RtctlError(f"the daemon exited ({self.daemon.returncode}) while starting; see "
                                 f"{self.work / f'daemon-{k}.log'}")
            status = self.status()
            if status is not None and status["ticks"] > 0:     # the drives enabled and the loop ticking
                seg.ready_s = self.now()
                return seg
            time.sleep(0.05)
        raise RtctlError(f"the daemon was not ready within {self.c.ready_timeout:g} s")

    def status(self) -> dict | None:
        try:
            snap = query(self.status_path, timeout=1.0)
        except RtctlError:
            return None
        if self.segments:
            self.segments[-1].last_ticks = snap["ticks"]
        return snap

    def wait_exit(self, timeout: float) -> int | None:
        try:
            code = self.daemon.wait(timeout)
        except subprocess.TimeoutExpired:
            return None
        self._ended(self.segments[-1])
        return code

    def _ended(self, seg: Segment) -> None:
        if seg.ended_s is None:
            seg.ended_s, seg.exit_code = self.now(), self.daemon.returncode
            before = set(seg.files)
            seg.files = sorted(str(self.state_dir / n) for n in os.listdir(self.state_dir) if n not in before)

    def stop_all(self) -> None:
        for hog, _ in self.hogs:
            hog.kill()
            hog.wait()
        self.hogs.clear()
        if self.daemon is not None and self.daemon.poll() is None:
            self.daemon.send_signal(signal.SIGTERM)
            if self.wait_exit(30.0) is None:
                self.daemon.kill()
                self.wait_exit(30.0)
        elif self.daemon is not None:
            self._ended(self.segments[-1])  # it had exited unseen (an interrupted soak)
        why, settled = "the drives' process had exited", True
        if self.drives is not None and self.drives.poll() is None:
            try:                            # once the last frames of the daemon's safe stop reached the drives
                self.final_record, settled = self.settled_record()
            except RtctlError as exc:
                why = str(exc)
                self.log(f"the drives' record at the end: {exc}")
        self._drives_between(self.final_record, "" if self.final_record else why, settled)
        if self.drives is not None and self.drives.poll() is None:
            self.drives.send_signal(signal.SIGTERM)
            try:
                self.drives.wait(10.0)
            except subprocess.TimeoutExpired:
                self.drives.kill()
                self.drives.wait()

    def restart_unexpected(self) -> None:
        """The daemon exited when no event made it: noted (an invariant fails on it), and restarted as systemd
        would after a failure."""
        seg = self.segments[-1]
        self._ended(seg)
        self.unexpected.append({"segment": seg.index, "at_s": round(seg.ended_s, 3), "exit": seg.exit_code})
        self.log(f"t={self.now():7.1f} s  the daemon exited on its own ({seg.exit_code}): restarted")
        time.sleep(self.c.restart_sec)
        self.start_daemon()

    def reap_hogs(self) -> None:
        for hog, until in list(self.hogs):
            if self.now() >= until:
                hog.kill()
                hog.wait()
                self.hogs.remove((hog, until))

    # --- events ----------------------------------------------------------------------------------------------

    def play(self, planned: Planned) -> dict:
        e = planned.event
        before = self.status()
        ticks0 = before["ticks"] if before else 0
        injected_wall = time.time()
        record = {"index": planned.index, "source": planned.source, "at_s": round(self.now(), 3),
                  "planned_s": planned.at, "kind": e.do, "what": describe(e), "expect": expected(e.expect),
                  "within_ticks": e.expect.within, "observed": {}, "reaction_s": None, "ok": False, "detail": ""}
        try:
            refused = self._do(planned, record)
            self._await(planned, record, ticks0, refused, injected_wall)
        except RtctlError as exc:
            record["detail"] = f"could not be done: {exc}"
        return record

    def _do(self, planned: Planned, record: dict) -> bool | None:
        """Do the event; for an operator command, whether the daemon refused it."""
        e = planned.event
        if e.do in OPERATOR:
            args = {"move": [f"{q:g}" for q in e.pose], "play": [str(self.base / e.trajectory)]}.get(e.do, [])
            reply = send_command(self.command_path, build_request(e.do, args), timeout=5.0)
            record["observed"]["reply"] = reply.get("message", "")
            return not reply.get("ok")
        if e.do == "cpu_hog":
            hog = subprocess.Popen([sys.executable, "-c", "while True: pass"], cwd=self.work)
            self.hogs.append((hog, self.now() + (e.duration or 10.0)))
        elif e.do == "stall":                   # the machine stops the daemon a while, as a VM stall does
            self.daemon.send_signal(signal.SIGSTOP)
            time.sleep(e.duration or STALL)
            self.daemon.send_signal(signal.SIGCONT)
        elif e.do == "sigterm":
            self.daemon.send_signal(signal.SIGTERM)
        elif e.do in ("sigkill", "restart"):
            self.segments[-1].killed = e.do == "sigkill"
            self.daemon.send_signal(signal.SIGKILL if e.do == "sigkill" else signal.SIGTERM)
        elif e.do == "kill_drives":             # a drive that dies; new ones are on the bus a moment later
            seg = self.segments[-1]
            try:
                if not seg.drives_replaced:     # the drives it started with: what they received of it
                    seg.received_at_kill = self.received()
            except RtctlError as exc:
                self.log(f"the drives' record before kill_drives: {exc}")
            seg.drives_replaced = True
            self.drives.send_signal(signal.SIGKILL)
            self.drives.wait()
            self.start_drives()
        else:
            self.emulator(self._injection(e))
        return None

    def _injection(self, e) -> dict:
        """The emulator's inject request for drive event ``e`` (each protocol takes its own fields)."""
        request = {"command": "inject", "kind": e.do, "joint": e.joint, "duration": e.duration}
        if self.emulator_kind == "cia402":
            request["code"] = e.code
            if e.do == "delay_tpdo":
                request["delay"] = e.parameter
            elif e.do == "jump" and e.parameter:
                request["offset"] = e.parameter
        return request

    def _await(self, planned: Planned, record: dict, ticks0: int, refused: bool | None, injected_wall: float) -> None:
        e, want = planned.event, planned.event.expect
        t_start = time.monotonic()
        if "exit" in record["expect"] or e.do in ("sigterm", "sigkill", "restart"):
            self._await_exit(planned, record, t_start)
            return
        if want.refused and not refused:
            record["detail"] = "the daemon accepted a command it had to refuse"
            return
        if refused and not want.refused:
            record["detail"] = f"the daemon refused it: {record['observed'].get('reply')}"
            return
        checks = {k: v for k, v in record["expect"].items() if k in ("state", "fault", "stop")}
        while True:
            snap = self.status()
            if snap is not None:
                seen = _seen(snap)
                record["observed"].update(seen)
                ticks = snap["ticks"] - ticks0
                holds = all(seen.get(k) == v for k, v in checks.items())
                if want.throughout and not holds:
                    record["detail"] = f"after {ticks} ticks of {want.within} that it had to hold: " + \
                        _mismatch(checks, seen)
                    return
                if holds and (not want.throughout or ticks > want.within):
                    record["reaction_s"] = round(time.monotonic() - t_start, 4)
                    record["reaction_ticks"] = ticks        # at the first look that showed it
                    record["ok"] = True
                    break
                if ticks > want.within:
                    record["detail"] = f"after {want.within} ticks: " + _mismatch(checks, seen)
                    return
            elif self.daemon.poll() is not None:
                self._ended(self.segments[-1])
                record["detail"] = f"the daemon exited ({self.daemon.returncode}) instead"
                return
            time.sleep(POLL)
        if self.c.drives == "emulate" and checks.get("state") in ("fault", "stopped"):
            self._check_drives_off(record)

    def _check_drives_off(self, record: dict) -> None:
        """The drives saw the stop: none still in Operation Enabled (after the master's disable timeout)."""
        deadline = time.monotonic() + 2.0
        while True:
            try:
                drives = self.emulator({"command": "record"})["drives"]
            except RtctlError as exc:
                record["ok"], record["detail"] = False, f"the drives' record: {exc}"
                return
            on = [d["joint"] for d in drives if d.get("state") in ENABLED_STATES]
            if not on or time.monotonic() > deadline:
                break
            time.sleep(0.05)
        record["observed"]["drives_enabled"] = on
        if on:
            record["ok"], record["detail"] = False, f"the daemon stopped but drive(s) of joint(s) {on} stayed enabled"

    def _await_exit(self, planned: Planned, record: dict, t_start: float) -> None:
        want = planned.event.expect
        code = self.wait_exit(max(want.within * self.period, 1.0) + 5.0)   # + a margin for the process's exit
        if code is None:
            record["detail"] = f"the daemon did not exit within {want.within} ticks (+5 s)"
            self.daemon.kill()
            code = self.wait_exit(30.0)
        record["observed"]["exit"] = code
        record["reaction_s"] = round(time.monotonic() - t_start, 4)
        problems = []
        if "exit" in record["expect"] and code != want.exit:
            problems.append(f"exit {code}, expected {want.exit}")
        time.sleep(self.c.restart_sec)                  # then the daemon comes back, as systemd brings it back
        self.start_daemon()
        snap = self.status()
        state = snap["state"] if snap else None
        record["observed"]["restart_state"] = state
        if want.restart_state and state != want.restart_state:
            problems.append(f"restarted in {state}, expected {want.restart_state}")
        record["ok"] = not problems and not record["detail"]
        record["detail"] = record["detail"] or "; ".join(problems)


def _seen(snap: dict) -> dict:
    return {"state": snap["state"], "fault": (snap.get("fault") or {}).get("reason"), "stop": snap.get("last_stop")}


def _mismatch(checks: dict, seen: dict) -> str:
    return ", ".join(f"{k} {seen.get(k)} (expected {v})" for k, v in checks.items() if seen.get(k) != v)


def _last_error(log: Path) -> str:
    """The daemon's one-line error at the end of its log (what a failed start said)."""
    try:
        lines = [ln for ln in log.read_text(errors="replace").splitlines() if ln.startswith("rtctl: error:")]
    except OSError:
        return ""
    return lines[-1] if lines else ""


def _sets(overrides: list[str]) -> list[str]:
    return [a for o in overrides for a in ("--set", o)]


def _private_port(run_file: str, bus: dict, overrides: list[str]) -> list[str]:
    """On udp_multicast, a free port of this soak's own for ``bus`` (unless the campaign sets one)."""
    if bus.get("interface") != "udp_multicast" or any(o.startswith("driver.bus.port=") for o in overrides):
        return []
    channel = str(bus.get("channel", ""))
    if not channel.lower().startswith("ff01:"):
        raise ConfigError(f"{run_file}: driver.bus.channel {channel}: a soak on udp_multicast uses an "
                          f"interface-local IPv6 group (ff01::/16), so that no test traffic leaves the machine")
    with socket.socket(socket.AF_INET6, socket.SOCK_DGRAM) as s:
        s.bind(("::1", 0))
        return [f"driver.bus.port={s.getsockname()[1]}"]


# --- the whole soak ---------------------------------------------------------------------------------------------

def soak(path, out: Path, log=print, work: Path | None = None) -> dict:
    """Run the campaign at ``path``, write its report into ``out``; the result (rtctl.tools.soak.report)."""
    campaign, base = load_campaign(path)
    plan = schedule(campaign)
    own_work = work is None
    work = Path(tempfile.mkdtemp(prefix="rtctl-soak-")) if own_work else work
    s = Soak(campaign, base, work, log)
    interrupted, setup_error = False, None
    started_utc = time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())
    sampler = None
    restore = _interrupt_on_signals()
    try:
        s.start_drives()
        s.start_daemon()
        s.rebase()
        sampler = analysis.start_sampler(s, campaign.sample_every)
        for planned in plan:
            _sleep_until(s, planned.at)
            log(f"t={s.now():7.1f} s  {describe(planned.event)}")
            s.events.append(s.play(planned))
            if not s.events[-1]["ok"]:
                log(f"            FAILED: {s.events[-1]['detail']}")
            if sampler is not None:
                sampler.watch(s.daemon.pid if s.daemon.poll() is None else None)
        _sleep_until(s, campaign.duration)
    except KeyboardInterrupt:
        interrupted = True
    except RtctlError as exc:           # the drives or the first daemon would not start: reported, not raised
        setup_error = str(exc)
        log(f"the soak could not go on: {exc}")
    finally:
        _ignore_signals()                # the clean-up is bounded; a second signal must not cut it short
        s.stop_all()
        if sampler is not None:
            sampler.stop()
        restore()
    result = analysis.analyse(s, plan, sampler, interrupted, started_utc, setup_error)
    analysis.report(result, out)
    if own_work and result["ok"]:
        shutil.rmtree(work, ignore_errors=True)
    else:
        result["work"] = str(work)
    return result


STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM)


def _interrupt_on_signals():
    """SIGINT and SIGTERM end the soak early, with its report (a soak started in the background has
    SIGINT ignored, and SIGTERM is what a service manager or kill sends); the function that restores the
    handlers there were.  Only the main thread can set them (elsewhere: nothing done)."""
    if threading.current_thread() is not threading.main_thread():
        return lambda: None

    def interrupt(signum, frame):
        raise KeyboardInterrupt(signal.Signals(signum).name)

    before = {sig: signal.signal(sig, interrupt) for sig in STOP_SIGNALS}
    return lambda: [signal.signal(sig, handler) for sig, handler in before.items()]


def _ignore_signals() -> None:
    if threading.current_thread() is threading.main_thread():
        for sig in STOP_SIGNALS:
            signal.signal(sig, signal.SIG_IGN)


def _sleep_until(s: Soak, at: float) -> None:
    while (left := at - s.now()) > 0:
        s.reap_hogs()
        if s.daemon is not None and s.daemon.poll() is not None:
            s.restart_unexpected()
        time.sleep(min(left, 0.2))
