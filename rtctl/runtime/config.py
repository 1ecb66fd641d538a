"""Run configuration: YAML files composed into one validated :class:`RunConfig`.

A run file composes the sections below.  A section given as a string is the
path of a YAML file holding it, relative to the file that names it
(``robot: robots/arm_a.yaml``).  Keys named ``file`` inside a section are
paths relative to the YAML file that holds them.  Overrides
(``--set dotted.key=value``, list entries by index: ``robot.links.1.mass=4``)
are applied after the files are composed and before validation, so they may
name any key the schema knows, and only those.

Every error is a :class:`rtctl.model.errors.ConfigError` whose message starts with
the file and line (or the ``--set`` that caused it) and the key path.
"""
from __future__ import annotations

import os
import stat
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Any

import yaml

from rtctl.model.errors import ConfigError
from rtctl.model.robot import Robot
from rtctl.model.schema import Choice, Selected, build, format_path, param, printable
from rtctl.runtime.realtime import RealtimeConfig
from rtctl.runtime.telemetry import TelemetryConfig


def _driver_options(name: str) -> type:
    from rtctl.drivers import driver_class
    return driver_class(name).Options


def _controller_params(name: str) -> type:
    from rtctl.control import controller_class
    return controller_class(name).Params


def _trajectory_params(name: str) -> type:
    from rtctl.model.trajectory import TRAJECTORIES
    try:
        return TRAJECTORIES[name]
    except KeyError:
        raise ConfigError(f"unknown trajectory type {name!r}; known: {', '.join(sorted(TRAJECTORIES))}") from None


@dataclass(frozen=True)
class LoopConfig:
    # 0.1 ms .. 1 s: no loop here keeps a 10 kHz deadline in Python, and a shorter period only
    # multiplies the ticks (4.9e-324 s made the tick count overflow); beyond 1 s is no control loop
    period: float = param(0.0025, doc="control period T", unit="s", ge=1e-4, le=1.0)
    # <= 1e7 s (116 days, 1e11 ticks at the shortest period: tick times stay exact in a float);
    # a longer run is a daemon's: .inf
    duration: float = param(20.0, doc="run length; the paper's criterion uses 20 s; .inf runs until stopped "
                                      "(SIGTERM, SIGINT)", unit="s", gt=0, le=1e7, finite=False)
    clock: str = param("simulated", doc="simulated: free-running simulated time; realtime: monotonic deadlines",
                       choices=("simulated", "realtime"))


@dataclass(frozen=True)
class WatchdogConfig:
    # Deadlines (realtime clock only): rtctl/runtime/watchdogs.py says what a late tick costs the arm and
    # why the gap's default is 0.05 s.
    max_command_gap: float = param(0.05, doc="no torque command for longer than this (counted in periods: "
                                             "skipped + 1) is an overrun fault: the drives' command time-out; "
                                             ".inf: no limit", unit="s", gt=0, le=60.0, finite=False)
    overrun_threshold: int = param(20, doc="leaky overrun counter that faults: +1 per tick that ended after "
                                           "its deadline or came after skipped periods, -1 per on-time tick",
                                   ge=1, le=10**9)
    max_consecutive_overruns: int = param(0, doc="deprecated, 0: off; if set, replaces max_command_gap with the "
                                                 "old rule: this many periods in a row late or skipped fault",
                                          ge=0, le=10**9)
    # <= 1e7 s, loop.duration's own bound: longer is never reached (and overflowed the tick count)
    saturation_time: float = param(0.5, doc="a joint commanded at its torque limit this long in a row raises the "
                                           "action", unit="s", gt=0, le=1e7)
    # The window rule catches what the in-a-row rule cannot: a torque chattering on and off the limit (one
    # tick of actuation delay: 46 % / 68 % of ticks at the limit, never saturation_time in a row).
    # <= 60 s: its ring is one byte per joint per tick of the window (60 s at 0.1 ms: 600 kB a joint)
    saturation_window: float = param(1.0, doc="the sliding window of the saturation fraction: the commands of "
                                              "the last this long", unit="s", gt=0, le=60.0)
    saturation_fraction: float = param(0.2, doc="a joint commanded at its torque limit in more than this share of "
                                                "the window's commands, in a row or not, raises the action; 1: off",
                                       gt=0, le=1.0)
    saturation_action: str = param("warn", doc="what long saturation does (either rule)", choices=("warn", "fault"))
    max_tracking_error: tuple[float, ...] = param((), doc="per joint bound on |q_ref - q|, watched from the first "
                                                          "tick the joint is within it; empty: no bound",
                                                  unit="rad", gt=0, le=100.0)
    stale_ticks: int = param(3, doc="a joint whose reading's timestamp has not advanced for this many ticks faults; "
                                    "until then it keeps its last command (1: fault at the first stale reading)",
                             ge=1, le=10**9)


