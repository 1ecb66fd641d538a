"""Hostile run files and --set values: each is refused in one line naming where, or loads and builds.

The YAML a run file may hold is bounded (size, nesting, what aliases copy) and limited to what the
schema uses (no merge keys, no tags but the standard scalar ones, string keys); a section or a
``file`` key naming a FIFO, a device or a directory is refused before it is opened.  Every number
has a range the code behind it can honour.  The mutation tests throw hostile values at every key
of the shipped run files and accept only a load, a ConfigError/TrajectoryError, or, from the deep
check (``runner.build``), an RtctlError.
"""
from __future__ import annotations

import os
import re
import subprocess
import textwrap
from pathlib import Path

import pytest
import yaml
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from rtctl.model.errors import ConfigError, RtctlError, TrajectoryError
from rtctl.runtime import runner
from rtctl.runtime.config import SECTIONS, load_run
from rtctl.tools.emulate import EMULATORS, emulator_options

from support import CONFIG, RTCTL

BASE = textwrap.dedent(f"""\
    robot: {CONFIG}/robots/arm_a.yaml
    driver: {{backend: analytic}}
    controller: {CONFIG}/controllers/pid.yaml
    trajectory: {CONFIG}/trajectories/paper.yaml
    """)
FIRST_EXTRA_LINE = BASE.count("\n") + 1     # where a case's own lines start


def alias_bomb() -> str:
    """Billion laughs: nine levels of nine aliases each, 9^9 strings once expanded."""
    lines = ["extra:", '  l0: &l0 ["lol", "lol", "lol", "lol", "lol", "lol", "lol", "lol", "lol"]']
    for level in range(1, 10):
        lines.append(f"  l{level}: &l{level} [" + ", ".join([f"*l{level - 1}"] * 9) + "]")
    return "\n".join(lines) + "\n"


# name -> (what follows BASE, a fragment of the one-line refusal)
HOSTILE_YAML = {
    "alias-bomb": (alias_bomb(), "aliases copy more than"),
    "recursive-alias": ("loop: &loop {period: [*loop]}\n", "recursive alias"),
    "deep-nesting": ("name: " + "[" * 200 + "]" * 200 + "\n", "nested deeper than 32 levels"),
    "deep-block-nesting": ("".join("  " * i + f"k{i}:\n" for i in range(40)) + "  " * 40 + "v: 1\n",
                           "nested deeper than 32 levels"),
    "merge-key": ("base: &base {period: 0.001}\nloop:\n  <<: *base\n", "merge keys (<<) are not supported"),
    "python-tag": ("name: !!python/object/apply:os.system [echo owned]\n",
                   "tag !!python/object/apply:os.system is not supported"),
    "custom-tag": ("name: !foo bar\n", "tag !foo is not supported"),
    "non-string-key": ("loop: {1: 0.001}\n", "key 1 is not a name"),
    "bad-explicit-int": ("loop: {period: !!int abc}\n", "cannot read 'abc' as !!int"),
    "second-document": ("---\nname: two\n", "a second YAML document"),
}


def write(tmp_path: Path, body: str, name: str = "run.yaml") -> Path:
    path = tmp_path / name
    path.write_text(BASE + body)
    return path


def check(path: Path, *args: str) -> subprocess.CompletedProcess:
    """``rtctl check``; the timeout bounds a hang (an expansion, a blocked read) without timing anything."""
    return subprocess.run([*RTCTL, "check", str(path), *args], capture_output=True, text=True, timeout=120)


def one_line_error(result: subprocess.CompletedProcess) -> str:
    assert result.returncode == 2, result.stderr
    assert "Traceback" not in result.stderr
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1, result.stderr
    return lines[0]


def line_of(message: str, path: Path) -> int:
    """The LINE of a message ``PATH:LINE: KEY.PATH: problem``."""
    match = re.match(rf"{re.escape(str(path))}:(\d+): \S+: ", message)
    assert match, message
    return int(match.group(1))


# ============================================================== hostile YAML
@pytest.mark.parametrize("case", HOSTILE_YAML, ids=str)
def test_hostile_yaml_is_refused_by_rtctl_check_in_one_line_naming_file_and_line(tmp_path, case):
    body, fragment = HOSTILE_YAML[case]
    path = write(tmp_path, body)
    message = one_line_error(check(path))
    assert message.startswith("rtctl: error: ")
    assert line_of(message.removeprefix("rtctl: error: "), path) >= FIRST_EXTRA_LINE
    assert fragment in message


