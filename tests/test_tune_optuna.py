"""rtctl tune --engine optuna: a study in storage that workers, commands and machines share, resumed
after an interruption, with the built-in search's score and pruning; on SQLite and on PostgreSQL."""
from __future__ import annotations

import io
import os
import pwd
import shutil
import signal
import subprocess
import sys
import tempfile
from pathlib import Path

import pytest

from rtctl.model.errors import ConfigError
from rtctl.runtime import runner
from rtctl.runtime.config import load_run
from rtctl.tools.tune import write_profile
from rtctl.tools.tune_optuna import default_storage, shown_storage, tune

from support import RTCTL, TUNE_SPACE, wait_for

REPO = Path(__file__).resolve().parents[1]
DEFAULT = REPO / "config" / "default.yaml"

SPACE = TUNE_SPACE.replace("budget: 5", "budget: 6")
# Most of this range saturates joint 1; the first scenario faults on it (the watchdog's action)
FAULTING = SPACE.replace("paper: []", "strict: [watchdogs.saturation_action=fault]").replace(
    "low: 1.0e+4, high: 1.0e+5", "low: 1.0e+4, high: 1.0e+8").replace("budget: 6", "budget: 10")


@pytest.fixture
def optuna():
    module = pytest.importorskip("optuna")
    module.logging.set_verbosity(module.logging.ERROR)
    return module


@pytest.fixture
def space(tmp_path):
    path = tmp_path / "space.yaml"
    path.write_text(SPACE)
    return path


def trials(optuna, url: str, study: str, *states: str) -> list:
    wanted = tuple(getattr(optuna.trial.TrialState, s) for s in states) if states else None
    return optuna.load_study(study_name=study, storage=url).get_trials(states=wanted)


def quiet_tune(*args, **kwargs) -> dict:
    return tune(*args, progress=io.StringIO(), **kwargs)


def test_the_optuna_engine_writes_a_profile_that_loads_runs_and_says_how_it_was_made(optuna, space, tmp_path):
    out = tmp_path / "pid_tuned.yaml"
    result = quiet_tune(DEFAULT, space, [], out, workers=1, command="rtctl tune --engine optuna")
    write_profile(result, out, "rtctl tune --engine optuna")
    cfg = load_run(DEFAULT, [f"controller={out}", "driver.backend=analytic"])
    assert cfg.controller.params.kp[0] == result["best"]["values"]["kp.0"]
    assert cfg.controller.params.kd[1] == result["best"]["values"]["kd.1"]
    assert runner.execute(runner.build(runner.with_overrides(cfg, 0.2)))["fault"] is None
    header = out.read_text().split("\ntype: pid")[0]
    assert header.startswith("# Tuned by: rtctl tune --engine optuna\n")
    assert "by Optuna: sampler tpe, pruner median" in header and "6 trials" in header
    assert f"score {result['best']['score']:.3f}" in header
    assert f"Study {result['study']} in sqlite:///{tmp_path}/pid_tuned.study.db" in header
    assert "# Decentralized PID, model-free" in header      # the base profile's own comments follow


def test_the_first_trial_is_the_base_profile(optuna, space, tmp_path):
    result = quiet_tune(DEFAULT, space, [], tmp_path / "out.yaml", workers=1, budget=2)
    assert result["tried"][0]["values"] == {"kp.0": 40000.0, "kd.1": 10.0}


def test_the_same_command_again_resumes_the_study_up_to_its_budget(optuna, space, tmp_path):
    out = tmp_path / "out.yaml"
    first = quiet_tune(DEFAULT, space, [], out, workers=1, budget=3)
    second = quiet_tune(DEFAULT, space, [], out, workers=1, budget=6)
    assert second["study"] == first["study"]
    assert len(trials(optuna, default_storage(out), second["study"])) == 6     # not 9
    assert [t["number"] for t in second["tried"]] == list(range(6))


def test_an_interrupted_study_leaves_no_trial_running_and_resumes(optuna, space, tmp_path):
    space.write_text(SPACE.replace("budget: 6", "budget: 500"))    # far more than runs before the signal
    out = tmp_path / "out.yaml"
    command = [*RTCTL, "tune", "--engine", "optuna", "--space", str(space), "--out", str(out), "--workers", "2"]
    url, progress = default_storage(out), tmp_path / "progress.txt"
    with progress.open("w") as stderr:
        proc = subprocess.Popen(command, cwd=tmp_path, start_new_session=True, stdout=subprocess.DEVNULL,
                                stderr=stderr)
    try:
        started = wait_for(lambda: proc.poll() is not None or " trial " in progress.read_text(), 120, 0.2)
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGINT)  # Ctrl-C: the whole process group, workers included
        proc.wait(timeout=120)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
    err = progress.read_text()
    assert started, err
    assert proc.returncode == 130, err
    assert "the same command resumes it" in err
    study = optuna.get_all_study_names(url)[0]
    assert trials(optuna, url, study, "RUNNING", "WAITING") == []
    done = len(trials(optuna, url, study, "COMPLETE", "PRUNED"))
    assert done < 500
    resumed = subprocess.run([*command, "--budget", str(done + 2)], cwd=tmp_path, capture_output=True, text=True,
                             timeout=300)
    assert resumed.returncode == 0, resumed.stderr
    assert len(trials(optuna, url, study, "COMPLETE", "PRUNED")) == done + 2
    assert out.read_text().startswith("# Tuned by: rtctl tune --engine optuna")


