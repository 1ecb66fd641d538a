"""Hostile inputs against the installed rtctl, counted by how each case ends: ``python benchmarks/fuzz_inputs.py``.

    python benchmarks/fuzz_inputs.py --seed 1 --json out.json [--list] [--cases-config N ...]

Generates cases (seeded, deterministic), runs each as the real command in a
process of its own (``rtctl check FILE``; ``rtctl run FILE --duration 0.05``
for a subset of the files that pass check; ``rtctl check default.yaml --set
K=V``; ``rtctl run --duration 0.05 --load-weights FILE``; ``rtctl status
--socket S`` against a misbehaving Unix-socket server of this script's, in a
thread) and prints, per probe, how many ended

- clean: exit 1, 2 or 3 with exactly one stderr line starting ``rtctl: error:``
  or ``rtctl: stopped on fault:``, no traceback (3 is a DriverError's code,
  rtctl/model/errors.py: as clean as a ConfigError's 2);
- traceback: "Traceback" anywhere in stderr, whatever the exit code (one
  printed by a thread of a run that still exits 0 is a defect as well);
- other unclean: neither (several lines, a bare message, killed by a signal);
- hang: still going after --timeout seconds (default 20: the machine is shared,
  so a hang is a case that took at least that long), then killed;
- accepted: exit 0; "nonsense" among them when one of the explicit rules below
  says the input should have been refused.

Every case runs with RLIMIT_AS at 2 GiB (a YAML alias bomb or a zip bomb fails
instead of swapping) in a new session (a hang is killed with its children), in
a work folder outside the checkout, so the commands find the installed
``rtctl.bundled_config``.  ``--list`` prints every case that is not clean or
plainly accepted, with its command line; ``--workdir DIR`` keeps the case files
for reproducing one (the same --seed gives the same cases).

Rules ("should have been refused"): configs and --set: loop.period < 1e-4,
loop.duration < loop.period, a link's q_min > q_max, a negative seed, a NaN
anywhere, a NUL in a path-like string (file, path, socket), a duplicate
key, an unknown key (not inside driver.bus, which goes to python-can
unchanged, nor in the emulator section of a file rtctl emulate cannot
serve); weights: another robot's, a non-finite or
non-numeric array, an array of another shape or other term tables (E1, E2), no
readable __meta__, a member that inflates beyond 256 MiB, a path that is not a
regular file or that numpy cannot read.  ``rtctl status`` has no rule (every
server misbehaves, so an exit 0 is only counted as accepted).
"""
from __future__ import annotations

import argparse
import copy
import functools
import io
import json
import math
import os
import random
import resource
import shutil
import signal
import socket
import stat
import subprocess
import sys
import tempfile
import threading
import time
import zipfile
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import yaml

MEMORY_LIMIT = 2 << 30          # bytes of address space per case: a bomb fails instead of swapping
RUN_DURATION = "0.05"           # s of the runs of the config and weights probes
PROBES = ("config", "set", "weights", "status")
TITLES = {"config": "config files (mutations of the shipped run files + hand-made)",
          "set": "`--set` values and keys",
          "weights": "weights files",
          "status": "`rtctl status` against servers that misbehave"}
OUTCOMES = ("clean", "traceback", "other", "hang", "accepted", "nonsense")
# Sections a run file may give as a file of their own, as rtctl.runtime.config.SECTIONS (not imported:
# the script measures the installed rtctl from outside, by its command line only).
SECTIONS = ("robot", "driver", "controller", "trajectory", "loop", "watchdogs", "safe_stop", "realtime",
            "telemetry", "status", "emulator")
SIMULATED = ("pymunk", "analytic")
PATH_KEYS = ("file", "path", "socket")
# Keyword arguments for can.Bus, passed unchanged (python-can checks them when the bus opens, which
# check does not do): no rule looks inside.
FREE_FORM = ("driver", "bus")
CAN_BACKENDS = ("can_servo", "mit_servo")
# When `rtctl keys --json` is missing or fails: a fixed sample of the keys it listed.
FALLBACK_KEYS = ("robot.name", "robot.gravity", "robot.payload", "robot.links.0.mass", "robot.links.1.q_min",
                 "robot.links.1.q_max", "robot.links.0.encoder_counts", "driver.backend", "driver.seed",
                 "driver.substeps", "driver.initial_q", "controller.type", "controller.seed",
                 "controller.joints.0.alpha.p0", "controller.joints.1.u.exponents", "trajectory.type",
                 "trajectory.joints.0.omega", "loop.period", "loop.duration", "loop.clock",
                 "watchdogs.overrun_threshold", "watchdogs.max_tracking_error", "safe_stop.ramp_time",
                 "realtime.priority", "realtime.cpus", "telemetry.path", "telemetry.chunk_rows", "status.socket",
                 "name")


# ------------------------------------------------------------------- cases
@dataclass
class Case:
    """One command to run; ``refuse`` is the rule it breaks (an exit 0 is then nonsense), if any."""
    probe: str
    what: str
    argv: list[str]
    refuse: str = ""
    server: dict | None = None          # status probe: the misbehaving server to run meanwhile
    runnable: bool = False              # config probe: also worth a `rtctl run` if check accepts it
    path: str = ""                      # config probe: the run file


@dataclass
class Result:
    probe: str
    what: str
    argv: list[str]
    outcome: str
    exit: int | None
    first_line: str
    last_line: str
    seconds: float
    refuse: str = ""
    extra: dict = field(default_factory=dict)


# ------------------------------------------------------------ YAML helpers
class Pairs(list):
    """A mapping written with its (key, value) pairs as given: duplicate keys included."""


class Dumper(yaml.SafeDumper):
    pass


Dumper.add_representer(Pairs, lambda d, data: d.represent_mapping("tag:yaml.org,2002:map", list(data)))


def dump(tree) -> str:
    return yaml.dump(tree, Dumper=Dumper, sort_keys=False, allow_unicode=False, width=4096)


def flow(value) -> str:
    """``value`` as one line of YAML, as a --set value is written."""
    text = yaml.dump(value, Dumper=Dumper, default_flow_style=True, width=1 << 30).strip()
    return text[:-3].strip() if text.endswith("...") else text      # a bare scalar's document end


def resolve_files(tree, file: Path) -> None:
    """Make ``file`` keys absolute, as rtctl does, so a composed tree can live in any folder."""
    if isinstance(tree, dict):
        for key, value in tree.items():
            if key == "file" and isinstance(value, str) and value:
                tree[key] = str((file.parent / value).resolve())
            else:
                resolve_files(value, file)
    elif isinstance(tree, list):
        for value in tree:
            resolve_files(value, file)


def compose(path: Path) -> dict:
    """A shipped run file with its section files inlined: one self-contained tree."""
    tree = yaml.safe_load(path.read_text())
    resolve_files(tree, path)
    for section, value in list(tree.items()):
        if isinstance(value, str) and section in SECTIONS:
            included = path.parent / value
            tree[section] = yaml.safe_load(included.read_text())
            resolve_files(tree[section], included)
    return tree


def as_dict(tree):
    """``tree`` with every Pairs made a dict (last one wins), for the rules."""
    if isinstance(tree, Pairs):
        return {k: as_dict(v) for k, v in tree}
    if isinstance(tree, dict):
        return {k: as_dict(v) for k, v in tree.items()}
    if isinstance(tree, list):
        return [as_dict(v) for v in tree]
    return tree


def is_number(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool)


