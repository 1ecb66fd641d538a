"""A soak campaign: the daemon's run file, the drives, how long, and a schedule of events with their expected outcomes.

A campaign file (config/soak/*.yaml, ``rtctl keys`` does not list it: it is
not a run file) names the daemon's run file, which the soak starts the way
the systemd unit does (``rtctl run RUN --realtime``), and the drives:
``emulate`` starts ``rtctl emulate RUN`` in a process of its own (the arm's
physics runs there, as on a rig); ``bus`` uses the real drives on the run
file's bus, where only operator commands and stops may be scheduled.

Every event happens ``at`` seconds after the soak starts, plus a seeded
random ``jitter``; ``repeat_every`` plays the whole schedule again and again
until ``duration`` (a rig's hour made of a few minutes' cycle).  Its
``expect`` says what must follow within ``within`` ticks of the daemon: the
state it is in, the fault latched, how the torque came off, the exit code
of a process that was made to exit, the state a restarted daemon comes up in.
"""
from __future__ import annotations

import random
from dataclasses import dataclass
from pathlib import Path

from rtctl.model.errors import ConfigError
from rtctl.model.schema import build, param
from rtctl.runtime.config import Source, read_yaml
from rtctl.runtime.loop import ACTIONS
from rtctl.runtime.states import STATE_NAMES
from rtctl.runtime.watchdogs import REASONS

OPERATOR = ("hold", "start", "stop", "move", "reset", "play")       # rtctl ctl's commands
PROCESS = ("sigterm", "sigkill", "restart", "cpu_hog", "stall")       # what happens to the processes
DRIVE = ("drop_tpdo", "delay_tpdo", "stop_heartbeat", "emcy", "fault", "bus_off", "leave_operational",
         "short_tpdo", "refuse_enable", "jump", "stop_replying", "garbage_reply", "kill_drives")
KINDS = OPERATOR + PROCESS + DRIVE
STALL = 0.1                 # s: a stall's default, the VM stalls the soak has met (60-150 ms)


@dataclass(frozen=True)
class Expect:
    """What an event must be followed by; a key left out is not checked."""

    state: str | None = param(None, doc="the daemon's lifecycle state once it has reacted", choices=STATE_NAMES)
    fault: str | None = param(None, doc="the fault latched (the status socket's fault reason)", choices=REASONS)
    stop: str | None = param(None, doc="how the torque came off (last_stop)", choices=ACTIONS)
    exit: int | None = param(None, doc="the daemon's exit code; a signal's kill is minus its number (-9)",
                             ge=-64, le=255)
    restart_state: str | None = param(None, doc="the state the restarted daemon is in once it is ready",
                                      choices=STATE_NAMES)
    refused: bool = param(False, doc="an operator command the daemon must refuse (rtctl ctl's exit 4)")
    within: int = param(400, doc="ticks of the daemon the reaction may take (a restart: after it is ready)",
                        ge=1, le=10_000_000)
    throughout: bool = param(False, doc="the state, fault and stop must hold at every look for all of `within` "
                                        "ticks (a disturbance the daemon rides through), not just be reached")


@dataclass(frozen=True)
class Event:
    do: str = param(doc="what happens", choices=KINDS)
    at: float = param(doc="seconds after the soak's start (within each repeat)", unit="s", ge=0.0, le=1e7)
    jitter: float = param(0.0, doc="a seeded random delay of up to this much is added", unit="s", ge=0.0,
                          le=1e7)
    joint: int = param(1, doc="drive events: the joint whose drive misbehaves, from 1", ge=1, le=127)
    duration: float = param(0.0, doc="drop_tpdo, short_tpdo, cpu_hog, stall: how long (0: drop for ever, hog "
                                     "10 s, stall 0.1 s)",
                            unit="s", ge=0.0, le=1e7)
    parameter: float = param(0.0, doc="delay_tpdo: the delay (s); jump: the position step (rad, 0: 0.5)",
                             ge=0.0, le=10.0)
    code: int = param(0x1000, doc="emcy, fault: the EMCY error code", ge=0, le=0xFFFF)
    pose: tuple[float, ...] = param((), doc="move: the joint angles", unit="rad")
    trajectory: str = param("", doc="play: a trajectory file, relative to the campaign")
    expect: Expect = param(default_factory=Expect, doc="the outcome required")


@dataclass(frozen=True)
class Bounds:
    """What the invariants allow over the whole soak."""

    rss_mb_per_hour: float = param(20.0, doc="resident memory growth of the daemon, fitted", ge=0.0)
    fds_per_hour: float = param(2.0, doc="open file descriptors' growth, fitted", ge=0.0)
    threads_per_hour: float = param(1.0, doc="threads' growth, fitted", ge=0.0)
    latency_ratio: float = param(3.0, doc="wake-up p99 of the last third of the windows over the first's", gt=0.0)
    rms_ratio: float = param(3.0, doc="tracking RMS of the last third of the windows over the first's", gt=0.0)
    wake_p99_us: float | None = param(None, doc="an absolute bound on every window's wake-up p99", unit="us",
                                      gt=0.0)
    start_retries: int = param(0, doc="starts that may fail at set-up (exit 3) and be retried, as the unit "
                                      "retries them", ge=0)
    warmup: float = param(10.0, doc="seconds after each start left out of the growth fits", unit="s", ge=0.0)