@dataclass(frozen=True)
class SafeStopConfig:
    # The controlled stop (SS1) runs under feedback (rtctl/runtime/loop.py): the reference decelerates
    # to rest within motion.max_deceleration, the controller and the watchdogs keep running, and the
    # drives are disabled once every joint has been at rest for rest_time, or when stop_timeout ends.
    on_fault: str = param("sto", doc="sto: torque off in the faulting tick; ss1: a controlled stop under "
                                     "feedback, then torque off (faults that make control meaningless, a "
                                     "driver fault or an implausible measurement, always cut at once)",
                          choices=("sto", "ss1"))
    rest_speed: float = param(0.01, doc="every joint slower than this counts as at rest", unit="rad/s", gt=0,
                              le=10.0)
    rest_time: float = param(0.05, doc="at rest this long, the drives are disabled", unit="s", ge=0, le=10.0)
    # <= 8 s: systemd/rtctl@.service's TimeoutStopSec=10s kills the daemon after 10 s
    stop_timeout: float = param(2.0, doc="the drives are disabled this long after the stop began, at rest or "
                                         "not", unit="s", gt=0, le=8.0)
    ramp_time: float | None = param(None, doc="deprecated and ignored: the stop no longer ramps the torque "
                                              "open-loop", unit="s", ge=0, le=60.0)


@dataclass(frozen=True)
class MotionConfig:
    # What the loop moves through besides the trajectory (rtctl/runtime/motion.py): the approach from
    # the measured pose to the trajectory's start (or an operator's pose), and the stop profile.
    start: str = param("run", doc="once the drives are enabled: run: approach the trajectory's start, then "
                                  "play it; hold: hold the measured pose and wait for a command (rtctl ctl); "
                                  "step: play the trajectory from tick 0 wherever the arm is (a step-response "
                                  "experiment: no approach)", choices=("run", "hold", "step"))
    max_speed: tuple[float, ...] = param((), doc="per joint, speed limit of approaches and moves; empty: half "
                                                 "of the robot's dq_max, or 1 rad/s", unit="rad/s", gt=0,
                                         le=1e4)
    max_acceleration: tuple[float, ...] = param((), doc="per joint, acceleration limit of approaches and "
                                                        "moves; empty: 2 rad/s^2", unit="rad/s^2", gt=0,
                                                le=1e6)
    max_deceleration: tuple[float, ...] = param((), doc="per joint, deceleration limit of the controlled stop; "
                                                        "empty: 20 rad/s^2", unit="rad/s^2", gt=0, le=1e6)
    tolerance: float = param(1e-3, doc="a start this close to the trajectory's (every joint, at rest) needs "
                                       "no approach", unit="rad", ge=0, le=1.0)


@dataclass(frozen=True)
class PlausibilityConfig:
    # Checked on every joint's measurement before the controller sees it (rtctl/runtime/watchdogs.py).
    jump_margin: float = param(2.0, doc="a position step larger than this times dq_max times the time since "
                                        "the last reading is implausible (needs the robot's dq_max)",
                               ge=1.0, le=1000.0)


@dataclass(frozen=True)
class StatusConfig:
    socket: str = param("", doc="Unix socket answering `rtctl status` (mode 0660: the daemon's user and group); "
                                "a path, not an abstract name; only a stale socket there is replaced; $VARS are "
                                "expanded, e.g. $RUNTIME_DIRECTORY/status.sock under systemd; empty: none")