def walk(tree, path=()):
    """Every (path, value) under ``tree``, the root excluded."""
    items = tree if isinstance(tree, Pairs) else tree.items() if isinstance(tree, dict) else \
        enumerate(tree) if isinstance(tree, list) else ()
    for key, value in items:
        yield path + (key,), value
        yield from walk(value, path + (key,))


def get(tree, path):
    for part in path:
        tree = tree[part]
    return tree


# -------------------------------------------------------------------- rules
def config_refusal(tree, duplicates=(), unknown=()) -> str:
    """The first rule the composed tree breaks, '' if none (then an exit 0 is plausible)."""
    if duplicates:
        return f"duplicate key {'.'.join(map(str, duplicates[0]))}"
    if unknown:
        return f"unknown key {'.'.join(map(str, unknown[0]))}"
    tree = as_dict(tree)
    if not isinstance(tree, dict):
        return ""
    for path, value in walk(tree):
        if path[:2] == FREE_FORM:
            continue
        if isinstance(value, float) and math.isnan(value):
            return f"NaN at {'.'.join(map(str, path))}"
        if path and path[-1] == "seed" and is_number(value) and value < 0:
            return f"negative seed at {'.'.join(map(str, path))}"
        if path and path[-1] in PATH_KEYS and isinstance(value, str) and "\0" in value:
            return f"NUL in the path {'.'.join(map(str, path))}"
    loop = tree.get("loop")
    if isinstance(loop, dict):
        period, duration = loop.get("period"), loop.get("duration")
        if is_number(period) and 0 < period < 1e-4:
            return f"loop.period {period!r} < 1e-4"
        if is_number(period) and is_number(duration) and 0 < duration < period:
            return f"loop.duration {duration!r} < loop.period {period!r}"
    robot = tree.get("robot")
    links = robot.get("links") if isinstance(robot, dict) else None
    for i, link in enumerate(links if isinstance(links, list) else ()):
        if isinstance(link, dict) and is_number(link.get("q_min")) and is_number(link.get("q_max")) \
                and link["q_min"] > link["q_max"]:
            return f"robot.links.{i}: q_min {link['q_min']!r} > q_max {link['q_max']!r}"
    return ""


def weights_refusal(path: Path, reference: dict, robot: str) -> str:
    """Why the file at ``path`` should not load into the reference run, '' if it may."""
    try:
        mode = os.stat(path).st_mode
    except OSError as exc:
        return f"no file ({exc.strerror})"
    if not stat.S_ISREG(mode):
        return "not a regular file"
    try:
        with zipfile.ZipFile(path) as zf:
            for info in zf.infolist():
                if info.file_size > 256 << 20:
                    return f"member {info.filename} inflates to {info.file_size >> 20} MiB"
    except (zipfile.BadZipFile, OSError, ValueError, EOFError):
        pass                            # numpy's verdict below
    try:
        loaded = np.load(path, allow_pickle=False)
    except Exception as exc:            # noqa: BLE001 - any failure: numpy cannot read it
        return f"numpy cannot read it ({type(exc).__name__})"
    if not hasattr(loaded, "files"):
        return "a bare .npy, not an .npz archive"
    try:
        with loaded as archive:
            arrays = {key: archive[key] for key in archive.files}
    except Exception as exc:            # noqa: BLE001
        return f"numpy cannot read a member ({type(exc).__name__})"
    try:
        meta = json.loads(str(arrays.pop("__meta__")))
    except (KeyError, ValueError):
        return "no readable __meta__"
    if not isinstance(meta, dict):
        return "__meta__ not a JSON object"
    if meta.get("robot") != robot:
        return f"weights of robot {meta.get('robot')!r}, the run's is {robot!r}"
    for key, here in reference.items():
        value = arrays.get(key)
        if value is None:
            if ".m" in key or ".E" in key:
                continue                # optional: rtctl takes zeros / its own terms
            return f"{key} missing"
        if value.dtype.kind not in "biuf":
            return f"{key} of dtype {value.dtype}"
        if value.shape != here.shape:
            return f"{key} of shape {value.shape}, expected {here.shape}"
        if not np.all(np.isfinite(value)):
            return f"{key} not finite"
        if ".E" in key and not np.array_equal(value, here):
            return f"{key}: other term tables"
    return ""


# ----------------------------------------------------------- hostile values
def hostile_value(rng: random.Random, old):
    """A value of another type or range than ``old``: (value, what)."""
    kinds = ["huge", "tiny", "negative", "zero", "nan", "inf", "-inf", "bigint", "bool", "null", "empty_str",
             "nul_str", "long_str", "list", "empty_list", "nested_list", "mapping", "empty_mapping", "str_number"]
    if is_number(old):
        kinds += ["huge", "tiny", "negative", "nan", "zero", "negate", "float_for_int"]
    if isinstance(old, str):
        kinds += ["other_str", "nul_str"]
    kind = rng.choice(kinds)
    value = {
        "huge": 1e308, "tiny": 5e-324, "negative": -abs(old) if is_number(old) and old else -1.0, "zero": 0,
        "nan": float("nan"), "inf": float("inf"), "-inf": float("-inf"), "bigint": 10 ** 30, "bool": True,
        "null": None, "empty_str": "", "nul_str": "a\0b", "long_str": "x" * 100_000, "list": [old, copy.deepcopy(old)],
        "empty_list": [], "nested_list": [[[old]]], "mapping": {"x": old}, "empty_mapping": {},
        "str_number": str(old), "negate": -old if is_number(old) else -1, "other_str": "nonsense",
        "float_for_int": (old + 0.5) if is_number(old) else 0.5,
    }[kind]
    return value, kind


# Raw --set values: YAML text whose reading is the point (types YAML 1.1 guesses, tags, aliases, bad syntax).
RAW_SET_VALUES = ("1e-5", "0x10", "0o17", "1_000", "+.inf", "-.inf", ".nan", ".NaN", "yes", "off", "~", "null",
                  "2001-12-14", "2001-12-14t21:59:43.10-05:00", "!!binary aGVsbG8=", "!!set {a, b}",
                  "&a [*a]", "*nope", "[", "{a: 1", "'unterminated", '"a\\0b"', "!!python/object/apply:os.system [true]",
                  "!!python/name:os.system", "!custom 1", "[" * 2000 + "]" * 2000, "{a: " * 300 + "1" + "}" * 300,
                  "1e400", "-0.0", "12345678901234567890123456789", "'  '", "[1.0, .nan]", "{period: 0.001}",
                  "1.0e-12", "-1", "1.0e+308", "\t", "a\tb", "\u00e9\u00e8", "'\\x00'")

MALFORMED_SETS = ("=5", "loop.period", "loop..period=0.001", ".loop.period=0.001", "loop.period.=0.001",
                  "loop.period.x=1", "robot.links.99.mass=1.0", "robot.links.-1.mass=1.0", "  =  ",
                  "loop.period==0.001", "l\u00f6\u00f6p.period=0.001", "x" * 10000 + "=1", "loop. period=0.001",
                  "robot.links.1=5", "robot=5", "robot.links=[]", "robot.links.00001.mass=1.0",
                  "robot.links.1e1.mass=1.0", "driver.backend=nonexistent", "controller.type=pid",
                  "trajectory=/dev/null", "robot=/nonexistent/robot.yaml", "controller=config/controllers/pid.yaml",
                  "loop=", "=", "loop.period=", "name=" + "y" * 120_000, "robot.links.0.name.x=1",
                  "loop.period=0.001=0.002", "\u200bloop.period=0.001")


