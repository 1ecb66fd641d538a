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
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Any

import yaml

from rtctl.model.errors import ConfigError
from rtctl.model.robot import Robot
from rtctl.model.schema import Choice, Selected, build, format_path, param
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
    period: float = param(0.0025, doc="control period T", unit="s", gt=0, le=1.0)
    duration: float = param(20.0, doc="run length; the paper's criterion uses 20 s; .inf runs until stopped "
                                      "(SIGTERM, SIGINT)", unit="s", gt=0, finite=False)
    clock: str = param("simulated", doc="simulated: free-running simulated time; realtime: monotonic deadlines",
                       choices=("simulated", "realtime"))


@dataclass(frozen=True)
class WatchdogConfig:
    overrun_threshold: int = param(20, doc="leaky overrun counter (+1 per overrun, -1 per good tick) that faults", ge=1)
    max_consecutive_overruns: int = param(5, doc="this many overruns in a row fault", ge=1)
    saturation_time: float = param(0.5, doc="a joint commanded at its torque limit this long raises the action",
                                   unit="s", gt=0)
    saturation_action: str = param("warn", doc="what long saturation does", choices=("warn", "fault"))
    max_tracking_error: tuple[float, ...] = param((), doc="per joint bound on |q_ref - q|; empty: no bound",
                                                  unit="rad", gt=0)
    stale_ticks: int = param(3, doc="a measurement whose timestamp has not advanced for this many ticks faults",
                             ge=1)


@dataclass(frozen=True)
class SafeStopConfig:
    on_fault: str = param("sto", doc="sto: torque off in the faulting tick; ss1: ramp the torque to zero over "
                                     "ramp_time while the loop runs, then torque off", choices=("sto", "ss1"))
    ramp_time: float = param(0.2, doc="SS1 ramp length, for faults (if ss1) and for SIGTERM/SIGINT",
                             unit="s", ge=0)


@dataclass(frozen=True)
class StatusConfig:
    socket: str = param("", doc="Unix socket answering `rtctl status` (mode 0600); $VARS are expanded, "
                                "e.g. $RUNTIME_DIRECTORY/status.sock under systemd; empty: none")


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
    realtime: RealtimeConfig = param(default_factory=RealtimeConfig, doc="scheduling, memory and GC "
                                                                         "for --realtime runs")
    telemetry: TelemetryConfig = param(default_factory=TelemetryConfig, doc="per-tick CSV output")
    status: StatusConfig = param(default_factory=StatusConfig, doc="live state for `rtctl status`")
    name: str = param("", doc="a name for this run, shown in logs")


# Sections that a run file may give as the path of a YAML file of their own.
SECTIONS = ("robot", "driver", "controller", "trajectory", "loop", "watchdogs", "safe_stop", "realtime",
            "telemetry", "status", "emulator")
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


def read_yaml(path: Path, prefix: tuple, src: Source) -> Any:
    try:
        text = path.read_text()
    except FileNotFoundError:
        raise ConfigError(f"{path}: config file not found") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise ConfigError(f"{path}: cannot read config file: {exc}") from None
    try:
        node = yaml.compose(text, Loader=yaml.SafeLoader)
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        line = f":{mark.line + 1}" if mark is not None else ""
        problem = getattr(exc, "problem", None) or str(exc).splitlines()[0]
        raise ConfigError(f"{path}{line}: invalid YAML: {problem}") from None
    if node is None:
        raise ConfigError(f"{path}: config file is empty")
    return _construct(node, prefix, path, src, yaml.SafeLoader(""))


def _construct(node, path: tuple, file: Path, src: Source, loader) -> Any:
    src.where[path] = f"{file}:{node.start_mark.line + 1}"
    if isinstance(node, yaml.MappingNode):
        out = {}
        for key_node, value_node in node.value:
            key = loader.construct_object(key_node)
            if not isinstance(key, str):
                raise ConfigError(f"{file}:{key_node.start_mark.line + 1}: {format_path(path)}: key {key!r} is not a name")
            if key in out:
                raise ConfigError(f"{file}:{key_node.start_mark.line + 1}: {format_path(path + (key,))}: duplicate key")
            out[key] = _construct(value_node, path + (key,), file, src, loader)
            src.where[path + (key,)] = f"{file}:{key_node.start_mark.line + 1}"
        return out
    if isinstance(node, yaml.SequenceNode):
        return [_construct(v, path + (i,), file, src, loader) for i, v in enumerate(node.value)]
    return loader.construct_object(node, deep=True)


def _resolve_files(tree: Any, file: Path) -> None:
    """Make every value under a key named ``file`` absolute, relative to ``file``'s folder."""
    if isinstance(tree, dict):
        for key, value in tree.items():
            if key == "file" and isinstance(value, str) and value:
                tree[key] = str((file.parent / value).resolve())
            else:
                _resolve_files(value, file)
    elif isinstance(tree, list):
        for value in tree:
            _resolve_files(value, file)


def _compose(path: Path, src: Source) -> dict:
    tree = read_yaml(path, (), src)
    if not isinstance(tree, dict):
        raise ConfigError(f"{path}:1: a run file must be a mapping of sections ({', '.join(SECTIONS)})")
    _resolve_files(tree, path)
    for section, value in list(tree.items()):
        if isinstance(value, str) and section in SECTIONS:
            included = path.parent / value
            tree[section] = read_yaml(included, (section,), src)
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
    """``"a.b.1.c=value"`` -> (("a", "b", 1, "c"), value parsed as YAML)."""
    key, sep, raw = text.partition("=")
    if not sep or not key.strip():
        raise ConfigError(f"--set {text}: expected dotted.key=value")
    try:
        value = yaml.safe_load(raw) if raw.strip() else ""
    except yaml.YAMLError:
        raise ConfigError(f"--set {text}: value {raw!r} is not valid YAML") from None
    parts = tuple(int(p) if p.isdigit() else p for p in key.strip().split("."))
    return parts, value


def _apply_override(tree: dict, text: str, src: Source) -> None:
    path, value = parse_override(text)
    if len(path) == 1 and path[0] in SECTIONS and isinstance(value, str):
        # --set controller=config/controllers/pid.yaml swaps a whole section for a file's
        included = Path(value)
        tree[path[0]] = read_yaml(included, path, src)
        _resolve_files(tree[path[0]], included)
        return
    node: Any = tree
    for depth, part in enumerate(path[:-1]):
        here = format_path(path[:depth + 1])
        if isinstance(part, int):
            if not isinstance(node, list) or part >= len(node):
                size = len(node) if isinstance(node, list) else 0
                raise ConfigError(f"--set {text}: {here}: no entry {part} ({size} entries)")
            node = node[part]
        else:
            if not isinstance(node, dict):
                raise ConfigError(f"--set {text}: {here}: cannot descend into {type(node).__name__}")
            node = node.setdefault(part, {})
    last = path[-1]
    if isinstance(last, int):
        if not isinstance(node, list) or last >= len(node):
            raise ConfigError(f"--set {text}: {format_path(path)}: no such entry")
        node[last] = value
    elif isinstance(node, dict):
        node[last] = value
    else:
        raise ConfigError(f"--set {text}: {format_path(path[:-1])} is not a mapping")
    src.where[path] = f"--set {text}"


# --------------------------------------------------------------------- entry
def _load_tree(path: str | os.PathLike, overrides: list[str]) -> tuple[dict, Source]:
    src = Source()
    tree = _compose(Path(path), src)
    for text in overrides:
        _apply_override(tree, text, src)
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