@dataclass(frozen=True)
class CommandsConfig:
    socket: str = param("", doc="Unix socket taking operator commands (`rtctl ctl`: hold, start, stop, move, "
                                "play, reset, status); mode 0660, peers checked by their credentials; with "
                                "it, a fault or a stop waits for a command instead of ending the run; $VARS "
                                "are expanded; empty: none")


@dataclass(frozen=True)
class RunConfig:
    robot: Robot = param(doc="the arm: links, friction, limits, encoders")
    driver: Selected = param(doc="joint hardware: backend name and its options",
                             schema=Choice("backend", _driver_options))
    controller: Selected = param(doc="control law: type and its parameters",
                                 schema=Choice("type", _controller_params))
    trajectory: Selected = param(doc="reference: type and its parameters",
                                 schema=Choice("type", _trajectory_params))
    loop: LoopConfig = param(default_factory=LoopConfig, doc="rate and length of the run")
    watchdogs: WatchdogConfig = param(default_factory=WatchdogConfig, doc="fault detection policy")
    safe_stop: SafeStopConfig = param(default_factory=SafeStopConfig, doc="how the arm is stopped")
    motion: MotionConfig = param(default_factory=MotionConfig, doc="start, approach and stop profiles")
    plausibility: PlausibilityConfig = param(default_factory=PlausibilityConfig,
                                             doc="checks of each measurement before the controller")
    realtime: RealtimeConfig = param(default_factory=RealtimeConfig, doc="scheduling, memory and GC "
                                                                         "for --realtime runs")
    telemetry: TelemetryConfig = param(default_factory=TelemetryConfig, doc="the run's recording (MCAP or CSV)")
    status: StatusConfig = param(default_factory=StatusConfig, doc="live state for `rtctl status`")
    commands: CommandsConfig = param(default_factory=CommandsConfig, doc="operator commands for `rtctl ctl`")
    name: str = param("", doc="a name for this run, shown in logs")


# Sections that a run file may give as the path of a YAML file of their own.
SECTIONS = ("robot", "driver", "controller", "trajectory", "loop", "watchdogs", "safe_stop", "motion",
            "plausibility", "realtime", "telemetry", "status", "commands", "emulator")
# Sections for programs other than the daemon, which load_run leaves out and load_section builds:
# emulator, the emulated drives of `rtctl emulate` (rtctl keys emulator).
OTHER_SECTIONS = ("emulator",)


# --------------------------------------------------------------------- YAML
class Source:
    """A composed YAML tree plus where each key path came from."""

    def __init__(self):
        self.where: dict[tuple, str] = {}

    def location(self, path: tuple) -> str:
        while path and path not in self.where:
            path = path[:-1]
        loc = self.where.get(path, "")
        return f"{loc}: " if loc else ""


# Bounds on what a YAML file can make the loader do.  A run file is a few kB, a few levels deep
# (the deepest shipped key, controller.joints[0].alpha.exponents[0][1], is 6 levels down) and
# copies a few anchored values (dnbs_paper.yaml's &paper_net: 3 aliases of 14 nodes).
MAX_FILE_BYTES = 1 << 20     # 1 MiB, 200 times the largest shipped file (5 kB); read in about 2 s
MAX_DEPTH = 32               # nested mappings and lists: the schema (and an alias's copy) recurse per level
MAX_ALIAS_NODES = 10_000     # nodes the aliases of one file may copy: an alias bomb stops here
_LOADER = yaml.CSafeLoader if yaml.__with_libyaml__ else yaml.SafeLoader   # libyaml parses 30 times faster
_YAML = "tag:yaml.org,2002:"
_SCALAR_TAGS = tuple(_YAML + t for t in ("str", "int", "float", "bool", "null"))
# What a plain scalar may resolve to: the scalar tags, and dates (then refused by the schema,
# which has no date keys, with the key's path); YAML 1.1's '<<' (merge) and '=' (value) are not.
_IMPLICIT_TAGS = _SCALAR_TAGS + (_YAML + "timestamp",)