# ---------------------------------------------------------- config probe
class ConfigCases:
    """Mutations of the shipped run files (composed) plus hand-made hostile YAML."""

    def __init__(self, rng: random.Random, config_dir: Path, folder: Path, rtctl: list[str]):
        self.rng, self.config_dir, self.folder, self.rtctl = rng, config_dir, folder, rtctl
        self.bases = {p.name: compose(p) for p in sorted(config_dir.glob("*.yaml"))}
        self.count = 0

    def new_dir(self) -> Path:
        self.count += 1
        d = self.folder / f"c{self.count:04d}"
        d.mkdir(parents=True)
        return d

    def check(self, what: str, path: Path, refuse: str = "", runnable: bool = False) -> Case:
        return Case("config", what, [*self.rtctl, "check", str(path)], refuse, runnable=runnable, path=str(path))

    def write(self, text: str | bytes, name: str = "run.yaml") -> Path:
        path = self.new_dir() / name
        path.write_bytes(text if isinstance(text, bytes) else text.encode("utf-8", "surrogatepass"))
        return path

    def cases(self, n: int) -> list[Case]:
        hand = self.hand_made()
        if n <= len(hand):
            return sorted(self.rng.sample(hand, n), key=hand.index)
        return hand + [self.mutation() for _ in range(n - len(hand))]

    # mutations
    def mutation(self) -> Case:
        rng = self.rng
        name = rng.choice(sorted(self.bases))
        tree = copy.deepcopy(self.bases[name])
        dups, unknown, whats = [], [], []
        ops = [self.op() for _ in range(rng.choice((1, 1, 1, 2, 3)))]
        # a duplicate key makes its mapping a list of pairs, which the other operations cannot walk: last, once
        ops = [op for op in ops if op != "duplicate"] + (["duplicate"] if "duplicate" in ops else [])
        for op in ops:
            whats.append(self.mutate(op, tree, dups, unknown))
        path = self.write(dump(tree))
        driver, loop = tree.get("driver"), tree.get("loop")
        backend = driver.get("backend") if isinstance(driver, dict) else None
        unknown = [p for p in unknown if p[:2] != FREE_FORM and (p[0] != "emulator" or backend in CAN_BACKENDS)]
        runnable = backend in SIMULATED and not (isinstance(loop, dict) and loop.get("clock") == "realtime")
        return self.check(f"{name}: " + "; ".join(whats), path, config_refusal(tree, dups, unknown), runnable)

    def pick(self, tree, want=None):
        """A random path: a section first (so the big controller tables do not take every pick), then a
        node in it; ``want`` filters the value's type."""
        sections = [k for k in tree if isinstance(k, str)]
        for _ in range(50 if sections else 0):
            section = self.rng.choice(sections)
            paths = [((section,), tree[section])] + [((section,) + p, v) for p, v in walk(tree[section])]
            paths = [(p, v) for p, v in paths if want is None or isinstance(v, want)]
            if paths:
                return self.rng.choice(paths)
        return None

    @staticmethod
    def fmt(path) -> str:
        return ".".join(map(str, path))

    def op(self) -> str:
        return self.rng.choice(("replace", "replace", "replace", "delete", "duplicate", "unknown", "retype",
                                "list_len", "swap_section", "rename", "nul_key"))

    def mutate(self, op: str, tree: dict, dups: list, unknown: list) -> str:
        """Apply one operation ``op`` to ``tree`` in place; say what it did."""
        rng = self.rng
        want = {"duplicate": dict, "unknown": dict, "rename": dict, "nul_key": dict, "list_len": list}.get(op)
        found = self.pick(tree, want) if op != "swap_section" else ((), None)
        if found is None:
            return f"{op}: nothing to apply it to"
        if op in ("replace", "retype"):
            path, old = found
            if op == "retype" and isinstance(old, (dict, list)):
                value, kind = rng.choice((1.0, "text", None)), "scalar for a " + type(old).__name__
            elif op == "retype":
                value, kind = ([old], "list for a scalar") if rng.random() < 0.5 else ({"value": old}, "mapping")
            else:
                value, kind = hostile_value(rng, old)
            set_at(tree, path, value)
            return f"{kind} at {self.fmt(path)}"
        if op == "delete":
            path, _ = found
            parent = get(tree, path[:-1])
            del parent[path[-1]]
            return f"delete {self.fmt(path)}"
        if op == "duplicate":
            path, mapping = found
            if not mapping:
                return "duplicate: an empty mapping"
            key = rng.choice(list(mapping))
            value, kind = hostile_value(rng, mapping[key])
            set_at(tree, path, Pairs([*mapping.items(), (key, value)]))
            dups.append(path + (key,))
            return f"duplicate {self.fmt(path + (key,))} ({kind})"
        if op == "unknown":
            path, mapping = found
            key = rng.choice(("frobnicate", "perod", "Period", "links2", "x" * 300, "_private", "0"))
            mapping[key] = rng.choice((1, "on", [1, 2], {"a": 1}, None))
            unknown.append(path + (key,))
            return f"unknown key {self.fmt(path + (key,))}"
        if op == "list_len":
            path, seq = found
            how = rng.choice(("append", "drop", "empty"))
            if how == "append" and seq:
                seq.append(copy.deepcopy(rng.choice(seq)))
            elif how == "drop" and seq:
                seq.pop(rng.randrange(len(seq)))
            else:
                seq.clear()
            return f"{how} an entry of {self.fmt(path)}"
        if op == "swap_section":
            section = rng.choice(("robot", "controller", "trajectory", "driver"))
            donor = rng.choice(sorted(self.bases))
            if section in self.bases[donor]:
                tree[section] = copy.deepcopy(self.bases[donor][section])
            return f"{section} of {donor}"
        if op == "rename":
            path, mapping = found
            if not mapping:
                return "nothing to rename"
            key = rng.choice(list(mapping))
            new = key + "s" if rng.random() < 0.5 else key.upper()
            mapping[new] = mapping.pop(key)
            if new != key:
                unknown.append(path + (new,))
            return f"rename {self.fmt(path + (key,))} -> {new}"
        path, mapping = found                       # nul_key
        mapping["lo\0op"] = 1
        unknown.append(path + ("lo\0op",))
        return f"key with a NUL in {self.fmt(path)}"

    # hand-made
    def hand_made(self) -> list[Case]:
        base_tree = self.bases["default.yaml"]
        base = dump(base_tree)
        body = dump({k: v for k, v in base_tree.items() if k not in ("name", "loop")})
        out = []

        def add(what, text, refuse="", runnable=False, name="run.yaml"):
            out.append(self.check(what, self.write(text, name), refuse, runnable))

        def with_section(section: str, target: str, what: str, refuse=""):
            tree = dict(base_tree)
            tree[section] = target
            add(what, dump(tree), refuse)

        # An alias bomb in one flow list: level k is 9 aliases of level k-1, 9**6 = 531441 leaves in all
        # once expanded (small enough for this machine on any code; RLIMIT_AS stops worse).
        bomb = "[" + ", ".join(f"&{a} [" + ", ".join([f"*{prev}" if prev else "1.0"] * 9) + "]"
                               for a, prev in zip("abcdef", ["", "a", "b", "c", "d", "e"])) + "]"
        add("alias bomb (6 levels of 9) as name", sub(base, "name: paper_experiment", "name: " + bomb))
        add("alias bomb (6 levels of 9) as watchdogs.max_tracking_error",
            sub(base, "watchdogs:\n", "watchdogs:\n  max_tracking_error: " + bomb + "\n"))
        add("alias bomb (6 levels of 9) under an unknown key", base + "bomb: " + bomb + "\n", "unknown key bomb")
        add("recursive alias (a list holding itself) as name", sub(base, "name: paper_experiment", "name: &r [*r]"))
        add("recursive alias (a mapping holding itself) as loop", body + "loop: &l {period: 0.0025, self: *l}\n",
            "unknown key loop.self")
        add("200-deep list as name", body + "name: " + "[" * 200 + "1" + "]" * 200 + "\n")
        add("200-deep mapping as loop", body + "loop: " + "{a: " * 200 + "1" + "}" * 200 + "\n",
            "unknown key loop.a")
        add("200-deep block mapping as loop", body + "loop:\n" + "".join(" " * (i + 1) + "a:\n" for i in range(200))
            + " " * 202 + "1\n", "unknown key loop.a")
        add("1500-deep list as name", body + "name: " + "[" * 1500 + "1" + "]" * 1500 + "\n")
        add("merge key in loop", body + "name: merged\nloop: {<<: {period: 0.0025, duration: 20.0}, "
            "clock: simulated}\n", runnable=True)
        add("merge key with an alias across links (elbow's own keys override)",
            sub(sub(base, "  links:\n  - name: shoulder", "  links:\n  - &l\n    name: shoulder"),
                "  - name: elbow", "  - <<: *l\n    name: elbow"), runnable=True)
        add("python tag: !!python/object/apply:os.system",
            sub(base, "name: paper_experiment", 'name: !!python/object/apply:os.system ["true"]'))
        add("python tag: !!python/name:os.system", sub(base, "name: paper_experiment", "name: !!python/name:os.system"))
        add("custom tag !include", body + "name: x\nloop: !include other.yaml\n")
        add("!!binary as name", sub(base, "name: paper_experiment", "name: !!binary aGVsbG8="))
        add("timestamp as name", sub(base, "name: paper_experiment", "name: 2024-01-01"))
        add("!!set as watchdogs.max_tracking_error",
            sub(base, "watchdogs:\n", "watchdogs:\n  max_tracking_error: !!set {1.0: null}\n"))
        add("5 MB of comments (accepted is right)", base + ("# " + "c" * 78 + "\n") * 65_000, runnable=True)
        add("5 MB string as name", sub(base, "name: paper_experiment", "name: " + "n" * 5_000_000))
        add("5 MB list under an unknown key", base + "big: [" + ", ".join(["1"] * 1_700_000) + "]\n",
            "unknown key big")
        d = self.new_dir()
        os.mkfifo(d / "robot.fifo")
        tree = dict(base_tree, robot="robot.fifo")
        (d / "run.yaml").write_text(dump(tree))
        out.append(self.check("a FIFO (no writer) as the robot section file", d / "run.yaml", "a FIFO as a file"))
        d = self.new_dir()
        os.mkfifo(d / "run.yaml")
        out.append(self.check("a FIFO (no writer) as the run file", d / "run.yaml", "a FIFO as a file"))
        d = self.new_dir()
        (d / "robots").mkdir()
        (d / "run.yaml").write_text(dump(dict(base_tree, robot="robots")))
        out.append(self.check("a directory as the robot section file", d / "run.yaml", "a directory as a file"))
        out.append(self.check("a directory as the run file", self.new_dir(), "a directory as a file"))
        with_section("robot", "/dev/zero", "/dev/zero as the robot section file", "an endless file")
        with_section("robot", "/dev/null", "/dev/null as the robot section file", "an empty section")
        with_section("robot", "", "an empty string as the robot section path", "an empty path")
        with_section("robot", "/etc/passwd", "/etc/passwd as the robot section file", "not YAML of a robot")
        with_section("robot", "a\0b.yaml", "a NUL in the robot section path", "NUL in a path")
        with_section("robot", "x" * 5000 + ".yaml", "a 5000-character robot section path", "name too long")
        d = self.new_dir()
        os.symlink("loop2.yaml", d / "loop1.yaml")
        os.symlink("loop1.yaml", d / "loop2.yaml")
        (d / "run.yaml").write_text(dump(dict(base_tree, robot="loop1.yaml")))
        out.append(self.check("a symlink loop as the robot section file", d / "run.yaml", "a symlink loop"))
        d = self.new_dir()
        (d / "run.yaml").write_text(dump(dict(base_tree, robot="run.yaml")))
        out.append(self.check("the run file includes itself as its robot", d / "run.yaml", "not a robot"))
        # trajectory tables: the one key named `file` whose contents rtctl reads
        for what, make, refuse in (
                ("a FIFO (no writer)", lambda p: os.mkfifo(p), "a FIFO as a file"),
                ("a directory", lambda p: p.mkdir(), "a directory as a file"),
                ("/dev/zero", lambda p: os.symlink("/dev/zero", p), "an endless file"),
                ("NaN points", lambda p: p.write_text("t,q1,q2\n0.0,0.0,0.0\n1.0,nan,0.1\n2.0,0.2,0.2\n"), "NaN"),
                ("inf points", lambda p: p.write_text("t,q1,q2\n0.0,0.0,0.0\n1.0,inf,0.1\n2.0,0.2,0.2\n"), "inf"),
                ("times not increasing", lambda p: p.write_text("t,q1,q2\n0.0,0,0\n2.0,0.1,0.1\n1.0,0.2,0.2\n"),
                 "time going back"),
                ("a repeated time", lambda p: p.write_text("t,q1,q2\n0.0,0,0\n1.0,0.1,0.1\n1.0,0.2,0.2\n"),
                 "a repeated time"),
                ("binary garbage", lambda p: p.write_bytes(bytes(self.rng.randrange(256) for _ in range(4096))),
                 "not CSV"),
                ("an empty file", lambda p: p.write_text(""), "no points"),
                ("a header only", lambda p: p.write_text("t,q1,q2\n"), "no points"),
                ("one column too few", lambda p: p.write_text("t,q1\n0.0,0.0\n1.0,0.1\n"), "joint count"),
                ("200000 rows (accepted is right)", lambda p: p.write_text(
                    "t,q1,q2\n" + "".join(f"{i * 1e-3:.3f},{math.sin(i * 1e-3):.6f},0.0\n" for i in range(200_000))),
                 ""),
                ("a NUL in the path", None, "NUL in a path")):
            d = self.new_dir()
            table = d / "points.csv"
            if make is not None:
                make(table)
            tree = dict(base_tree, trajectory={"type": "table", "file": str(table) if make else "a\0b.csv"})
            (d / "run.yaml").write_text(dump(tree))
            out.append(self.check(f"trajectory table file: {what}", d / "run.yaml", refuse, runnable=True))
        add("an empty file", "", "empty")
        add("comments only", "# nothing\n# here\n", "empty")
        add("a scalar at the top", "42\n", "not a mapping")
        add("a list at the top", "- robot\n- loop\n", "not a mapping")
        add("invalid UTF-8", base.encode() + b"name2: \xff\xfe\xfa\n", "not UTF-8")
        add("UTF-16 with a BOM", base.encode("utf-16"), "not UTF-8")
        add("random bytes", bytes(self.rng.randrange(256) for _ in range(8192)), "not YAML")
        add("tabs for indentation", base.replace("  ", "\t"), "tabs")
        add("a complex key", base + "? [a, b]\n: 1\n", "a key that is a list")
        add("a null key", base + "~: 1\n", "a null key")
        add("an integer key in loop", body + "name: x\nloop: {1: 2, period: 0.0025}\n", "an integer key")
        add("a null robot section", sub(base, "robot:\n", "robot: null\nrobot_old:\n"), "unknown key robot_old")
        add("two documents", base + "---\n" + base, "two documents")
        add("a 1 MB key", base + "k" * 1_000_000 + ": 1\n", "unknown key k...")
        add("a UTF-8 BOM (accepted is right)", "\ufeff" + base, runnable=True)
        add("an anchor on a section, aliased under an unknown key",
            sub(base, "controller:\n", "controller: &c\n") + "controller_copy: *c\n", "unknown key controller_copy")
        # the rules, each once on purpose
        add("loop.period 1e-5", sub(base, "period: 0.0025", "period: 1.0e-05"), "loop.period 1e-5 < 1e-4",
            runnable=True)
        add("loop.period 1e-9", sub(base, "period: 0.0025", "period: 1.0e-09"), "loop.period 1e-9 < 1e-4")
        add("loop.duration below one period", sub(base, "duration: 20.0", "duration: 0.001"),
            "loop.duration < loop.period", runnable=True)
        add("q_min > q_max on the elbow", sub(base, "  - name: elbow", "  - name: elbow\n    q_min: 1.0\n"
                                                                      "    q_max: -1.0"), "q_min > q_max", runnable=True)
        add("negative driver.seed", sub(base, "  backend: pymunk", "  backend: pymunk\n  seed: -5"),
            "negative seed", runnable=True)
        add("negative controller.seed", sub(base, "  seed: 0\n", "  seed: -1\n"), "negative seed", runnable=True)
        add("NaN mass", sub(base, "mass: 23.902", "mass: .nan"), "NaN", runnable=True)
        add("NaN gravity", sub(base, "gravity: 9.81", "gravity: .nan"), "NaN", runnable=True)
        add("NaN trajectory omega", sub(base, "omega: 5.0", "omega: .nan"), "NaN", runnable=True)
        add("NUL in telemetry.path", sub(base, "path: ''", 'path: "run\\0.csv"'), "NUL in a path", runnable=True)
        return out