@pytest.mark.parametrize("case", HOSTILE_YAML, ids=str)
def test_hostile_yaml_is_refused_by_load_run_naming_file_and_line(tmp_path, case):
    body, fragment = HOSTILE_YAML[case]
    path = write(tmp_path, body)
    with pytest.raises(ConfigError) as info:
        load_run(path)
    message = str(info.value)
    assert "\n" not in message
    assert line_of(message, path) >= FIRST_EXTRA_LINE
    assert fragment in message


def test_a_config_file_over_one_mebibyte_is_refused_before_it_is_parsed(tmp_path):
    path = write(tmp_path, "name: big\n" + "#" * (2 << 20) + "\n")
    assert path.stat().st_size > 1 << 20
    message = one_line_error(check(path))
    assert message == f"rtctl: error: {path}: config file is larger than 1 MiB"


def test_an_included_section_over_one_mebibyte_names_the_file_and_line_that_include_it(tmp_path):
    (tmp_path / "big.yaml").write_text("period: 0.001\n" + "#" * (2 << 20) + "\n")
    path = write(tmp_path, "loop: big.yaml\n")
    with pytest.raises(ConfigError) as info:
        load_run(path)
    assert str(info.value) == f"{path}:{FIRST_EXTRA_LINE}: loop: {tmp_path / 'big.yaml'}: " \
                              f"config file is larger than 1 MiB"


def test_an_alias_within_the_bound_is_a_copy_an_override_changes_in_one_place():
    # dnbs_paper.yaml anchors one network (&paper_net) and aliases it three times
    cfg = load_run(CONFIG / "default.yaml", ["controller=" + str(CONFIG / "controllers/dnbs_paper.yaml"),
                                             "controller.joints.1.u.eta=0.25"])
    joints = cfg.controller.params.joints
    assert joints[1].u.eta == 0.25
    assert joints[0].alpha.eta == joints[0].u.eta == joints[1].alpha.eta != 0.25


@pytest.mark.parametrize("value, fragment", [
    ("&a [*a]", "recursive alias"),
    ("*nowhere", "names no anchor"),
    ("!!python/object/apply:os.system [echo owned]", "is not supported"),
    ("{<<: {a: 1}}", "merge keys (<<) are not supported"),
    ("[" * 40 + "]" * 40, "nested deeper than 32 levels"),
], ids=["recursive-alias", "undefined-alias", "python-tag", "merge-key", "deep-nesting"])
def test_a_hostile_set_value_is_refused_naming_the_set(tmp_path, value, fragment):
    with pytest.raises(ConfigError) as info:
        load_run(write(tmp_path, ""), [f"name={value}"])
    message = str(info.value)
    assert message.startswith(f"--set name={value}: name")
    assert fragment in message and "\n" not in message


# ====================================================== files that are not files
@pytest.fixture
def fifo(tmp_path) -> Path:
    path = tmp_path / "fifo.yaml"
    os.mkfifo(path)       # nobody ever writes to it: opening it to read would wait for ever
    return path


def test_a_fifo_as_the_run_file_is_refused_without_being_opened(fifo):
    message = one_line_error(check(fifo))
    assert message == f"rtctl: error: {fifo}: cannot read config file: a FIFO, not a regular file"


def test_a_fifo_as_a_section_is_refused_naming_the_line_that_names_it(tmp_path, fifo):
    path = tmp_path / "run.yaml"
    path.write_text(BASE.replace(f"{CONFIG}/robots/arm_a.yaml", str(fifo)))
    message = one_line_error(check(path))
    assert message == f"rtctl: error: {path}:1: robot: {fifo}: cannot read config file: a FIFO, not a regular file"


def test_a_directory_as_a_section_is_refused_by_its_type(tmp_path):
    path = write(tmp_path, "loop: .\n")
    message = one_line_error(check(path))
    assert message.startswith(f"rtctl: error: {path}:{FIRST_EXTRA_LINE}: loop: ")
    assert message.endswith("cannot read config file: a directory, not a regular file")


def test_a_device_as_a_section_is_refused_without_being_read(tmp_path):
    path = write(tmp_path, "loop: /dev/zero\n")        # endless: reading it would fill the memory
    message = one_line_error(check(path))
    assert message == (f"rtctl: error: {path}:{FIRST_EXTRA_LINE}: loop: /dev/zero: cannot read config file: "
                       f"a character device, not a regular file")


def test_a_fifo_as_a_trajectory_file_is_refused_before_the_table_is_read(tmp_path, fifo):
    path = tmp_path / "run.yaml"
    path.write_text(BASE.replace(f"{CONFIG}/trajectories/paper.yaml", "{type: table, file: fifo.yaml}"))
    message = one_line_error(check(path))
    assert message == f"rtctl: error: {path}:4: trajectory.file: {fifo}: a FIFO, not a regular file"


