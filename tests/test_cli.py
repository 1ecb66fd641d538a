"""End-to-end runs of the ``rtctl`` command line, as a user types it."""
from __future__ import annotations

import csv
import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
from support import RTCTL

REPO = Path(__file__).resolve().parents[1]
CONFIG = REPO / "config"


def rtctl(*args: str, cwd: Path = REPO) -> subprocess.CompletedProcess:
    return subprocess.run([*RTCTL, *args], cwd=cwd, capture_output=True, text=True, timeout=600)


def assert_one_line_error(result: subprocess.CompletedProcess, *fragments: str) -> None:
    assert result.returncode == 2, result.stderr
    assert "Traceback" not in result.stderr
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1, result.stderr
    assert lines[0].startswith("rtctl: error: ")
    for fragment in fragments:
        assert fragment in lines[0]


def test_check_accepts_the_default_config():
    result = rtctl("check", "config/default.yaml")
    assert result.returncode == 0, result.stderr
    assert "ok" in result.stdout


def test_run_prints_the_table_beside_the_papers_and_writes_the_summary(tmp_path):
    summary_path = tmp_path / "summary.json"
    result = rtctl("run", "--duration", "0.5", "--summary-json", str(summary_path))
    assert result.returncode == 0, result.stderr
    assert "Table 1" in result.stdout and "4.1611e-05" in result.stdout
    summary = json.loads(summary_path.read_text())
    assert summary["ticks"] == 200
    assert summary["period_s"] == 0.0025
    assert summary["faults"] == []
    assert len(summary["joints"]) == 2
    for joint in summary["joints"]:
        assert set(joint) >= {"rms", "ms", "max_abs_err", "max_abs_tau", "sat_fraction"}
        assert joint["ms"] == pytest.approx(joint["rms"] ** 2)


def test_run_writes_one_telemetry_row_per_tick_with_the_documented_columns(tmp_path):
    path = tmp_path / "tel.csv"
    result = rtctl("run", "--duration", "0.25", "--telemetry", str(path), "--set", "driver.backend=analytic")
    assert result.returncode == 0, result.stderr
    with path.open() as f:
        rows = list(csv.reader(f))
    header, body = rows[0], rows[1:]
    for i in (1, 2):
        for name in ("q{}_ref", "q{}_meas", "dq{}_meas", "q{}_true", "dq{}_true", "tau{}_cmd", "tau{}"):
            assert name.format(i) in header
    assert header[0] == "t"
    assert len(body) == 100
    assert float(body[1][0]) == pytest.approx(0.0025)


def test_run_on_a_three_link_arm(tmp_path):
    summary_path = tmp_path / "s.json"
    result = rtctl("run", "config/three_link.yaml", "--duration", "0.25", "--summary-json", str(summary_path))
    assert result.returncode == 0, result.stderr
    assert len(json.loads(summary_path.read_text())["joints"]) == 3


def test_missing_config_file_is_one_line_and_exit_2(tmp_path):
    assert_one_line_error(rtctl("run", str(tmp_path / "absent.yaml")), "absent.yaml", "not found")


def test_invalid_yaml_is_one_line_and_exit_2(tmp_path):
    bad = tmp_path / "bad.yaml"
    bad.write_text("loop: {period: [\n")
    assert_one_line_error(rtctl("check", str(bad)), "bad.yaml", "invalid YAML")


def test_set_of_a_key_that_does_not_exist_is_one_line_and_exit_2():
    assert_one_line_error(rtctl("run", "--set", "controller.no_such_key=1"), "controller.no_such_key", "unknown key")


def test_negative_mass_is_one_line_and_exit_2():
    assert_one_line_error(rtctl("check", "config/default.yaml", "--set", "robot.links.0.mass=-2"),
                          "robot.links[0].mass", "must be > 0")


def table_section(tmp_path: Path, csv_text: str) -> Path:
    (tmp_path / "table.csv").write_text(csv_text)
    section = tmp_path / "table.yaml"
    section.write_text("type: table\nfile: table.csv\n")
    return section


def test_table_with_bad_columns_is_one_line_and_exit_2(tmp_path):
    section = table_section(tmp_path, "t,q1,qq2\n0,0,0\n1,0.1,0.2\n")
    assert_one_line_error(rtctl("check", "config/default.yaml", "--set", f"trajectory={section}"), "table.csv")


def test_table_with_time_going_backwards_is_one_line_and_exit_2(tmp_path):
    section = table_section(tmp_path, "t,q1,q2\n0,0,0\n1,0.1,0.2\n0.5,0.2,0.3\n")
    assert_one_line_error(rtctl("check", "config/default.yaml", "--set", f"trajectory={section}"),
                          "table.csv", "line 4")


def test_non_positive_duration_is_one_line_and_exit_2():
    assert_one_line_error(rtctl("run", "--duration", "0"), "--duration")


def test_realtime_run_keeps_to_the_wall_clock(tmp_path):
    summary_path = tmp_path / "s.json"
    result = rtctl("run", "--realtime", "--duration", "0.5", "--set", "driver.backend=analytic",
                   "--set", "watchdogs.max_consecutive_overruns=100000", "--set", "watchdogs.overrun_threshold=100000",
                   "--summary-json", str(summary_path))
    assert result.returncode == 0, result.stderr
    summary = json.loads(summary_path.read_text())
    assert summary["clock"] == "realtime"
    assert summary["wall_s"] >= 0.45          # it waited for its deadlines (sleeping can only add time)
    assert summary["ticks"] + summary["overruns"] >= 200 - 1