def sub(text: str, old: str, new: str) -> str:
    """``text`` with the first ``old`` made ``new``; ``old`` must be there (a hand-made case that silently
    changed nothing would be counted as what it is not)."""
    if old not in text:
        raise ValueError(f"hand-made case: {old!r} is not in the composed default.yaml")
    return text.replace(old, new, 1)


def set_at(tree, path, value) -> None:
    parent = get(tree, path[:-1])
    if isinstance(parent, Pairs):
        parent[:] = [(k, value if k == path[-1] else v) for k, v in parent]
    else:
        parent[path[-1]] = value


# ------------------------------------------------------------- set probe
def schema_keys(rtctl: list[str], cwd: Path) -> list[str]:
    """Every key `rtctl keys --json` lists ([i] as an index), else FALLBACK_KEYS."""
    try:
        done = subprocess.run([*rtctl, "keys", "--json"], cwd=cwd, capture_output=True, text=True, timeout=60,
                              check=False)
        keys = sorted({entry["key"] for entry in json.loads(done.stdout)})
    except (OSError, ValueError, KeyError, TypeError, subprocess.TimeoutExpired):
        return list(FALLBACK_KEYS)
    return keys or list(FALLBACK_KEYS)


def apply_override(tree, text: str):
    """The composed tree after ``--set text`` as rtctl should read it, or None if it cannot apply."""
    key, _, raw = text.partition("=")
    try:
        value = yaml.safe_load(raw) if raw.strip() else ""
    except (yaml.YAMLError, RecursionError):
        return None
    parts = [int(p) if p.isdigit() else p for p in key.strip().split(".")]
    tree = copy.deepcopy(tree)
    node = tree
    try:
        for part in parts[:-1]:
            node = node[part] if isinstance(part, int) else node.setdefault(part, {})
        node[parts[-1]] = value
    except (KeyError, IndexError, TypeError, AttributeError):
        return None
    return tree


