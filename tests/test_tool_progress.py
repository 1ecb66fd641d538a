"""rtctl compare and rtctl tune count their runs on a terminal, with the time left; nothing extra elsewhere."""
from __future__ import annotations

import io
import subprocess
from pathlib import Path

from rtctl.runtime.progress import WIDTH, Counter, count_line, time_left

from support import CONFIG, RTCTL, run_on_a_terminal

CLEAR = "\r\x1b[2K"


class Terminal(io.StringIO):
    def isatty(self) -> bool:
        return True


class Clock:
    """A wall clock the test sets."""

    def __init__(self):
        self.now = 100.0

    def __call__(self) -> float:
        return self.now


def test_a_count_line_shows_the_bar_the_count_and_the_mean_time_per_item_times_those_left():
    # 12 runs in 60 s: 5 s each, 18 left: 90 s
    assert count_line(12, 30, "runs", 60.0) == f"[{'#' * 12}{'.' * 18}]  40%  12 / 30 runs  1 min 30 s left"
    assert count_line(1, 4, "candidates", 2.4).endswith("1 / 4 candidates  7 s left")


def test_before_the_first_item_the_time_left_is_not_guessed_and_at_the_end_it_is_nothing():
    assert count_line(0, 30, "runs", 3.0) == f"[{'.' * WIDTH}]   0%  0 / 30 runs  ..."
    assert count_line(30, 30, "runs", 90.0) == f"[{'#' * WIDTH}] 100%  30 / 30 runs  0 s left"


def test_the_time_left_reads_in_seconds_minutes_and_hours():
    assert [time_left(x) for x in (0.2, 5.4, 59.6, 65, 3599, 3725, -1)] == [
        "0 s", "5 s", "1 min 0 s", "1 min 5 s", "59 min 59 s", "1 h 2 min", "0 s"]


def test_a_counter_on_a_terminal_redraws_after_each_item_and_clears_at_the_end():
    out, clock = Terminal(), Clock()
    with Counter(2, "runs", out, clock) as counter:
        assert out.getvalue() == CLEAR + count_line(0, 2, "runs", 0.0)
        clock.now += 3.0
        counter.step()
        assert out.getvalue().endswith(CLEAR + count_line(1, 2, "runs", 3.0))
        assert out.getvalue().endswith("1 / 2 runs  3 s left")
        clock.now += 3.0
        counter.step()
    assert out.getvalue().endswith("2 / 2 runs  0 s left" + CLEAR)


def test_a_counter_writes_a_line_above_the_bar_and_redraws_the_bar_below_it():
    out = Terminal()
    with Counter(3, "candidates", out, Clock()) as counter:
        counter.step()
        before = len(out.getvalue())
        counter.write("[  1/3] a line\n")
        assert out.getvalue()[before:] == CLEAR + "[  1/3] a line\n" + CLEAR + count_line(1, 3, "candidates", 0.0)


def test_a_counter_off_a_terminal_draws_nothing_and_writes_the_lines_as_they_are():
    out = io.StringIO()
    with Counter(3, "runs", out) as counter:
        counter.step()
        counter.write("a line\n")
        counter.step()
    assert out.getvalue() == "a line\n"


def test_a_terminal_that_goes_away_stops_the_drawing_not_the_work():
    class Gone(Terminal):
        def write(self, text):
            raise OSError("EIO")

    with Counter(2, "runs", Gone()) as counter:
        counter.step()
        counter.step()
    assert not counter.enabled and counter.done == 2


def test_tune_on_a_terminal_counts_the_candidates_under_their_lines(tmp_path):
    from rtctl.tools.tune import search
    space = tmp_path / "space.yaml"
    space.write_text(f"controller: {CONFIG}/controllers/pid.yaml\nduration: 0.25\nbudget: 3\n"
                     "scenarios:\n  paper: []\nparameters:\n  kd.1: {low: 1.0, high: 20.0}\n")
    out = Terminal()
    search(CONFIG / "default.yaml", space, [], seed=0, jobs=2, progress=out)
    text = out.getvalue()
    assert "0 / 3 candidates  ..." in text and "3 / 3 candidates  0 s left" in text
    assert text.endswith(CLEAR)
    lines = [x.rpartition(CLEAR)[2] for x in text.split("\n")[:-1]]     # each score line, the bar erased
    assert [x[:7] for x in lines] == ["[  1/3]", "[  2/3]", "[  3/3]"]


def _compare(*more: str) -> list[str]:
    return ["compare", "--duration", "0.5", "--set", "driver.backend=analytic",
            "--controller", f"{CONFIG}/controllers/pid.yaml", "--controller", f"{CONFIG}/controllers/pd_gravity.yaml",
            *more]


def test_rtctl_compare_on_a_terminal_counts_the_runs_and_clears_the_line_before_the_table():
    code, seen = run_on_a_terminal([*RTCTL, *_compare()], stdout_too=True)
    assert code == 0, seen
    text = seen.decode()
    assert "0 / 2 runs  ..." in text and "1 / 2 runs  " in text and "2 / 2 runs  0 s left" in text
    bar, _, table = text.rpartition(CLEAR)
    assert "runs" in bar and "runs" not in table      # the line is gone before the table prints
    assert "pid" in table and "pd_gravity" in table and "RMS j1" in table


def test_rtctl_compare_into_a_pipe_prints_no_progress(tmp_path):
    done = subprocess.run([*RTCTL, *_compare()], capture_output=True, text=True, timeout=300)
    assert done.returncode == 0 and done.stderr == ""
    assert "pd_gravity" in done.stdout and "runs" not in done.stdout
    cases = tmp_path / "cases.yaml"
    cases.write_text("paper: []\nheavier: [robot.payload=1.0]\n")
    done = subprocess.run([*RTCTL, *_compare("--cases", str(cases))], capture_output=True, text=True, timeout=300)
    assert done.returncode == 0 and done.stderr == "" and "heavier" in done.stdout


def test_compare_cases_counts_every_case_s_runs_on_one_line(tmp_path):
    from rtctl.tools.compare import compare_cases
    out = Terminal()
    profiles = [CONFIG / "controllers" / "pid.yaml", CONFIG / "controllers" / "pd_gravity.yaml"]
    results = compare_cases(CONFIG / "default.yaml", ["driver.backend=analytic"],
                            {"paper": [], "heavier": ["robot.payload=1.0"]}, profiles, 0.25, progress=out)
    assert list(results) == ["paper", "heavier"] and all(len(r) == 2 for r in results.values())
    text = out.getvalue()
    assert [f"{i} / 4 runs" in text for i in range(5)] == [True] * 5 and "/ 2 runs" not in text
    assert text.endswith(CLEAR) and Path(results["heavier"][1]["profile"]).stem == "pd_gravity"