def test_compare_runs_every_controller_on_the_same_plant(tmp_path):
    out = tmp_path / "cmp.json"
    result = rtctl("compare", "--duration", "0.5", "--set", "driver.backend=analytic", "--summary-json", str(out))
    assert result.returncode == 0, result.stderr
    runs = json.loads(out.read_text())["runs"]
    assert [Path(r["profile"]).stem for r in runs] == ["dnbs", "pid", "pd_gravity", "computed_torque"]
    assert {r["driver"] for r in runs} == {"analytic"} and {r["ticks"] for r in runs} == {200}
    for name in ("dnbs", "pid", "pd_gravity", "computed_torque"):
        assert name in result.stdout


def test_compare_skips_a_profile_that_does_not_fit_the_robot_and_says_why(tmp_path):
    result = rtctl("compare", "config/three_link.yaml", "--duration", "0.25", "--set", "driver.backend=analytic")
    assert result.returncode == 0, result.stderr
    assert "pd_gravity" in result.stdout and "skipped: controller.kp: 2 values given, the robot has 3 joints" in result.stdout


def test_load_weights_of_the_wrong_controller_is_one_line_and_exit_2(tmp_path):
    weights = tmp_path / "w.npz"
    assert rtctl("run", "--duration", "0.1", "--set", "driver.backend=analytic", "--save-weights",
                 str(weights)).returncode == 0
    assert_one_line_error(rtctl("run", "--duration", "0.1", "--set", f"controller={CONFIG}/controllers/pid.yaml",
                                "--load-weights", str(weights)), "w.npz", "weights of a dnbs controller")


def test_bench_loop_reports_the_loop_beside_cyclictest(tmp_path):
    out = tmp_path / "loop.json"
    result = rtctl("bench", "--loop", "--seconds", "1", "--json", str(out))
    assert result.returncode == 0, result.stderr
    f = json.loads(out.read_text())
    assert set(f) >= {"p50_us", "p99_us", "max_us", "overruns", "ticks", "cyclictest_p50_us",
                      "cyclictest_p99_us", "cyclictest_max_us"}
    assert f["ticks"] + f["overruns"] >= 399 and f["p50_us"] > 0
    if shutil.which("cyclictest"):                     # .ci/run installs Debian's rt-tests
        assert f["cyclictest_p50_us"] > 0 and f["cyclictest_max_us"] >= f["cyclictest_p99_us"]


def test_bench_prints_every_figure_and_writes_them(tmp_path):
    out = tmp_path / "bench.json"
    result = rtctl("bench", "--quick", "--json", str(out))
    assert result.returncode == 0, result.stderr
    f = json.loads(out.read_text())
    assert set(f["plant_step_us"]) == {"pymunk", "analytic"} and set(f["sim_speed_x"]) == {"pymunk", "analytic"}
    for key in ("controller_step_us", "tick_us"):
        assert f[key]["median"] > 0 and f[key]["p99"] >= f[key]["median"]
    assert f["startup_s"]["cold"] > 0 and f["startup_s"]["warm"] > 0


def test_the_numba_dnbs_step_beats_the_numpy_reference(tmp_path):
    """benchmarks/numba_vs_numpy.py (the figure left rtctl bench with the test oracle it needs)."""
    out = tmp_path / "ratio.json"
    done = subprocess.run([sys.executable, str(REPO / "benchmarks" / "numba_vs_numpy.py"), "--calls", "2000",
                           "--json", str(out)], cwd=tmp_path, capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    f = json.loads(out.read_text())
    assert f["numba_vs_numpy_x"] > 1


def test_compare_cases_runs_every_profile_on_every_case_and_marks_what_does_not_apply(tmp_path):
    cases = tmp_path / "cases.yaml"
    cases.write_text("paper: []\nheavier: [robot.payload=1.0]\nseeded: [controller.seed=3]\n"
                     f"setpoint: [trajectory={CONFIG}/trajectories/setpoint.yaml]\n")
    out = tmp_path / "cases.json"
    result = rtctl("compare", "--cases", str(cases), "--duration", "0.25", "--set", "driver.backend=analytic",
                   "--controller", f"{CONFIG}/controllers/pid.yaml", "--controller", f"{CONFIG}/controllers/dnbs.yaml",
                   "--summary-json", str(out))
    assert result.returncode == 0, result.stderr
    runs = json.loads(out.read_text())["cases"]
    assert list(runs) == ["paper", "heavier", "seeded", "setpoint"]
    assert "unknown key 'seed'" in runs["seeded"][0]["error"]          # the PID has no seed
    assert runs["seeded"][1]["ticks"] == 100 and runs["setpoint"][1]["trajectory"] == "setpoint"
    assert runs["heavier"][0]["joints"][1]["rms"] != runs["paper"][0]["joints"][1]["rms"]


def test_an_unusable_status_socket_is_one_line_and_exit_2(tmp_path):
    assert_one_line_error(rtctl("run", "--realtime", "--duration", "0.1", "--set", "driver.backend=analytic",
                                "--set", f"status.socket={tmp_path}/missing/dir/s.sock",
                                "--set", f"telemetry.path={tmp_path}/t.csv"),
                          "status socket")
    assert (tmp_path / "t.csv").read_text().startswith("t,")      # the telemetry file was closed cleanly