def set_cases(rng: random.Random, n: int, keys: list[str], default: Path, rtctl: list[str]) -> list[Case]:
    base = compose(default)
    texts = list(MALFORMED_SETS)
    for _ in range(max(0, n - len(texts))):
        key = rng.choice(keys).replace("[i]", "." + str(rng.choice((0, 1, 1, 2, 9))))
        if rng.random() < 0.35:
            value = rng.choice(RAW_SET_VALUES)
        else:
            value = flow(hostile_value(rng, 1.0 if rng.random() < 0.5 else "text")[0])
        texts.append(f"{key}={value}")
    if n < len(texts):
        texts = sorted(rng.sample(texts, n), key=texts.index)
    out = []
    for text in texts:
        try:
            tree = apply_override(base, text)
            refuse = config_refusal(tree) if isinstance(tree, dict) else ""
        except RecursionError:          # e.g. &a [*a]: a value holding itself
            refuse = "a value that holds itself or nests beyond Python's recursion limit"
        what = text if len(text) <= 120 else text[:100] + f"... ({len(text)} chars)"
        out.append(Case("set", f"--set {what}", [*rtctl, "check", str(default), "--set", text], refuse))
    return out


# --------------------------------------------------------- weights probe
def write_npz(path: Path, arrays: dict) -> None:
    with open(path, "wb") as f:
        np.savez(f, **arrays)