def read_yaml(path: Path, prefix: tuple, src: Source, named_at: str = "") -> Any:
    """The YAML file ``path`` as plain values (dict, list, str, int, float, bool, None), its
    locations recorded in ``src`` under the key path ``prefix``.

    ``named_at`` ("run.yaml:3: robot: ") starts the messages about the file itself (missing,
    unreadable, not a regular file, over MAX_FILE_BYTES); messages about its content start with
    its own FILE:LINE and the key path.  Raises ConfigError, one line, for any of these and for
    what :class:`_Composer` refuses.
    """
    name = printable(str(path))    # a path may hold a newline; the message is one line
    return parse_yaml(_read_text(path, name, named_at), name, prefix, src, named_at)


def parse_yaml(text: str, name: str, prefix: tuple, src: Source, named_at: str = "") -> Any:
    """YAML ``text`` (the content of what messages call ``name``) as :func:`read_yaml` reads a
    file: the same composer and bounds (MAX_FILE_BYTES, MAX_DEPTH, MAX_ALIAS_NODES), locations
    recorded in ``src``; for text that never was a file (an operator's ``play``)."""
    if len(text.encode("utf-8", "surrogatepass")) > MAX_FILE_BYTES:
        raise ConfigError(f"{named_at}{name}: larger than {MAX_FILE_BYTES} bytes: not a config file")
    try:
        value = _Composer(name, prefix, src.where).compose(text)
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        line = f":{mark.line + 1}" if mark is not None else ""
        problem = getattr(exc, "problem", None) or str(exc).splitlines()[0]
        raise ConfigError(f"{name}{line}: invalid YAML: {printable(problem)}") from None
    if value is _NOTHING:
        raise ConfigError(f"{named_at}{name}: config file is empty")
    return value


def _read_text(path: Path, name: str, named_at: str) -> str:
    """The UTF-8 text of ``path`` (``name`` in messages), a regular file of at most MAX_FILE_BYTES.

    The file type is checked before the file is opened (opening a FIFO waits for a writer, a
    device may act on being opened) and again on the open descriptor, which O_NONBLOCK keeps
    from waiting if a FIFO took the file's place in between.
    """
    if "\0" in str(path):
        raise ConfigError(f"{named_at}{name}: a path cannot contain a NUL character")
    try:
        _check_regular(name, os.stat(path).st_mode, named_at)
        fd = os.open(path, os.O_RDONLY | os.O_NONBLOCK | os.O_CLOEXEC)
        with os.fdopen(fd, "rb") as f:
            _check_regular(name, os.fstat(f.fileno()).st_mode, named_at)
            data = f.read(MAX_FILE_BYTES + 1)
    except FileNotFoundError:
        raise ConfigError(f"{named_at}{name}: config file not found") from None
    except OSError as exc:
        raise ConfigError(f"{named_at}{name}: cannot read config file: {exc.strerror or exc}") from None
    if len(data) > MAX_FILE_BYTES:
        raise ConfigError(f"{named_at}{name}: config file is larger than {MAX_FILE_BYTES >> 20} MiB")
    try:
        return data.decode("utf-8-sig")   # -sig: an editor's byte-order mark is not content
    except UnicodeDecodeError as exc:
        raise ConfigError(f"{named_at}{name}: cannot read config file: not UTF-8 text "
                          f"(byte 0x{data[exc.start]:02x} at offset {exc.start})") from None


def _check_regular(name: str, mode: int, named_at: str) -> None:
    if not stat.S_ISREG(mode):
        raise ConfigError(f"{named_at}{name}: cannot read config file: {_file_kind(mode)}, not a regular file")


def _file_kind(mode: int) -> str:
    for test, kind in ((stat.S_ISDIR, "a directory"), (stat.S_ISFIFO, "a FIFO"), (stat.S_ISCHR, "a character device"),
                       (stat.S_ISBLK, "a block device"), (stat.S_ISSOCK, "a socket")):
        if test(mode):
            return kind
    return "not a file"


_NOTHING = object()   # an empty document


