"""End-to-end runs of the ``rtctl`` command line, as a user types it."""
from __future__ import annotations

import csv
import json
import os
import shlex
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from support import RTCTL

REPO = Path(__file__).resolve().parents[1]
CONFIG = REPO / "config"


def rtctl(*args: str, cwd: Path = REPO) -> subprocess.CompletedProcess:
    return subprocess.run([*RTCTL, *args], cwd=cwd, capture_output=True, text=True, timeout=600)


def assert_one_line_error(result: subprocess.CompletedProcess, *fragments: str, code: int = 2) -> None:
    assert result.returncode == code, result.stderr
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


def test_check_warns_of_a_joint_without_limits_and_still_accepts_it():
    result = rtctl("check", "config/default.yaml", "--set", "robot.links.1.q_max=null",
                   "--set", "robot.links.1.dq_max=null")
    assert result.returncode == 0 and "ok" in result.stdout
    assert result.stderr.splitlines() == ["rtctl: warning: robot.links.1: no q_max, dq_max: nothing stops joint 2 "
                                          "at an angle or speed it must not reach, and no position step is "
                                          "implausible"]


def test_check_warns_of_a_daemon_without_a_tracking_error_bound():
    result = rtctl("check", "config/daemon.yaml", "--set", "watchdogs.max_tracking_error=[]")
    assert result.returncode == 0
    assert "rtctl: warning: watchdogs.max_tracking_error: not set" in result.stderr


def test_the_shipped_run_files_need_no_warning():
    for name in ("default.yaml", "daemon.yaml", "pelican.yaml", "three_link.yaml", "can_udp.yaml", "mit_virtual.yaml"):
        result = rtctl("check", f"config/{name}")
        assert result.returncode == 0 and result.stderr == "", f"{name}: {result.stderr}"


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


def test_run_reports_the_ticks_each_joint_spent_at_each_limit_on_a_reference_too_fast(tmp_path):
    summary_path = tmp_path / "summary.json"
    result = rtctl("run", "--duration", "5", "--summary-json", str(summary_path), "--set", "driver.backend=analytic",
                   "--set", "trajectory.joints.1.omega=3.0", "--set", "watchdogs.max_tracking_error=[]")
    assert result.returncode == 0, result.stderr
    shoulder, elbow = (j["ticks_at_limit"] for j in json.loads(summary_path.read_text())["joints"])
    assert shoulder == {"torque_limit": 0, "alpha.output_limit": 0, "u.output_limit": 0}
    assert elbow["alpha.output_limit"] > 100           # the velocity command clipped: the joint falls behind
    (line,) = [x for x in result.stdout.splitlines() if "at a limit" in x]
    assert line.startswith("joint 2 at a limit: ")
    assert f"alpha.output_limit {elbow['alpha.output_limit']} ticks (" in line


def test_check_warns_of_a_trajectory_faster_than_the_controllers_velocity_command_limit(tmp_path):
    fast = tmp_path / "fast.yaml"
    fast.write_text("type: paper\njoints:\n  - {b: 0.785, c: 0.1745, d: -2.0, omega: 5.0}\n"
                    "  - {b: 1.047, c: 2.0, d: -1.8, omega: 3.0}\n")      # the elbow at omega 3 rad/s
    result = rtctl("check", "config/default.yaml", "--set", f"trajectory={fast}")
    assert result.returncode == 0 and "ok" in result.stdout
    assert result.stderr.splitlines() == ["rtctl: warning: trajectory: joint 2 reaches 6 rad/s over 20 s, faster than "
                                          "the dnbs controller's velocity command limit 5 rad/s: the joint "
                                          "cannot follow it"]


def test_check_warns_of_approaches_faster_than_the_controllers_velocity_command_limit():
    result = rtctl("check", "config/default.yaml", "--set", "motion.max_speed=[4.0,1.0]")
    assert result.returncode == 0
    assert result.stderr.splitlines() == ["rtctl: warning: motion.max_speed: joint 1 approaches and moves at up to "
                                          "4 rad/s, faster than the dnbs controller's velocity command limit 3 "
                                          "rad/s: the joint cannot follow them"]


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


# ====================================================================== version, python -m rtctl
def assert_one_line_hardware_error(result: subprocess.CompletedProcess, *fragments: str) -> None:
    """As assert_one_line_error, for exit code 3: the hardware is unavailable at set-up."""
    assert_one_line_error(result, *fragments, code=3)


def python_m_rtctl(*args: str, cwd: Path) -> subprocess.CompletedProcess:
    """``python -m rtctl ARGS`` with this Python, outside the checkout (whose rtctl/ lacks rtctl.drivers)."""
    return subprocess.run([sys.executable, "-m", "rtctl", *args], cwd=cwd, capture_output=True, text=True,
                          timeout=600)