def test_a_path_with_a_nul_is_refused_naming_it(tmp_path):
    with pytest.raises(ConfigError) as info:
        load_run(str(tmp_path / "run\0.yaml"))
    assert str(info.value) == f"{tmp_path}/run\\x00.yaml: a path cannot contain a NUL character"


def test_a_section_path_with_a_nul_is_refused_naming_the_line_that_names_it(tmp_path):
    path = write(tmp_path, 'loop: "loop\\0.yaml"\n')     # YAML's "\0" is a NUL character
    with pytest.raises(ConfigError) as info:
        load_run(path)
    assert str(info.value) == (f"{path}:{FIRST_EXTRA_LINE}: loop: {tmp_path}/loop\\x00.yaml: "
                               f"a path cannot contain a NUL character")


# ================================================= values the code cannot honour
@pytest.mark.parametrize("overrides, message", [
    (["loop.period=4.9e-324"], "loop.period: must be >= 0.0001 s"),
    (["loop.period=2.0"], "loop.period: must be <= 1.0 s"),
    (["loop.duration=1.0e+308"], "loop.duration: must be <= 10000000.0 s"),
    (["safe_stop.ramp_time=1.0e+308"], "safe_stop.ramp_time: must be <= 60.0 s"),
    (["robot.links.0.encoder_counts=9223372036854775808"], "robot.links[0].encoder_counts: must be <= 4294967296"),
    (["driver.seed=-1"], "driver.seed: must be >= 0"),
    (["driver.seed=18446744073709551616"], "driver.seed: must be <= 4294967295"),
    (["controller.seed=9223372036854775808"], "controller.seed: must be <= 4294967295"),
    (["driver.backend=[pymunk]"], "driver.backend: expected a name, got a list"),
    (["controller.type={dnbs: 1}"], "controller.type: expected a name, got a mapping"),
    (["trajectory.type=[paper]"], "trajectory.type: expected a name, got a list"),
    (['name="run\\0"'], "name: must not contain a NUL character"),
    (["driver.actuation_delay_ticks=1000000000"], "driver.actuation_delay_ticks: must be <= 1000"),
    (["driver.substeps=1000000000"], "driver.substeps: must be <= 1000"),
    (["driver.solver_iterations=1000000000"], "driver.solver_iterations: must be <= 1000"),
    (["robot.links.0.q_min=1.0", "robot.links.0.q_max=0.5"], "robot.links[0].q_max: must be > q_min (1.0), got 0.5"),
    (["robot.links.1.q_max=1.0e+308"], "robot.links[1].q_max: must be <= 100.0 rad"),
    (["trajectory.joints.0.c=1.0e+308"], "trajectory.joints[0].c: must be <= 100.0 rad"),
    (["trajectory.joints.1.b=-1.0e+308"], "trajectory.joints[1].b: must be >= -100.0 rad"),
    (["trajectory.joints.0.d=-1.0e+300"], "trajectory.joints[0].d: must be >= -1000000.0"),
    (["controller.joints.0.u.exponents=[[1000000000000, 0, 0]]"],
     "controller.joints[0].u.exponents[0][0]: must be <= 8"),
    (["controller.joints.0.alpha.init_scale=1.0e+308"], "controller.joints[0].alpha.init_scale: must be <= 1000000.0"),
    (["driver.initial_q=[1.0e+308, 0.0]"], "driver.initial_q[0]: must be <= 100.0 rad"),
    (["robot.payload=" + "9" * 400], "robot.payload: must be a number a float holds"),
    (["realtime.cpus=[4611686018427387904]"], "realtime.cpus[0]: must be <= 8191"),
], ids=lambda v: v[0] if isinstance(v, list) else None)
def test_a_value_the_code_cannot_honour_is_refused_naming_its_key(overrides, message):
    with pytest.raises(ConfigError) as info:
        load_run(CONFIG / "default.yaml", overrides)
    assert message in str(info.value)
    assert str(info.value).startswith(f"--set {overrides[-1]}: ")
    assert "\n" not in str(info.value)


def test_rtctl_check_refuses_a_value_out_of_its_range_in_one_line():
    message = one_line_error(check(CONFIG / "default.yaml", "--set", "driver.substeps=1000000000"))
    assert message == ("rtctl: error: --set driver.substeps=1000000000: driver.substeps: must be <= 1000, "
                       "got 1000000000")


# ================================================ mutations of the shipped runs
RUN_FILES = ("default.yaml", "can_udp.yaml", "mit_virtual.yaml", "three_link.yaml")


def composed(name: str) -> dict:
    """A shipped run file with every section it names as a file read in (the tree load_run validates)."""
    path = CONFIG / name
    tree = yaml.safe_load(path.read_text())
    for section, value in tree.items():
        if isinstance(value, str) and section in SECTIONS:
            tree[section] = yaml.safe_load((path.parent / value).read_text())
    return tree