@dataclass
class _Open:
    """A mapping or list being read: its value so far, key path, anchor and, for a mapping, the
    key waiting for its value; ``height`` (levels, itself included) and ``nodes`` (itself and
    everything in it) are what an alias of it would copy."""
    value: dict | list
    path: tuple
    anchor: str | None
    key: str | None = None
    key_line: int = 0
    height: int = 1
    nodes: int = 1


@dataclass(frozen=True)
class _Anchor:
    value: Any
    height: int
    nodes: int


class _Composer:
    """Plain values from a YAML event stream, refusing what no config needs and a hostile file
    uses: nesting deeper than MAX_DEPTH, aliases copying more than MAX_ALIAS_NODES nodes or the
    collection they are in, merge keys (``<<``), tags other than the standard scalar ones, keys
    that are not strings, duplicate keys, a second document.

    Built from events, not from a composed node graph, so that nothing is expanded before it
    is checked (the composer shares an alias's nodes; an alias bomb explodes when they are
    walked) and an alias is refused at its own line.  An alias's value is a copy: overrides and
    ``file`` resolution change one place only.  Raises ConfigError ``ORIGIN:LINE: KEY.PATH:
    problem`` (``origin`` is the file, or ``--set key=value``, which has no lines).
    """

    def __init__(self, origin: str, prefix: tuple, where: dict, numbered: bool = True):
        self.origin, self.prefix, self.where, self.numbered = origin, prefix, where, numbered
        self.stack: list[_Open] = []
        self.anchors: dict[str, _Anchor] = {}
        self.opening: set[str] = set()    # anchors of collections not yet closed
        self.copied = 0
        self.documents = 0
        self.root: Any = _NOTHING
        self.loader = None

    def compose(self, text: str) -> Any:
        """The value of the one document in ``text`` (_NOTHING if there is none); yaml.YAMLError
        for text that is not YAML."""
        loader = _LOADER(text)
        handlers = {yaml.ScalarEvent: self.scalar, yaml.AliasEvent: self.alias,
                    yaml.MappingStartEvent: self.start, yaml.SequenceStartEvent: self.start,
                    yaml.MappingEndEvent: self.end, yaml.SequenceEndEvent: self.end,
                    yaml.DocumentStartEvent: self.document}
        try:
            self.loader = loader
            while loader.check_event():
                event = loader.get_event()
                handler = handlers.get(type(event))
                if handler is not None:
                    handler(event)
        finally:
            loader.dispose()
        return self.root

    # -- messages ---------------------------------------------------------------------
    def locate(self, line: int) -> str:
        return f"{self.origin}:{line}" if self.numbered else self.origin

    def fail(self, line: int, path: tuple, problem: str) -> ConfigError:
        return ConfigError(f"{self.locate(line)}: {format_path(path)}: {problem}")

    # -- where a value goes -------------------------------------------------------------
    def wants_key(self) -> bool:
        return bool(self.stack) and isinstance(self.stack[-1].value, dict) and self.stack[-1].key is None

    def next_path(self) -> tuple:
        if not self.stack:
            return self.prefix
        top = self.stack[-1]
        return top.path + ((top.key,) if isinstance(top.value, dict) else (len(top.value),))

    def place(self, value: Any, line: int, height: int, nodes: int) -> None:
        """Put a value (a scalar, a copy, or a collection just opened) where the stream is."""
        path = self.next_path()
        self.where[path] = self.locate(line)
        if not self.stack:
            self.root = value
            return
        top = self.stack[-1]
        top.height, top.nodes = max(top.height, height + 1), top.nodes + nodes
        if isinstance(top.value, dict):
            top.value[top.key] = value
            self.where[path] = self.locate(top.key_line)   # a mapping entry is where its key is
            top.key = None
        else:
            top.value.append(value)

    def take_key(self, key: Any, line: int) -> None:
        top = self.stack[-1]
        if not isinstance(key, str):
            raise self.fail(line, top.path, f"key {_shown(key)} is not a name")
        if key in top.value:
            raise self.fail(line, top.path + (key,), "duplicate key")
        top.key, top.key_line = key, line

    # -- events ---------------------------------------------------------------------------
    def document(self, event) -> None:
        self.documents += 1
        if self.documents > 1:
            raise self.fail(event.start_mark.line + 1, (), "a second YAML document (---): a config file holds one")

    def scalar(self, event) -> None:
        line = event.start_mark.line + 1
        path = self.stack[-1].path if self.wants_key() else self.next_path()
        value = self.construct(event, line, path)
        if self.wants_key():
            self.refuse_anchor_on_key(event, line, path)
            self.take_key(value, line)
            return
        self.define(event.anchor, line, path, _Anchor(value, 0, 1))
        self.place(value, line, 0, 1)

    def start(self, event) -> None:
        line = event.start_mark.line + 1
        kind = "a mapping" if isinstance(event, yaml.MappingStartEvent) else "a list"
        if self.wants_key():
            raise self.fail(line, self.stack[-1].path, f"a key must be a name, got {kind}")
        path = self.next_path()
        if len(self.stack) >= MAX_DEPTH:
            raise self.fail(line, path, f"nested deeper than {MAX_DEPTH} levels")
        if event.tag is not None:
            raise self.fail(line, path, f"tag {_tag(event.tag)} is not supported: a config tags no {kind[2:]}")
        if event.anchor is not None:
            self.define(event.anchor, line, path, None)
            self.opening.add(event.anchor)
        value: dict | list = {} if isinstance(event, yaml.MappingStartEvent) else []
        self.place(value, line, 0, 0)     # its height and nodes reach the parent when it ends
        self.stack.append(_Open(value, path, event.anchor))

    def end(self, event) -> None:
        done = self.stack.pop()
        if done.anchor is not None:
            self.opening.discard(done.anchor)
            self.anchors[done.anchor] = _Anchor(done.value, done.height, done.nodes)
        if self.stack:
            top = self.stack[-1]
            top.height, top.nodes = max(top.height, done.height + 1), top.nodes + done.nodes

    def alias(self, event) -> None:
        line = event.start_mark.line + 1
        path = self.stack[-1].path if self.wants_key() else self.next_path()
        name = event.anchor
        if name in self.opening:
            raise self.fail(line, path, f"alias *{name} is inside the value it names (a recursive alias)")
        anchor = self.anchors.get(name)
        if anchor is None:
            raise self.fail(line, path, f"alias *{name} names no anchor &{name} before it")
        if self.copied + anchor.nodes > MAX_ALIAS_NODES:
            raise self.fail(line, path, f"aliases copy more than {MAX_ALIAS_NODES} values in this file "
                                        f"(nested aliases multiply: write the values out)")
        if len(self.stack) + anchor.height > MAX_DEPTH:
            raise self.fail(line, path, f"nested deeper than {MAX_DEPTH} levels (through alias *{name})")
        self.copied += anchor.nodes
        value = _copy(anchor.value)
        if self.wants_key():
            self.take_key(value, line)
        else:
            self.place(value, line, anchor.height, anchor.nodes)

    # -- helpers ----------------------------------------------------------------------------
    def define(self, name: str | None, line: int, path: tuple, anchor: _Anchor | None) -> None:
        if name is None:
            return
        if name in self.anchors or name in self.opening:
            raise self.fail(line, path, f"anchor &{name} is defined twice")
        if anchor is not None:
            self.anchors[name] = anchor

    def refuse_anchor_on_key(self, event, line: int, path: tuple) -> None:
        if event.anchor is not None:
            raise self.fail(line, path, f"anchor &{event.anchor} on a key: a config anchors values only")

    def construct(self, event, line: int, path: tuple) -> Any:
        """The Python value of a scalar: its explicit tag, one of the standard scalar tags, or
        the one YAML 1.1 resolves its text to."""
        tag = event.tag
        if tag is None:
            tag = self.loader.resolve(yaml.ScalarNode, event.value, event.implicit)
            if tag == _YAML + "merge":
                raise self.fail(line, path, "merge keys (<<) are not supported: write the keys out")
            if tag not in _IMPLICIT_TAGS:
                raise self.fail(line, path, f"YAML reads {_shown(event.value)} as {_tag(tag)}: quote it for text")
        elif tag not in _SCALAR_TAGS:
            raise self.fail(line, path, f"tag {_tag(tag)} is not supported (only !!str, !!int, !!float, !!bool, "
                                        f"!!null)")
        node = yaml.ScalarNode(tag, event.value, event.start_mark, event.end_mark, event.style)
        try:
            return _LOADER.yaml_constructors[tag](self.loader, node)
        except (ValueError, OverflowError, KeyError, yaml.YAMLError) as exc:
            reason = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
            raise self.fail(line, path, f"cannot read {_shown(event.value)} as {_tag(tag)}: {reason}") from None