def test_version_prints_the_package_version():
    from rtctl import __version__
    result = rtctl("--version")
    assert result.returncode == 0, result.stderr
    assert result.stdout == f"rtctl {__version__}\n"


def test_python_m_rtctl_prints_the_same_version(tmp_path):
    result = python_m_rtctl("--version", cwd=tmp_path)
    assert result.returncode == 0, result.stderr
    assert result.stdout == rtctl("--version").stdout


def test_python_m_rtctl_runs_a_command(tmp_path):
    result = python_m_rtctl("check", str(CONFIG / "default.yaml"), cwd=tmp_path)
    assert result.returncode == 0, result.stderr
    assert "ok" in result.stdout


# ====================================================================== help texts and their examples
COMMANDS = ("run", "check", "compare", "tune", "status", "ctl", "emulate", "keys", "bench", "plot", "report", "export",
            "record-info")
# What the examples' long runs are cut to here; the rest of each command line is run as printed.
SHORT = {"--duration": "0.2", "--budget": "1", "--jobs": "1", "--seconds": "1"}


def help_text(*command: str) -> str:
    result = rtctl(*command, "--help")
    assert result.returncode == 0, result.stderr
    return result.stdout


def help_examples(*command: str) -> list[list[str]]:
    """The rtctl command lines of the "examples:" block of ``rtctl COMMAND --help``, comments dropped."""
    block = help_text(*command).split("\nexamples:\n", 1)[1]
    examples = []
    for line in block.splitlines():
        if not line.startswith("  "):
            break
        argv = shlex.split(line, comments=True)
        if argv and argv[0] in ("rtctl", "python"):
            examples.append(argv)
    assert examples, f"rtctl {' '.join(command)} --help has no examples"
    return examples


def runs_until_stopped(argv: list[str]) -> bool:
    return "--duration" in argv and argv[argv.index("--duration") + 1] == "inf"


def shortened(argv: list[str]) -> list[str]:
    """The example's command line with its long runs cut short (SHORT), as this Python runs it."""
    out = [SHORT.get(argv[i - 1], arg) if i else arg for i, arg in enumerate(argv)]
    if out[1] in ("run", "compare") and "--duration" not in out:
        out += ["--duration", SHORT["--duration"]]
    if out[0] == "python":
        return [sys.executable, *out[1:]]
    return [*RTCTL, *out[1:]]


def example_dir(tmp_path: Path) -> Path:
    """A working directory like the checkout's (its config/), where the examples' outputs land."""
    (tmp_path / "config").symlink_to(CONFIG, target_is_directory=True)
    return tmp_path


def run_examples(examples: list[list[str]], cwd: Path) -> None:
    for argv in examples:
        done = subprocess.run(shortened(argv), cwd=cwd, capture_output=True, text=True, timeout=600)
        assert done.returncode == 0, f"{' '.join(argv)}: {done.stderr}"


@pytest.mark.parametrize("command", ("",) + COMMANDS)
def test_help_text_has_no_markup(command):
    text = help_text(*filter(None, [command]))
    assert "`" not in text and "::" not in text, text


@pytest.mark.parametrize("command", ("",) + COMMANDS)
def test_help_text_has_examples(command):
    assert help_examples(*filter(None, [command]))


def test_top_level_help_lists_every_exit_code():
    block = help_text().split("\nexit codes:\n", 1)[1]
    codes = {line.split()[0]: line for line in block.splitlines() if line.strip()}
    assert set(codes) == {"0", "1", "2", "3", "130"}
    assert "stopped on request" in codes["0"] and "fault" in codes["1"] and "config" in codes["2"]
    assert "hardware unavailable" in codes["3"] and "does not answer" in codes["3"]
    assert "interrupted before the run started" in codes["130"]


def test_run_help_says_duration_inf_runs_until_sigterm_or_sigint():
    text = " ".join(help_text("run").split())
    assert "--duration inf" in text and "until SIGTERM or SIGINT" in text


@pytest.mark.parametrize("command", ("", "check", "compare", "tune", "keys", "bench"))
def test_help_examples_work(command, tmp_path):
    run_examples(help_examples(*filter(None, [command])), example_dir(tmp_path))


def test_run_help_examples_work(tmp_path):
    examples = help_examples("run")
    assert [runs_until_stopped(a) for a in examples].count(True) == 1      # the next test runs that one
    run_examples([a for a in examples if not runs_until_stopped(a)], example_dir(tmp_path))
    assert (tmp_path / "run.csv").is_file() and (tmp_path / "dnbs.npz").is_file()