@dataclass(frozen=True)
class Campaign:
    name: str = param(doc="the campaign's name, in its report")
    run: str = param(doc="the daemon's run file, relative to the campaign file")
    duration: float = param(doc="how long the soak runs", unit="s", gt=0.0, le=1e7)
    drives: str = param("emulate", doc="emulate: rtctl emulate RUN in a process of its own; bus: the real drives "
                                       "on the run file's bus (operator commands and stops only)",
                        choices=("emulate", "bus"))
    seed: int = param(0, doc="the seed of the events' jitter", ge=0)
    overrides: tuple[str, ...] = param((), doc="--set key=value for the daemon and the drives' emulator both")
    window: float = param(10.0, doc="the statistics' window of run time", unit="s", gt=0.0)
    sample_every: float = param(2.0, doc="process statistics are sampled this often", unit="s", gt=0.0)
    restart_sec: float = param(2.0, doc="the pause before a restart (systemd's RestartSec)", unit="s", ge=0.0,
                               le=600.0)
    repeat_every: float = param(0.0, doc="play the schedule again every this many seconds (0: once)", unit="s",
                                ge=0.0)
    ready_timeout: float = param(120.0, doc="how long a start may take to be ready (the kernels' warm-up)",
                                 unit="s", gt=0.0)
    bounds: Bounds = param(default_factory=Bounds, doc="what the invariants allow")
    events: tuple[Event, ...] = param((), doc="the schedule")


@dataclass(frozen=True)
class Planned:
    """One event of the expanded schedule: when, relative to the soak's start, and its place in the file."""

    index: int          # in the expanded schedule, from 0
    source: int         # events[source] of the campaign file
    at: float
    event: Event


def load_campaign(path) -> tuple[Campaign, Path]:
    """The campaign at ``path`` and the folder its relative paths start from; ConfigError naming the key."""
    path = Path(path)
    src = Source()
    tree = read_yaml(path, (), src)
    campaign = build(Campaign, tree, (), src.location)
    _check(campaign, path)
    return campaign, path.parent


def _check(c: Campaign, path: Path) -> None:
    for k, e in enumerate(c.events):
        key = f"{path}: events[{k}]"
        if c.drives == "bus" and e.do in DRIVE:
            raise ConfigError(f"{key}.do: {e.do} injects a fault into a drive, which a campaign on real drives "
                              f"(drives: bus) may not: fault injection is for emulated drives")
        if e.do == "move" and not e.pose:
            raise ConfigError(f"{key}.pose: move needs the joint angles")
        if e.do == "play" and not e.trajectory:
            raise ConfigError(f"{key}.trajectory: play needs a trajectory file")
        if c.repeat_every and e.at + e.jitter >= c.repeat_every:
            raise ConfigError(f"{key}.at: {e.at:g} s (+ jitter) is not inside repeat_every ({c.repeat_every:g} s)")
        if e.at + e.jitter >= c.duration:
            raise ConfigError(f"{key}.at: {e.at:g} s (+ jitter) is past the soak's duration ({c.duration:g} s)")


def schedule(c: Campaign) -> list[Planned]:
    """Every event of the soak in time order: the file's schedule, repeated, each jittered by the seed."""
    rng = random.Random(c.seed)
    cycles = int(c.duration // c.repeat_every) + 1 if c.repeat_every else 1
    out = []
    for cycle in range(cycles):
        base = cycle * c.repeat_every
        for k, e in enumerate(c.events):
            at = base + e.at + (rng.uniform(0.0, e.jitter) if e.jitter else 0.0)
            if at < c.duration:
                out.append((at, k, e))
    out.sort(key=lambda x: (x[0], x[1]))
    return [Planned(i, k, at, e) for i, (at, k, e) in enumerate(out)]


def describe(e: Event) -> str:
    """The event in a few words, for the report and the log."""
    extra = {"move": lambda: " " + " ".join(f"{q:g}" for q in e.pose), "play": lambda: f" {e.trajectory}",
             "stall": lambda: f" {e.duration or STALL:g} s"}
    if e.do in DRIVE:
        return f"{e.do} on joint {e.joint}"
    return e.do + extra.get(e.do, lambda: "")()


def expected(e: Expect) -> dict:
    """The keys of an expectation that are checked."""
    return {k: v for k, v in vars(e).items() if v not in (None, False) and k not in ("within", "throughout")}