def _copy(value: Any) -> Any:
    """A deep copy of a composed value (dicts, lists and immutable scalars, at most MAX_DEPTH deep)."""
    if isinstance(value, dict):
        return {k: _copy(v) for k, v in value.items()}
    if isinstance(value, list):
        return [_copy(v) for v in value]
    return value


def _tag(tag: str) -> str:
    """A tag as a file writes it: !!int, not tag:yaml.org,2002:int (cut, like any value shown)."""
    return _shown("!!" + tag[len(_YAML):] if tag.startswith(_YAML) else tag, quote=False)


def _shown(value: Any, width: int = 40, quote: bool = True) -> str:
    text = repr(value) if quote else str(value)
    return text if len(text) <= width else text[:width - 3] + "..."


def _resolve_files(tree: Any, file: Path) -> None:
    """Make every value under a key named ``file`` absolute, relative to ``file``'s folder
    (one with a NUL, which no path holds, is left for the schema to refuse with its key path)."""
    if isinstance(tree, dict):
        for key, value in tree.items():
            if key == "file" and isinstance(value, str) and value and "\0" not in value:
                tree[key] = str((file.parent / value).resolve())
            else:
                _resolve_files(value, file)
    elif isinstance(tree, list):
        for value in tree:
            _resolve_files(value, file)