def with_socket(argv: list[str], socket_path: Path) -> list[str]:
    """The example with its status socket (``--socket PATH`` or ``--set status.socket=PATH``) moved to ours."""
    out = list(argv)
    for i, arg in enumerate(out):
        if arg.startswith("status.socket="):
            out[i] = f"status.socket={socket_path}"
        elif i and out[i - 1] == "--socket":
            out[i] = str(socket_path)
    return out


def wait_until_ticking(socket_path: Path, proc: subprocess.Popen, timeout: float = 120.0) -> None:
    from rtctl.model.errors import RtctlError
    from rtctl.runtime.status import query
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        assert proc.poll() is None, proc.communicate()[1]
        try:
            if query(str(socket_path))["ticks"] > 0:
                return
        except RtctlError:
            pass                                           # not listening yet
        time.sleep(0.2)
    raise AssertionError(f"no status on {socket_path} within {timeout} s")


def test_run_until_stopped_example_answers_the_status_examples_and_stops_on_sigterm(tmp_path):
    [forever] = [a for a in help_examples("run") if runs_until_stopped(a)]
    socket_path = tmp_path / "s.sock"
    # as printed, with the overrun watchdogs relaxed: a shared test machine keeps no 400 Hz deadlines
    argv = [*RTCTL, *with_socket(forever, socket_path)[1:], "--set", "watchdogs.max_consecutive_overruns=100000",
            "--set", "watchdogs.overrun_threshold=100000"]
    proc = subprocess.Popen(argv, cwd=example_dir(tmp_path), stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True)
    try:
        wait_until_ticking(socket_path, proc)
        for example in help_examples("status"):
            status = subprocess.run(shortened(with_socket(example, socket_path)), capture_output=True, text=True,
                                    timeout=60)
            assert status.returncode == 0, f"{' '.join(example)}: {status.stderr}"
            assert "run" in status.stdout
    finally:
        proc.send_signal(signal.SIGTERM)
        _, err = proc.communicate(timeout=60)
    assert proc.returncode == 0, err
    assert "stopped on request" in err


def test_emulate_examples_run_the_drives_and_the_daemon_through_the_bus(tmp_path):
    from rtctl.runtime.config import load_run

    from support import check_local_channel
    examples = help_examples("emulate")
    drives = next(a for a in examples if a[-1] == "&")        # the first: the plain drives (then --control's)
    [daemon] = [a for a in examples if a[1] == "run"]
    check_local_channel(load_run(REPO / drives[2]).driver.params.bus["channel"])
    on_our_port = ["--set", f"driver.bus.port={50000 + os.getpid() % 10000}"]   # no other test's frames
    cwd = example_dir(tmp_path)
    proc = subprocess.Popen([*RTCTL, *drives[1:-1], *on_our_port], cwd=cwd, stderr=subprocess.PIPE, text=True)
    try:
        line = proc.stderr.readline()
        assert "emulating" in line, line + proc.stderr.read()
        run = subprocess.run(shortened([*daemon, *on_our_port]), cwd=cwd, capture_output=True, text=True,
                             timeout=300)
    finally:
        proc.send_signal(signal.SIGTERM)                  # kill %1
        _, err = proc.communicate(timeout=60)
    assert run.returncode == 0, run.stderr
    assert proc.returncode == 0, err


# ====================================================================== exit code 3: hardware unavailable
def test_a_can_bus_that_cannot_be_opened_is_one_line_and_exit_3():
    assert_one_line_hardware_error(rtctl("run", "config/can_virtual.yaml", "--duration", "0.1",
                                         "--set", "driver.bus.interface=socketcan",
                                         "--set", "driver.bus.channel=rtctl_absent0"),
                                   "cannot open the CAN bus", "rtctl_absent0")


def test_cia402_drives_that_do_not_answer_are_one_line_and_exit_3():
    # nobody else is on this process's virtual bus
    assert_one_line_hardware_error(rtctl("run", "config/can_virtual.yaml", "--duration", "0.1",
                                         "--set", "driver.boot_timeout=0.2"),
                                   "node 1 does not answer")


def test_mit_motors_that_do_not_answer_are_one_line_and_exit_3():
    assert_one_line_hardware_error(rtctl("run", "config/mit_virtual.yaml", "--duration", "0.1",
                                         "--set", "driver.open_timeout=0.2"),
                                   "do not answer enter motor mode")


def test_an_interface_python_can_does_not_know_is_one_line_and_exit_2():
    assert_one_line_error(rtctl("run", "config/can_virtual.yaml", "--duration", "0.1",
                                "--set", "driver.bus.interface=no_such_interface"),
                          "cannot open the CAN bus", "no_such_interface")


