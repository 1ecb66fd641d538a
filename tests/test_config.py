"""Run files load into typed objects; every bad input is one clear error naming where."""
from __future__ import annotations

import textwrap
from pathlib import Path

import pytest

from rtctl.model.errors import ConfigError
from rtctl.runtime import runner
from rtctl.runtime.config import load_run

REPO = Path(__file__).resolve().parents[1]
CONFIG = REPO / "config"


def write_run(tmp_path: Path, body: str, name: str = "run.yaml") -> Path:
    """A run file in tmp_path whose sections include the shipped robot, controller and trajectory."""
    text = textwrap.dedent(f"""\
        robot: {CONFIG}/robots/arm_a.yaml
        driver: {{backend: analytic}}
        controller: {CONFIG}/controllers/pid.yaml
        trajectory: {CONFIG}/trajectories/paper.yaml
        """) + textwrap.dedent(body)
    path = tmp_path / name
    path.write_text(text)
    return path


def error_of(path, overrides=()) -> str:
    with pytest.raises(ConfigError) as info:
        load_run(path, list(overrides))
    message = str(info.value)
    assert "\n" not in message
    return message


def test_default_config_loads_the_papers_experiment():
    cfg = load_run(CONFIG / "default.yaml")
    assert cfg.robot.name == "arm_a"
    assert cfg.robot.n_joints == 2
    assert cfg.loop.period == 0.0025
    assert cfg.loop.duration == 20.0
    assert cfg.controller.name == "dnbs"
    assert cfg.trajectory.name == "paper"
    assert cfg.driver.name == "pymunk"


def test_included_sections_are_read_relative_to_the_including_file(tmp_path):
    cfg = load_run(write_run(tmp_path, ""))
    assert cfg.robot.links[0].mass == pytest.approx(23.902)
    assert cfg.controller.name == "pid"


def test_set_overrides_a_nested_key_and_a_list_entry(tmp_path):
    cfg = load_run(write_run(tmp_path, ""), ["loop.duration=1.5", "robot.links.1.mass=4.5"])
    assert cfg.loop.duration == 1.5
    assert cfg.robot.links[1].mass == 4.5


def test_set_reaches_a_key_left_at_its_default(tmp_path):
    cfg = load_run(write_run(tmp_path, ""), ["robot.payload=2.0"])
    assert cfg.robot.payload == 2.0


def test_set_of_an_unknown_key_is_refused_naming_it(tmp_path):
    msg = error_of(write_run(tmp_path, ""), ["loop.perod=0.001"])
    assert "--set loop.perod=0.001" in msg
    assert "loop.perod" in msg and "unknown key" in msg


def test_set_of_a_list_entry_past_the_end_is_refused(tmp_path):
    msg = error_of(write_run(tmp_path, ""), ["robot.links.5.mass=1"])
    assert "robot.links" in msg and "no entry 5" in msg


def test_set_without_equals_sign_is_refused(tmp_path):
    assert "expected dotted.key=value" in error_of(write_run(tmp_path, ""), ["loop.period"])


def test_missing_file_names_the_file(tmp_path):
    msg = error_of(tmp_path / "nope.yaml")
    assert "nope.yaml" in msg and "not found" in msg


def test_unreadable_file_names_the_file(tmp_path):
    folder = tmp_path / "adir.yaml"
    folder.mkdir()
    assert "adir.yaml: cannot read" in error_of(folder)


def test_missing_included_file_names_it(tmp_path):
    path = tmp_path / "run.yaml"
    path.write_text("robot: robots/none.yaml\n")
    assert "none.yaml: config file not found" in error_of(path)


def test_invalid_yaml_names_file_and_line(tmp_path):
    path = tmp_path / "run.yaml"
    path.write_text("loop:\n  period: 0.0025\n  duration: [1, 2\n")
    msg = error_of(path)
    assert msg.startswith(f"{path}:")
    assert "invalid YAML" in msg


def test_unknown_key_names_path_and_line(tmp_path):
    path = write_run(tmp_path, "loop:\n  period: 0.0025\n  speed: 3\n")
    msg = error_of(path)
    assert f"{path}:7: loop.speed: unknown key 'speed'" in msg