def test_two_workers_on_one_sqlite_study_both_add_trials_and_stop_at_the_budget(optuna, space, tmp_path):
    out = tmp_path / "out.yaml"
    result = quiet_tune(DEFAULT, space, [], out, workers=2, budget=6)
    counted = trials(optuna, default_storage(out), result["study"], "COMPLETE", "PRUNED", "RUNNING")
    assert len(counted) == 6
    assert {t.user_attrs["worker"] for t in counted} == {0, 1}
    assert len({t.user_attrs["pid"] for t in counted}) == 2 and os.getpid() not in {t.user_attrs["pid"]
                                                                                    for t in counted}


def test_two_commands_started_together_share_one_budget(optuna, space, tmp_path):
    """As two machines would: separate commands, no coordination but the study's storage."""
    url = f"sqlite:///{tmp_path}/shared.db"
    command = [*RTCTL, "tune", "--engine", "optuna", "--space", str(space), "--storage", url, "--workers", "1",
               "--budget", "8"]
    procs = [subprocess.Popen([*command, "--out", str(tmp_path / f"out{i}.yaml")], cwd=tmp_path,
                              stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True) for i in range(2)]
    for p in procs:
        _, err = p.communicate(timeout=300)
        assert p.returncode == 0, err
    study = optuna.get_all_study_names(url)
    assert len(study) == 1
    assert len(trials(optuna, url, study[0], "COMPLETE", "PRUNED")) == 8
    assert trials(optuna, url, study[0], "RUNNING", "WAITING") == []


def test_candidates_whose_first_scenario_faults_are_pruned(optuna, tmp_path):
    space = tmp_path / "space.yaml"
    space.write_text(FAULTING)
    result = quiet_tune(DEFAULT, space, [], tmp_path / "out.yaml", workers=1)
    pruned = [t for t in result["tried"] if t["state"] == "pruned"]
    assert pruned
    assert all(list(t["scenarios"]) == ["strict"] for t in pruned)     # the second scenario never ran
    assert result["best"]["state"] == "complete" and not any(s["faults"] for s in result["best"]["scenarios"].values())


def test_cmaes_searches_the_same_space(optuna, space, tmp_path):
    pytest.importorskip("cmaes")
    result = quiet_tune(DEFAULT, space, [], tmp_path / "out.yaml", workers=1, budget=5, sampler="cmaes")
    assert result["sampler"] == "cmaes" and len(result["tried"]) == 5
    assert all(1e4 <= t["values"]["kp.0"] <= 1e5 and 1.0 <= t["values"]["kd.1"] <= 20.0 for t in result["tried"])


def test_a_study_made_for_another_search_is_refused(optuna, space, tmp_path):
    quiet_tune(DEFAULT, space, [], tmp_path / "out.yaml", workers=1, budget=1, study="mine")
    other = tmp_path / "other.yaml"
    other.write_text(SPACE.replace("payload: [robot.payload=1.0]", "payload: [robot.payload=2.0]"))
    with pytest.raises(ConfigError, match="--study mine: the study in .* was made for another search"):
        quiet_tune(DEFAULT, other, [], tmp_path / "out.yaml", workers=1, budget=2, study="mine")


def test_a_storage_that_cannot_be_opened_is_one_line(optuna, space, tmp_path):
    with pytest.raises(ConfigError, match=r"--storage sqlite:////nonexistent/dir/x\.db: cannot open"):
        quiet_tune(DEFAULT, space, [], tmp_path / "out.yaml", storage="sqlite:////nonexistent/dir/x.db")


def test_the_storage_is_shown_without_its_password():
    shown = shown_storage("postgresql://tuner:s3cret@db.example:5432/studies")
    assert "s3cret" not in shown and shown.startswith("postgresql://tuner:") and shown.endswith("/studies")


def test_without_optuna_the_engine_says_how_to_install_it_and_exits_2(space, tmp_path):
    hidden = ("import sys; sys.modules['optuna'] = None; from rtctl.cli import main; "    # as if not installed
              f"sys.exit(main(['tune', '--engine', 'optuna', '--space', {str(space)!r}, '--out', 'x.yaml']))")
    result = subprocess.run([sys.executable, "-c", hidden], cwd=tmp_path, capture_output=True, text=True)
    assert result.returncode == 2
    assert result.stderr == "rtctl: error: optuna is not installed: pip install 'rtctl[tune]'\n"