def without_library(library: str, *args: str, cwd: Path) -> subprocess.CompletedProcess:
    """rtctl ARGS in a Python where ``library`` cannot be imported (sys.modules[name] = None is
    Python's own import block: the import fails as for a library that is not installed)."""
    code = f"import sys; sys.modules[{library!r}] = None; from rtctl.cli import main; sys.exit(main(sys.argv[1:]))"
    return subprocess.run([sys.executable, "-c", code, *args], cwd=cwd, capture_output=True, text=True,
                          timeout=600)


def test_a_backend_whose_library_is_missing_is_one_line_and_exit_2(tmp_path):
    assert_one_line_error(without_library("canopen", "run", str(CONFIG / "can_virtual.yaml"), cwd=tmp_path),
                          "driver.backend", "'can_servo' is unavailable", "canopen")


def test_a_bus_whose_library_is_missing_is_one_line_and_exit_2(tmp_path):
    """python-can's udp_multicast needs msgpack (the udp extra)."""
    assert_one_line_error(without_library("msgpack", "run", str(CONFIG / "can_udp.yaml"), cwd=tmp_path),
                          "cannot open the CAN bus", "msgpack")


# ====================================================================== rtctl keys
def key_line(output: str, key: str) -> str:
    [line] = [line for line in output.splitlines() if line.split()[:1] == [key]]
    return " ".join(line.split())


def test_keys_prints_type_unit_range_default_and_description_of_every_run_file_key():
    result = rtctl("keys")
    assert result.returncode == 0, result.stderr
    assert key_line(result.stdout, "loop.period") == "loop.period float s >= 0.0001, <= 1 default 0.0025 control period T"
    assert key_line(result.stdout, "robot.links[i].mass") == "robot.links[i].mass float kg > 0, <= 1e+06 required link mass"
    for key in ("driver.backend", "driver.nodes", "driver.motors", "controller.kp", "trajectory.file",
                "watchdogs.stale_ticks", "status.socket", "name", "emulator.faults"):
        assert any(line.split()[:1] == [key] for line in result.stdout.splitlines()), key


def test_keys_of_a_section_lists_only_that_section():
    result = rtctl("keys", "loop")
    assert result.returncode == 0, result.stderr
    assert [line.split()[0] for line in result.stdout.splitlines()[1:]] == ["loop.period", "loop.duration",
                                                                            "loop.clock"]


def test_keys_of_driver_lists_every_backend_under_its_name():
    from rtctl.drivers import BACKENDS
    out = rtctl("keys", "driver").stdout
    for backend in BACKENDS:
        assert f"driver (backend: {backend})" in out


def test_keys_of_one_backend_lists_only_its_options():
    out = rtctl("keys", "driver.can_servo").stdout
    assert "driver.nodes" in out and "driver.boot_timeout" in out and "default 5.0" in out
    assert "driver.motors" not in out and "driver.substeps" not in out


def test_keys_of_emulator_lists_the_emulator_section_of_both_can_backends():
    out = rtctl("keys", "emulator").stdout
    assert "emulator (driver.backend: can_servo)" in out and "emulator (driver.backend: mit_servo)" in out
    assert "emulator.faults[i].kind" in out and "one of drop_tpdo" in out and "one of stop_replying" in out
    assert "loop.period" not in out


def test_keys_json_gives_each_key_with_its_unit_bounds_and_default():
    result = rtctl("keys", "loop", "--json")
    assert result.returncode == 0, result.stderr
    keys = {k["key"]: k for k in json.loads(result.stdout)}
    assert list(keys) == ["loop.period", "loop.duration", "loop.clock"]
    assert keys["loop.period"]["unit"] == "s" and keys["loop.period"]["bounds"] == {"ge": 0.0001, "le": 1.0}
    assert keys["loop.duration"]["default"] == "20.0" and keys["loop.duration"]["required"] is False


def test_keys_of_an_unknown_section_is_one_line_and_exit_2():
    assert_one_line_error(rtctl("keys", "no_such_section"), "'no_such_section'", "loop", "driver.can_servo",
                          "emulator")


def test_check_validates_the_emulator_section_of_a_can_run_file():
    result = rtctl("check", str(CONFIG / "can_udp.yaml"), "--set", "emulator.faults=[{kind: melt}]")
    assert_one_line_error(result, "emulator.faults[0].kind", "melt")


def test_check_refuses_a_scheduled_fault_on_a_joint_the_robot_does_not_have():
    result = rtctl("check", str(CONFIG / "can_udp.yaml"), "--set", "emulator.faults=[{kind: emcy, joint: 3}]")
    assert_one_line_error(result, "emulator.faults[0].joint: 3, the robot has 2 joints")