def test_wrong_type_names_path_and_what_was_given(tmp_path):
    msg = error_of(write_run(tmp_path, "loop:\n  duration: fast\n"))
    assert "loop.duration: expected a number, got str 'fast'" in msg


def test_duplicate_key_is_refused(tmp_path):
    msg = error_of(write_run(tmp_path, "loop:\n  period: 0.001\n  period: 0.002\n"))
    assert "loop.period: duplicate key" in msg


def test_missing_required_key_is_named(tmp_path):
    path = tmp_path / "run.yaml"
    path.write_text(f"robot: {CONFIG}/robots/arm_a.yaml\ndriver: {{backend: analytic}}\n"
                    f"trajectory: {CONFIG}/trajectories/paper.yaml\n")
    assert "controller: missing required key" in error_of(path)


@pytest.mark.parametrize("override, key, bound", [
    ("robot.links.0.mass=-1.0", "robot.links[0].mass", "> 0"),
    ("loop.period=0", "loop.period", ">= 0.0001"),
    ("robot.links.1.torque_limit=0", "robot.links[1].torque_limit", "> 0"),
    ("robot.links.0.encoder_counts=0", "robot.links[0].encoder_counts", ">= 1"),
])
def test_out_of_range_values_are_refused_with_the_bound(tmp_path, override, key, bound):
    msg = error_of(write_run(tmp_path, ""), [override])
    assert f"{key}: must be {bound}" in msg
    assert f"--set {override}" in msg


def test_out_of_range_value_in_an_included_file_names_that_file_and_line(tmp_path):
    robot = (CONFIG / "robots/arm_a.yaml").read_text().replace("mass: 3.880", "mass: -3.880")
    (tmp_path / "robot.yaml").write_text(robot)
    path = tmp_path / "run.yaml"
    path.write_text(write_run(tmp_path, "").read_text().replace(f"{CONFIG}/robots/arm_a.yaml", "robot.yaml"))
    msg = error_of(path)
    line = next(i for i, text in enumerate(robot.splitlines(), 1) if "-3.880" in text)
    assert f"robot.yaml:{line}: robot.links[1].mass: must be > 0" in msg


def test_unknown_backend_is_refused_listing_the_known_ones(tmp_path):
    msg = error_of(write_run(tmp_path, ""), ["driver.backend=ethercat"])
    assert "driver.backend" in msg and "unknown driver backend 'ethercat'" in msg and "pymunk" in msg


def test_unknown_controller_type_is_refused(tmp_path):
    msg = error_of(write_run(tmp_path, ""), ["controller.type=lqr"])
    assert "controller.type" in msg and "unknown controller type 'lqr'" in msg


def test_an_integer_key_refuses_a_fraction(tmp_path):
    msg = error_of(write_run(tmp_path, ""), ["robot.links.0.encoder_counts=1000.5"])
    assert "expected an integer" in msg


def test_a_run_file_that_is_not_a_mapping_is_refused(tmp_path):
    path = tmp_path / "run.yaml"
    path.write_text("- 1\n- 2\n")
    assert "must be a mapping" in error_of(path)


@pytest.mark.parametrize("path", sorted(p for p in CONFIG.glob("*.yaml")), ids=lambda p: p.name)
def test_every_shipped_run_file_is_valid(path):
    load_run(path)


def test_a_number_yaml_reads_as_text_gets_a_hint_on_how_to_write_it(tmp_path):
    msg = error_of(write_run(tmp_path, "loop:\n  duration: 2e1\n"))
    assert "loop.duration: expected a number, got str '2e1'" in msg
    assert "write 2.0e+01" in msg


def test_a_run_shorter_than_one_period_is_refused():
    cfg = load_run(CONFIG / "default.yaml", ["loop.duration=0.001"])
    with pytest.raises(ConfigError, match=r"loop.duration: 0.001 s is shorter than one period \(0.0025 s\)"):
        runner.build(cfg)