def leaves(tree, path=()) -> list[tuple]:
    if isinstance(tree, dict):
        return [leaf for key, value in tree.items() for leaf in leaves(value, path + (key,))]
    if isinstance(tree, list) and tree:
        return [leaf for i, value in enumerate(tree) for leaf in leaves(value, path + (i,))]
    return [path]


TREES = {name: composed(name) for name in RUN_FILES}
# keys left at their defaults in the shipped files, which a hostile value may name too
DEFAULTED = [("driver", "seed"), ("driver", "substeps"), ("driver", "actuation_delay_ticks"),
             ("driver", "initial_q"), ("robot", "links", 0, "q_min"), ("robot", "links", 1, "dq_max"),
             ("safe_stop", "ramp_time"), ("realtime", "cpus"), ("controller", "seed"), ("trajectory", "type")]
TARGETS = [(name, path) for name, tree in TREES.items() for path in leaves(tree) + DEFAULTED]

SCALARS = st.one_of(
    st.sampled_from([1e308, -1e308, 5e-324, -5e-324, 1e12, -1e12, 1e7, 1e-4, 0.5, -1, 0, -0.0,
                     2 ** 31, 2 ** 32, 2 ** 63 - 1, 2 ** 63, 2 ** 64, -2 ** 63 - 1, 10 ** 30, 10 ** 400]),
    st.floats(), st.integers(min_value=-2 ** 70, max_value=2 ** 70), st.booleans(), st.none(),
    st.text(max_size=6), st.sampled_from(["a\0b", "", ".nan", "1e5", "pymunk", "dnbs", "paper", "/dev/zero", "."]))
VALUES = st.one_of(SCALARS, st.lists(SCALARS, max_size=3), st.dictionaries(st.text(max_size=4), SCALARS, max_size=2),
                   st.lists(st.lists(st.integers(min_value=-10, max_value=10 ** 13), max_size=3), max_size=2))
# YAML a value may be written as that no Python value dumps to
RAW = st.sampled_from([".nan", ".inf", "-.inf", "1e400", "1.0e+400", "0x7fffffffffffffffff", "0o777", "1:30",
                       "2001-13-45", "=", "~", "&a [*a]", "*nowhere", "!!python/object/apply:os.system [true]",
                       "!foo x", "{<<: {a: 1}}", "[" * 40 + "]" * 40, "{1: 2}", "!!int x", "!!float y",
                       "!!binary AAAA", '"a\\0b"', "!!str 12", "[&x 1, *x, *x]"])


def as_yaml(value) -> str:
    """``value`` as one line of flow YAML."""
    return yaml.safe_dump(value, default_flow_style=True, width=2 ** 31).removesuffix("\n...\n").strip()


HOSTILE = st.one_of(VALUES.map(as_yaml), RAW)


def loads_or_refuses(path: Path, overrides: list[str]) -> None:
    """What rtctl check does; only a one-line RtctlError may come out of it."""
    try:
        cfg = load_run(path, overrides)
    except (ConfigError, TrajectoryError) as exc:
        assert "\n" not in str(exc)
        return
    try:
        runner.build(cfg)
        if cfg.driver.name in EMULATORS:
            emulator_options(path, overrides, cfg.driver.name, cfg.robot.n_joints)
    except RtctlError as exc:
        assert "\n" not in str(exc)


@settings(max_examples=200, deadline=None)
@given(target=st.sampled_from(TARGETS), text=HOSTILE)
def test_a_hostile_set_value_on_any_key_is_loaded_or_refused_never_a_traceback(target, text):
    name, path = target
    loads_or_refuses(CONFIG / name, [".".join(map(str, path)) + "=" + text])


def replaced(tree, path: tuple, marker: str):
    """A copy of ``tree`` with the value at ``path`` (created if absent) replaced by ``marker``."""
    if not path:
        return marker
    head, rest = path[0], path[1:]
    if isinstance(tree, list):
        return [replaced(v, rest, marker) if i == head else v for i, v in enumerate(tree)]
    out = dict(tree) if isinstance(tree, dict) else {}
    out[head] = replaced(out.get(head, {}), rest, marker)
    return out


@settings(max_examples=200, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(target=st.sampled_from(TARGETS), text=HOSTILE)
def test_a_hostile_value_in_a_written_run_file_is_loaded_or_refused_never_a_traceback(tmp_path, target, text):
    name, path = target
    marker = "HOSTILE_VALUE_HERE"
    body = yaml.safe_dump(replaced(TREES[name], path, marker), default_flow_style=False, width=2 ** 31)
    run = tmp_path / "mutated.yaml"
    run.write_text(body.replace(marker, text))
    loads_or_refuses(run, [])