def _check_files(tree: Any, path: tuple, src: Source) -> None:
    """Refuse a ``file`` key naming something other than a regular file, before its reader
    opens it (a FIFO would block the read for ever, a device may act on being opened); a
    missing file is left to the reader, which says so."""
    if isinstance(tree, dict):
        for key, value in tree.items():
            if key == "file" and isinstance(value, str) and value and "\0" not in value:
                try:
                    mode = os.stat(value).st_mode
                except OSError:
                    continue
                if not stat.S_ISREG(mode):
                    here = path + (key,)
                    raise ConfigError(f"{src.location(here)}{format_path(here)}: {printable(value)}: "
                                      f"{_file_kind(mode)}, not a regular file")
            else:
                _check_files(value, path + (key,), src)
    elif isinstance(tree, list):
        for i, value in enumerate(tree):
            _check_files(value, path + (i,), src)


def _compose(path: Path, src: Source) -> dict:
    tree = read_yaml(path, (), src)
    if not isinstance(tree, dict):
        raise ConfigError(f"{printable(str(path))}:1: a run file must be a mapping of sections ({', '.join(SECTIONS)})")
    _resolve_files(tree, path)
    for section, value in list(tree.items()):
        if isinstance(value, str) and section in SECTIONS:
            included = path.parent / value
            tree[section] = read_yaml(included, (section,), src, f"{src.location((section,))}{section}: ")
            _resolve_files(tree[section], included)
    return tree


# ---------------------------------------------------------------- overrides
def yaml_number(value: float) -> str:
    """``value`` written so that YAML reads it back as a number, for ``--set``
    (YAML 1.1 takes 1e-05 for text, 1.0e-05 for a number)."""
    text = repr(float(value))
    mantissa, e, exponent = text.partition("e")
    return f"{mantissa}.0e{exponent}" if e and "." not in mantissa else text