def write_zip_bomb(path: Path, arrays: dict, bomb: str, size: int = 1 << 30) -> None:
    """A valid-looking .npz whose member ``bomb`` inflates to ``size`` bytes of zeros, written in
    1 MiB chunks (never held in memory); the archive itself is about 1 MB."""
    with zipfile.ZipFile(path, "w", zipfile.ZIP_DEFLATED) as zf:
        for key, value in arrays.items():
            if key != bomb:
                with zf.open(key + ".npy", "w") as f:
                    np.lib.format.write_array(f, np.asanyarray(value), allow_pickle=False)
        with zf.open(bomb + ".npy", "w", force_zip64=True) as f:
            np.lib.format.write_array_header_1_0(f, {"descr": "<f8", "fortran_order": False, "shape": (size // 8,)})
            chunk = bytes(1 << 20)
            for _ in range(size >> 20):
                f.write(chunk)


class WeightsCases:
    """Damaged, foreign and hostile weights files for `rtctl run --load-weights` on the default run."""

    def __init__(self, rng: random.Random, folder: Path, saved: dict[str, Path], rtctl: list[str]):
        self.rng, self.folder, self.saved, self.rtctl = rng, folder, saved, rtctl
        self.real = saved["arm_a"]
        self.data = self.real.read_bytes()
        with np.load(self.real, allow_pickle=False) as archive:
            self.arrays = {key: archive[key] for key in archive.files}
        self.reference = {k: v for k, v in self.arrays.items() if k != "__meta__"}
        self.robot = json.loads(str(self.arrays["__meta__"]))["robot"]
        self.count = 0

    def path(self, suffix=".npz") -> Path:
        self.count += 1
        return self.folder / f"w{self.count:04d}{suffix}"

    def case(self, what: str, path: Path) -> Case:
        return Case("weights", what, [*self.rtctl, "run", "--duration", RUN_DURATION, "--load-weights", str(path)],
                    weights_refusal(path, self.reference, self.robot))

    def edited(self, what: str, **changes) -> Case:
        """The real file with ``changes`` (joint0__w1=... for joint0.w1; None: removed)."""
        arrays = dict(self.arrays)
        for key, value in changes.items():
            key = key if key == "__meta__" else key.replace("__", ".")
            if value is None:
                del arrays[key]
            else:
                arrays[key] = value
        path = self.path()
        write_npz(path, arrays)
        return self.case(what, path)

    def cases(self, n: int) -> list[Case]:
        fixed = self.fixed()
        if n <= len(fixed):
            return sorted(self.rng.sample(fixed, n), key=fixed.index)
        return fixed + [self.random_damage() for _ in range(n - len(fixed))]

    def random_damage(self) -> Case:
        rng, data = self.rng, bytearray(self.data)
        path = self.path()
        if rng.random() < 0.5:
            cut = rng.randrange(1, len(data))
            path.write_bytes(bytes(data[:cut]))
            return self.case(f"truncated at byte {cut} of {len(data)}", path)
        spots = sorted(rng.sample(range(len(data)), rng.choice((1, 1, 2, 8))))
        for i in spots:
            data[i] ^= rng.randrange(1, 256)
        path.write_bytes(bytes(data))
        return self.case(f"bytes flipped at {spots}", path)

    def fixed(self) -> list[Case]:
        meta = self.arrays["__meta__"]
        w1 = self.arrays["joint0.w1"]
        out = []
        path = self.path()
        path.write_bytes(b"")
        out.append(self.case("emptied (0 bytes)", path))
        path = self.path()
        with open(path, "wb") as f:
            np.save(f, w1)
        out.append(self.case("a bare .npy under a .npz name", path))
        path = self.path(".npy")
        np.save(path, w1)
        out.append(self.case("a bare .npy", path))
        out.append(self.edited("__meta__ not JSON", __meta__=np.array("{not json")))
        out.append(self.edited("__meta__ a JSON list", __meta__=np.array("[1, 2]")))
        out.append(self.edited("__meta__ a JSON string", __meta__=np.array('"dnbs"')))
        out.append(self.edited("__meta__ an int array", __meta__=np.arange(3)))
        out.append(self.edited("__meta__ missing", __meta__=None))
        out.append(self.edited("__meta__ n_joints as a string",
                               __meta__=np.array(json.dumps({**json.loads(str(meta)), "n_joints": "2"}))))
        out.append(self.edited("__meta__ robot missing", __meta__=np.array(json.dumps(
            {k: v for k, v in json.loads(str(meta)).items() if k != "robot"}))))
        out.append(self.edited("__meta__ a 1 MB string", __meta__=np.array(str(meta) + " " * 1_000_000)))
        out.append(self.edited("w1 a string array", joint0__w1=np.array(["a", "b", "c"])))
        out.append(self.edited("w1 a numeric string array", joint0__w1=np.array(["1.0", "2.0", "3.0"])))
        out.append(self.edited("w1 a bytes array", joint0__w1=np.array([b"a", b"b", b"c"])))
        out.append(self.edited("w1 complex", joint0__w1=w1.astype(complex) + 1j))
        out.append(self.edited("w1 a structured array", joint0__w1=np.zeros(3, dtype=[("a", "f8"), ("b", "i4")])))
        out.append(self.edited("w1 bool", joint0__w1=np.ones(3, dtype=bool)))
        out.append(self.edited("w1 big-endian (accepted is right)", joint0__w1=w1.astype(">f8")))
        out.append(self.edited("NaN weights", joint0__w1=np.full_like(w1, np.nan)))
        out.append(self.edited("inf in P2", joint1__P2=np.full_like(self.arrays["joint1.P2"], np.inf)))
        out.append(self.edited("w1 1e308 (finite)", joint0__w1=np.full_like(w1, 1e308)))
        out.append(self.edited("w1 of another shape", joint0__w1=np.zeros(4)))
        out.append(self.edited("w1 0-d", joint0__w1=np.array(1.0)))
        out.append(self.edited("P1 1-d", joint0__P1=np.zeros(9)))
        out.append(self.edited("w2 missing", joint1__w2=None))
        out.append(self.edited("an extra array", extra=np.zeros(3)))
        out.append(self.edited("E1 other exponents", joint0__E1=self.arrays["joint0.E1"] + 1))
        out.append(self.edited("E2 huge exponents", joint0__E2=np.full_like(self.arrays["joint0.E2"], 2 ** 62)))
        path = self.path()
        with zipfile.ZipFile(path, "w") as zf:
            zf.writestr("readme.txt", "not numpy")
        out.append(self.case("a zip of a text file", path))
        path = self.path()
        with zipfile.ZipFile(path, "w") as zf:
            for key, value in self.arrays.items():
                buf = io.BytesIO()
                np.lib.format.write_array(buf, value)
                zf.writestr("../" + key + ".npy" if key == "joint0.w1" else key + ".npy", buf.getvalue())
        out.append(self.case("a member named ../joint0.w1.npy", path))
        path = self.path()
        with zipfile.ZipFile(path, "w") as zf:
            for key, value in self.arrays.items():
                buf = io.BytesIO()
                np.lib.format.write_array(buf, value)
                raw = buf.getvalue()
                zf.writestr(key + ".npy", raw[:-8] if key == "joint0.P1" else raw)
        out.append(self.case("P1's data 8 bytes short of its header's shape", path))
        path = self.path()
        write_npz(path, {**self.arrays, "joint0.w1": np.array([{"a": 1}, None, 3], dtype=object)})
        out.append(self.case("w1 an object array (pickle)", path))
        path = self.path()
        write_zip_bomb(path, self.arrays, "joint0.w1")
        out.append(self.case("zip bomb: w1 inflates to 1 GiB", path))
        path = self.path()
        write_zip_bomb(path, self.arrays, "padding")
        out.append(self.case("zip bomb: an extra member inflates to 1 GiB", path))
        for robot, what in (("pelican", "another robot's weights (config/pelican.yaml's)"),
                            ("three_link", "a three-link arm's weights"), ("pid", "a PID controller's state")):
            if robot in self.saved:
                out.append(self.case(what, self.saved[robot]))
        path = self.path()
        os.mkfifo(path)
        out.append(self.case("a FIFO (no writer)", path))
        path = self.path()
        path.mkdir()
        out.append(self.case("a directory", path))
        out.append(self.case("no file", self.path()))
        out.append(self.case("/dev/zero", Path("/dev/zero")))
        out.append(self.case("/dev/null", Path("/dev/null")))
        path = self.path()
        path.write_bytes(bytes(self.rng.randrange(256) for _ in range(4096)))
        out.append(self.case("random bytes", path))
        path = self.path()
        path.write_bytes(b"PK\x03\x04" + bytes(60))
        out.append(self.case("a zip signature and zeros", path))
        return out


def save_reference_weights(rtctl: list[str], folder: Path, config_dir: Path, timeout: float) -> dict[str, Path]:
    """Weights saved by real runs: arm A (the default run), and foreign ones to load into it."""
    runs = {"arm_a": [], "pelican": [str(config_dir / "pelican.yaml")],
            "three_link": [str(config_dir / "three_link.yaml")],
            "pid": ["--set", f"controller={config_dir / 'controllers' / 'pid.yaml'}"]}
    saved = {}
    for name, args in runs.items():
        path = folder / f"saved_{name}.npz"
        done = subprocess.run([*rtctl, "run", *args, "--duration", "0.2", "--save-weights", str(path)], cwd=folder,
                              stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True, timeout=timeout * 6,
                              check=False)
        if done.returncode == 0 and path.is_file():
            saved[name] = path
        else:
            print(f"(no {name} weights: {done.stderr.strip().splitlines()[-1:] or done.returncode})", file=sys.stderr)
    if "arm_a" not in saved:
        raise SystemExit("fuzz_inputs: `rtctl run --save-weights` made no weights file; cannot fuzz weights")
    return saved


# ---------------------------------------------------------- status probe
SNAPSHOT = json.dumps({"state": "running", "ticks": 1, "uptime_s": 0.1, "fault": None, "overruns": 0,
                       "timing": {}, "joints": []}).encode() + b"\n"
WRONG_SHAPES = (b'{"state": "running"}\n', b"[1, 2, 3]\n", b'"running"\n', b"null\n",
                (b'{"state": "r", "ticks": "many", "uptime_s": "long", "overruns": 0, "fault": null, '
                 b'"timing": {}, "joints": []}\n'),
                (b'{"state": "r", "ticks": 1, "uptime_s": 1.0, "overruns": 0, "fault": {"reason": "x"}, '
                 b'"timing": {"loop": {"n": 1}}, "joints": [{}]}\n'), b"NaN\n")
STATUS_KINDS = {"accept_close": "accepts and closes at once", "silent": "accepts, never answers",
                "non_json": "answers non-JSON", "drip": "", "huge": "", "wrong_shape": "",
                "regular_file": "a regular file at the path", "directory": "a directory at the path",
                "nothing": "nothing at the path", "refuses": "a socket that refuses (bound, not listening)"}


class MisbehavingServer(threading.Thread):
    """A Unix stream socket at ``path`` that answers each connection badly, in the way ``kind`` names."""

    def __init__(self, path: str, kind: str, payload: bytes = b""):
        super().__init__(daemon=True)
        self.path, self.kind, self.payload = path, kind, payload
        self.stopping = threading.Event()
        self.sock = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        self.sock.bind(path)
        self.sock.listen(8)
        self.sock.settimeout(0.2)

    def run(self) -> None:
        while not self.stopping.is_set():
            try:
                conn, _ = self.sock.accept()
            except TimeoutError:
                continue
            except OSError:
                return
            with conn:
                try:
                    self.answer(conn)
                except OSError:
                    pass                # the client went away: what it did is the case's result

    def answer(self, conn: socket.socket) -> None:
        if self.kind == "silent":
            self.stopping.wait()
        elif self.kind == "drip":
            for i in range(len(self.payload)):
                if self.stopping.wait(1.0):
                    return
                conn.sendall(self.payload[i:i + 1])
        elif self.kind in ("non_json", "huge", "wrong_shape"):
            conn.sendall(self.payload)

    def stop(self) -> None:
        self.stopping.set()
        self.join(timeout=5)
        self.sock.close()


def status_cases(rng: random.Random, n: int, folder: Path, rtctl: list[str]) -> list[Case]:
    out = []
    for i in range(n):
        kind = list(STATUS_KINDS)[i % len(STATUS_KINDS)]
        variant = i // len(STATUS_KINDS)
        d = folder / f"s{i:03d}"
        d.mkdir(parents=True)
        path = d / "status.sock"
        payload, what = b"", STATUS_KINDS[kind]
        if kind == "non_json":
            payload = (b"\x89PNG\r\n\x1a\n garbage {not json\n", b"{\"state\": \"running\", \"ticks\": 1",
                       bytes(rng.randrange(256) for _ in range(512)))[variant % 3]
        elif kind == "drip":
            payload = SNAPSHOT
            what = f"drip: a valid snapshot ({len(payload)} bytes) one byte a second"
        elif kind == "huge":
            size = (32 << 20) * (1 + variant % 2)
            payload = b'{"state": "' + b"a" * size + b'"}\n'
            what = f"huge: a {size >> 20} MiB reply"
        elif kind == "wrong_shape":
            payload = WRONG_SHAPES[variant % len(WRONG_SHAPES)]
            what = f"wrong shape: {payload.strip().decode()[:60]}"
        elif kind == "regular_file":
            path.write_text("not a socket\n")
        elif kind == "directory":
            path.mkdir()
        elif kind == "refuses":
            s = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
            s.bind(str(path))           # bound, never listening, closed: connect() is refused
            s.close()
        server = {"kind": kind, "payload": payload} if kind in ("accept_close", "silent", "non_json", "drip", "huge",
                                                                 "wrong_shape") else None
        argv = [*rtctl, "status", "--socket", str(path)] + (["--json"] if variant % 2 else [])
        out.append(Case("status", what + (" (--json)" if variant % 2 else ""), argv, server=server))
    return out


# ------------------------------------------------------------------ running
def classify(code: int | None, stderr: str, refuse: str) -> str:
    if code is None:
        return "hang"
    if "Traceback" in stderr:
        return "traceback"
    if code == 0:
        return "nonsense" if refuse else "accepted"
    lines = [line for line in stderr.splitlines() if line.strip()]
    if code in (1, 2, 3) and len(lines) == 1 and lines[0].startswith(("rtctl: error:", "rtctl: stopped on fault:")):
        return "clean"
    return "other"


def run_case(case: Case, cwd: Path, timeout: float) -> Result:
    """Run ``case`` to its end or to ``timeout`` s (then kill its whole session: a hang)."""
    server = None
    if case.server is not None:
        server = MisbehavingServer(case.argv[case.argv.index("--socket") + 1], **case.server)
        server.start()
    # The child calls only this C function between fork and exec: no Python-level lock another thread of
    # this script might hold at the fork, so preexec_fn is safe here despite the threads.
    limit = functools.partial(resource.setrlimit, resource.RLIMIT_AS, (MEMORY_LIMIT, MEMORY_LIMIT))
    started = time.monotonic()
    with tempfile.TemporaryFile(dir=cwd) as err:
        proc = subprocess.Popen(case.argv, cwd=cwd, stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=err,
                                preexec_fn=limit, start_new_session=True)  # noqa: PLW1509
        try:
            code = proc.wait(timeout=timeout)
        except subprocess.TimeoutExpired:
            code = None
            os.killpg(proc.pid, signal.SIGKILL)      # the session this case's process leads: it and its children
            proc.wait()
        finally:
            if server is not None:
                server.stop()
        seconds = time.monotonic() - started
        err.seek(0)
        stderr = err.read(1 << 20).decode("utf-8", "replace")
    lines = [line for line in stderr.splitlines() if line.strip()]
    return Result(case.probe, case.what, case.argv, classify(code, stderr, case.refuse), code,
                  lines[0][:300] if lines else "", lines[-1][:300] if lines else "", round(seconds, 2), case.refuse)


def run_all(cases: list[Case], cwd: Path, timeout: float, jobs: int, progress: bool) -> list[Result]:
    done = [0]
    lock = threading.Lock()

    def one(case: Case) -> Result:
        result = run_case(case, cwd, timeout)
        with lock:
            done[0] += 1
            if progress and (done[0] % 25 == 0 or done[0] == len(cases)):
                print(f"  {done[0]}/{len(cases)} cases", file=sys.stderr, flush=True)
        return result

    with ThreadPoolExecutor(max_workers=jobs) as pool:
        return list(pool.map(one, cases))


def run_subset(checked: list[tuple[Case, Result]], n: int, rng: random.Random, rtctl: list[str]) -> list[Case]:
    """`rtctl run FILE --duration 0.05` for up to ``n`` of the simulated-backend files check accepted
    (not the real-time clock ones: a mutated SCHED_FIFO spinner would take a core from everyone here)."""
    eligible = [case for case, result in checked if result.exit == 0 and case.runnable]
    chosen = sorted(rng.sample(range(len(eligible)), min(n, len(eligible))))
    return [Case("config", "run: " + eligible[i].what, [*rtctl, "run", eligible[i].path, "--duration", RUN_DURATION],
                 run_refusal(eligible[i].refuse)) for i in chosen]


def run_refusal(refuse: str) -> str:
    """The check case's rule as it stands for the run: --duration replaces loop.duration."""
    return "" if refuse.startswith("loop.duration") else refuse


# ------------------------------------------------------------------ report
def table(results: list[Result], probes) -> dict:
    counts = {}
    for probe in probes:
        mine = [r for r in results if r.probe == probe]
        counts[probe] = {"cases": len(mine), **{o: sum(r.outcome == o for r in mine) for o in OUTCOMES}}
        counts[probe]["accepted"] += counts[probe]["nonsense"]      # nonsense is a kind of accepted
    return counts


def format_table(counts: dict) -> str:
    head = ("| probe | cases | clean one-line error | traceback | other unclean | hang | accepted "
            "| accepted but nonsense |")
    lines = [head, "|---|---|---|---|---|---|---|---|"]
    for probe, c in counts.items():
        nonsense = "-" if probe == "status" else str(c["nonsense"])
        lines.append(f"| {TITLES[probe]} | {c['cases']} | {c['clean']} | {c['traceback']} | {c['other']} "
                     f"| {c['hang']} | {c['accepted']} | {nonsense} |")
    return "\n".join(lines)


def format_unclean(results: list[Result]) -> str:
    lines = []
    for r in results:
        if r.outcome in ("clean", "accepted"):
            continue
        shown = r.first_line
        if r.outcome == "traceback" and r.last_line != r.first_line:
            shown += f" ... {r.last_line}"
        if r.outcome == "nonsense":
            shown = f"accepted; should refuse: {r.refuse}"
        cmd = " ".join(a if len(a) < 200 and a.isprintable() and " " not in a else repr(a[:200]) for a in r.argv[1:])
        lines.append(f"[{r.probe}] {r.outcome} exit={r.exit} {r.seconds:.1f}s: {r.what}\n    {shown}\n    rtctl {cmd}")
    return "\n".join(lines)


def find_rtctl() -> str:
    beside = Path(sys.executable).with_name("rtctl")
    return str(beside) if beside.exists() else (shutil.which("rtctl") or "rtctl")


def installed_config() -> Path:
    from importlib import resources
    return Path(str(resources.files("rtctl.bundled_config")))


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--seed", type=int, default=1, help="seed of every generator (default 1)")
    p.add_argument("--json", metavar="PATH", help="write the table and every case's result as JSON")
    p.add_argument("--list", action="store_true", help="print each case that is neither clean nor plainly accepted")
    p.add_argument("--cases-config", type=int, default=150, help="config files to check (default 150)")
    p.add_argument("--runs", type=int, default=40, help="of those check accepts, how many to run too (default 40)")
    p.add_argument("--cases-set", type=int, default=60, help="--set cases (default 60)")
    p.add_argument("--cases-weights", type=int, default=50, help="weights files (default 50)")
    p.add_argument("--cases-status", type=int, default=10, help="misbehaving status servers (default 10)")
    p.add_argument("--timeout", type=float, default=20.0, help="s a case may take before it is a hang (default 20)")
    p.add_argument("--jobs", type=int, default=2, help="cases run at once (default 2)")
    p.add_argument("--probe", action="append", choices=PROBES, help="only this probe (repeatable; default all)")
    p.add_argument("--rtctl", default=find_rtctl(), help="the rtctl command (default: the one beside this Python)")
    p.add_argument("--config-dir", type=Path, help="the shipped run files (default: the installed rtctl's)")
    p.add_argument("--workdir", type=Path, help="keep the case files here (default: a temporary folder, removed)")
    args = p.parse_args()
    probes = args.probe or list(PROBES)
    rtctl = [args.rtctl]
    config_dir = args.config_dir or installed_config()
    # one generator per probe, so one probe's count does not move the others' cases
    rngs = {probe: random.Random(f"{args.seed}:{probe}") for probe in (*PROBES, "runs")}
    if args.workdir:
        args.workdir.mkdir(parents=True, exist_ok=True)
        work = Path(tempfile.mkdtemp(prefix="fuzz-", dir=args.workdir))
    else:
        work = Path(tempfile.mkdtemp(prefix="rtctl-fuzz-"))  # short: Unix socket paths take 107 bytes
    started = time.monotonic()
    try:
        print(f"fuzzing {args.rtctl} (configs from {config_dir}) in {work}, seed {args.seed}", file=sys.stderr)
        results = []
        if "config" in probes:
            gen = ConfigCases(rngs["config"], config_dir, work / "config", rtctl)
            cases = gen.cases(args.cases_config)
            print(f"config: {len(cases)} files", file=sys.stderr)
            checked = run_all(cases, work, args.timeout, args.jobs, True)
            results += checked
            runs = run_subset(list(zip(cases, checked)), args.runs, rngs["runs"], rtctl)
            print(f"config: {len(runs)} runs of files check accepted", file=sys.stderr)
            results += run_all(runs, work, args.timeout, args.jobs, True)
        if "set" in probes:
            cases = set_cases(rngs["set"], args.cases_set, schema_keys(rtctl, work), config_dir / "default.yaml",
                              rtctl)
            print(f"set: {len(cases)} overrides", file=sys.stderr)
            results += run_all(cases, work, args.timeout, args.jobs, True)
        if "weights" in probes:
            (work / "weights").mkdir()
            saved = save_reference_weights(rtctl, work / "weights", config_dir, args.timeout)
            cases = WeightsCases(rngs["weights"], work / "weights", saved, rtctl).cases(args.cases_weights)
            print(f"weights: {len(cases)} files", file=sys.stderr)
            results += run_all(cases, work, args.timeout, args.jobs, True)
        if "status" in probes:
            cases = status_cases(rngs["status"], args.cases_status, work / "status", rtctl)
            print(f"status: {len(cases)} servers", file=sys.stderr)
            results += run_all(cases, work, args.timeout, args.jobs, True)
    finally:
        if not args.workdir:
            shutil.rmtree(work, ignore_errors=True)
    counts = table(results, probes)
    print(format_table(counts))
    print(f"\n{len(results)} cases in {time.monotonic() - started:.0f} s (clean + traceback + other + hang + accepted "
          f"= cases; nonsense is part of accepted); a hang is a case still going after {args.timeout:g} s; "
          f"address space limit {MEMORY_LIMIT >> 30} GiB per case")
    if args.list:
        kept = "" if args.workdir else " (the case files are gone: rerun with the same --seed and --workdir DIR)"
        print(f"\nunclean cases{kept}:\n" + (format_unclean(results) or "(none)"))
    if args.json:
        with open(args.json, "w") as f:
            json.dump({"seed": args.seed, "timeout_s": args.timeout, "rtctl": args.rtctl,
                       "config_dir": str(config_dir), "table": counts,
                       "cases": [r.__dict__ for r in results]}, f, indent=1)
    return 0


if __name__ == "__main__":
    sys.exit(main())