def test_the_builtin_engine_refuses_the_optuna_options(space, tmp_path):
    result = subprocess.run([*RTCTL, "tune", "--space", str(space), "--out", "x.yaml", "--storage", "sqlite:///x.db"],
                            cwd=tmp_path, capture_output=True, text=True)
    assert result.returncode == 2
    assert result.stderr == "rtctl: error: --sampler, --storage and --study are for --engine optuna\n"


def test_a_run_and_the_builtin_search_do_not_import_optuna(tmp_path):
    probe = ("import sys; from rtctl.cli import main; import rtctl.tools.tune; "
             "main(['run', '--duration', '0.1', '--set', 'driver.backend=analytic']); "
             "print('optuna' in sys.modules, 'sqlalchemy' in sys.modules)")
    result = subprocess.run([sys.executable, "-c", probe], cwd=tmp_path, capture_output=True, text=True)
    assert result.returncode == 0, result.stderr
    assert result.stdout.splitlines()[-1] == "False False"


# ---------------------------------------------------------------- PostgreSQL, a server of the test's own
def _postgres_bin() -> Path | None:
    found = shutil.which("initdb")
    if found:
        return Path(found).resolve().parent
    candidates = sorted(Path("/usr/lib/postgresql").glob("*/bin/initdb"))
    return candidates[-1].parent if candidates else None


def _as_server_user() -> tuple[list[str], int, int]:
    """The command prefix that runs the server unprivileged (PostgreSQL refuses root), its uid and gid."""
    if os.geteuid() != 0:
        return [], os.getuid(), os.getgid()
    runuser = shutil.which("runuser")
    if runuser is None:
        pytest.skip("running as root and there is no runuser to start PostgreSQL as another user")
    for name in ("postgres", "nobody"):
        try:
            user = pwd.getpwnam(name)
        except KeyError:
            continue
        return [runuser, "-u", name, "--"], user.pw_uid, user.pw_gid
    pytest.skip("running as root and there is no unprivileged user (postgres, nobody) to run PostgreSQL as")


@pytest.fixture(scope="module")
def postgres_url():
    """A PostgreSQL server started for these tests (initdb in a folder of its own, listening on a unix
    socket there only), a database ``study`` in it; stopped and removed at the end."""
    bin_dir = _postgres_bin()
    if bin_dir is None or not (bin_dir / "pg_ctl").exists():
        pytest.skip("PostgreSQL is not installed (no initdb, pg_ctl)")
    psycopg = pytest.importorskip("psycopg", reason="no PostgreSQL driver for SQLAlchemy: pip install "
                                                    "'psycopg[binary]' ('rtctl[tune]' has it)")
    pytest.importorskip("optuna")
    prefix, uid, gid = _as_server_user()
    folder = Path(tempfile.mkdtemp(prefix="rtctl-pg-"))    # not pytest's tmp_path: the server's user must enter it
    os.chown(folder, uid, gid)
    data, log = folder / "data", folder / "server.log"

    def server(*args: str) -> subprocess.CompletedProcess:
        return subprocess.run([*prefix, str(bin_dir / args[0]), *args[1:]], cwd=folder, capture_output=True,
                              text=True, timeout=120)
    try:
        made = server("initdb", "-D", str(data), "-U", "rtctl", "--auth=trust", "-E", "UTF8")
        assert made.returncode == 0, made.stderr
        started = server("pg_ctl", "-D", str(data), "-l", str(log), "-w", "-t", "60",
                         "-o", f"-c listen_addresses= -k {folder} -p 5432", "start")
        assert started.returncode == 0, started.stderr + (log.read_text() if log.exists() else "")
        try:
            with psycopg.connect(host=str(folder), port=5432, user="rtctl", dbname="postgres",
                                 autocommit=True) as connection:
                connection.execute("CREATE DATABASE study")
            yield f"postgresql://rtctl:not-shown@/study?host={folder}&port=5432"
        finally:
            server("pg_ctl", "-D", str(data), "-m", "fast", "-w", "stop")
    finally:
        shutil.rmtree(folder, ignore_errors=True)


def test_two_workers_on_one_postgresql_study_share_its_budget(optuna, space, tmp_path, postgres_url):
    out = tmp_path / "pid_tuned.yaml"
    result = quiet_tune(DEFAULT, space, [], out, workers=2, budget=6, storage=postgres_url)
    counted = trials(optuna, postgres_url, result["study"], "COMPLETE", "PRUNED", "RUNNING")
    assert len(counted) == 6
    assert len({t.user_attrs["pid"] for t in counted}) == 2
    write_profile(result, out, "rtctl tune --engine optuna --storage postgresql://...")
    header = out.read_text().split("\ntype: pid")[0]
    assert "in postgresql://rtctl:***@/study" in header and "not-shown" not in header