def parse_override(text: str) -> tuple[tuple, Any]:
    """``"a.b.1.c=value"`` -> (("a", "b", 1, "c"), value parsed as YAML, with the limits and
    refusals of a config file's YAML).  Raises ConfigError naming the ``--set``."""
    shown = printable(text)          # a --set may hold a newline; the message is one line
    key, sep, raw = text.partition("=")
    if not sep or not key.strip():
        raise ConfigError(f"--set {shown}: expected dotted.key=value")
    # isascii: str.isdigit() is also true of '²', which int() refuses
    parts = tuple(int(p) if p.isascii() and p.isdigit() else p for p in key.strip().split("."))
    if len(parts) > MAX_DEPTH:
        raise ConfigError(f"--set {shown}: a key path of {len(parts)} parts, deeper than {MAX_DEPTH} levels")
    if not raw.strip():
        return parts, ""
    try:
        value = _Composer(f"--set {shown}", parts, {}, numbered=False).compose(raw)
    except yaml.YAMLError:
        raise ConfigError(f"--set {shown}: value {_shown(raw)} is not valid YAML") from None
    return parts, None if value is _NOTHING else value   # only a comment: null, as yaml.safe_load reads it


def _forget(src: Source, path: tuple) -> None:
    """Drop the locations under ``path``: the value there is replaced, and what its old entries
    said (a file and line) is no longer where anything below came from."""
    for known in [p for p in src.where if p[:len(path)] == path]:
        del src.where[known]


def _apply_override(tree: dict, text: str, src: Source) -> None:
    path, value = parse_override(text)
    shown = printable(text)
    _forget(src, path)
    if len(path) == 1 and path[0] in SECTIONS and isinstance(value, str):
        # --set controller=config/controllers/pid.yaml swaps a whole section for a file's
        included = Path(value)
        tree[path[0]] = read_yaml(included, path, src, f"--set {shown}: {path[0]}: ")
        _resolve_files(tree[path[0]], included)
        return
    node: Any = tree
    for depth, part in enumerate(path[:-1]):
        here = format_path(path[:depth + 1])
        if isinstance(part, int):
            if not isinstance(node, list) or part >= len(node):
                size = len(node) if isinstance(node, list) else 0
                raise ConfigError(f"--set {shown}: {here}: no entry {part} ({size} entries)")
            node = node[part]
        else:
            if not isinstance(node, dict):
                raise ConfigError(f"--set {shown}: {here}: cannot descend into {type(node).__name__}")
            if part not in node:   # made by this --set: an error about it names the --set
                src.where[path[:depth + 1]] = f"--set {shown}"
            node = node.setdefault(part, {})
    last = path[-1]
    if isinstance(last, int):
        if not isinstance(node, list) or last >= len(node):
            raise ConfigError(f"--set {shown}: {format_path(path)}: no such entry")
        node[last] = value
    elif isinstance(node, dict):
        node[last] = value
    else:
        raise ConfigError(f"--set {shown}: {format_path(path[:-1])} is not a mapping")
    src.where[path] = f"--set {shown}"


# --------------------------------------------------------------------- entry
def _load_tree(path: str | os.PathLike, overrides: list[str]) -> tuple[dict, Source]:
    src = Source()
    tree = _compose(Path(path), src)
    for text in overrides:
        _apply_override(tree, text, src)
    _check_files(tree, (), src)
    return tree, src


def load_run(path: str | os.PathLike, overrides: list[str] = ()) -> RunConfig:
    """Load, compose, override and validate a run file."""
    tree, src = _load_tree(path, overrides)
    for section in OTHER_SECTIONS:
        tree.pop(section, None)
    return build(RunConfig, tree, (), src.location)


def load_section(path: str | os.PathLike, overrides: list[str], section: str, cls: type) -> Any:
    """One of OTHER_SECTIONS of a run file (absent: all defaults) built as ``cls``, e.g. the emulator's options."""
    tree, src = _load_tree(path, overrides)
    return build(cls, tree.get(section, {}), (section,), src.location)


def load_robot(path: str | os.PathLike) -> Robot:
    """Load and validate a robot file on its own (e.g. config/robots/arm_a.yaml)."""
    src = Source()
    tree = read_yaml(Path(path), ("robot",), src)
    return build(Robot, tree, ("robot",), src.location)


def default_config_path() -> Path:
    """``config/default.yaml`` in the working directory, else the installed copy."""
    local = Path("config/default.yaml")
    if local.is_file():
        return local
    return Path(str(resources.files("rtctl.bundled_config").joinpath("default.yaml")))
