"""rtctl run draws a progress bar on a terminal, and nothing extra anywhere else."""
from __future__ import annotations

import io
import subprocess

from rtctl.runtime.progress import WIDTH, line, wanted

from support import RTCTL, run_on_a_terminal


class Terminal(io.StringIO):
    def isatty(self) -> bool:
        return True


def test_a_line_shows_the_bar_the_simulated_time_and_the_wall_time_left():
    assert line(400, 800, 0.0025, 2.0) == f"[{'#' * 15}{'.' * 15}]  50%  1.0 / 2.0 s  2 s left"


def test_before_the_first_tick_the_time_left_is_not_guessed():
    assert line(0, 800, 0.0025, 0.5).endswith("0.0 / 2.0 s  ...")
    assert line(800, 800, 0.0025, 4.0).startswith(f"[{'#' * WIDTH}] 100%")


def test_only_a_finite_simulated_run_on_a_terminal_gets_a_bar():
    assert wanted(Terminal(), 800, realtime=False)
    assert not wanted(io.StringIO(), 800, realtime=False)      # a pipe, a file, the journal
    assert not wanted(Terminal(), None, realtime=False)          # until stopped: no end to measure
    assert not wanted(Terminal(), 800, realtime=True)            # the daemon: rtctl status instead


def test_rtctl_run_on_a_terminal_draws_the_bar_on_stderr_and_clears_it():
    # the pymunk arm at some 30x real time: 60 s of run are 2 s of wall time, several redraws
    code, seen = run_on_a_terminal([*RTCTL, "run", "--duration", "60"])
    assert code == 0
    assert b"%  " in seen and b" / 60.0 s" in seen
    assert seen.rstrip().endswith(b"\x1b[2K")    # cleared before the report's lines


def test_rtctl_run_into_a_pipe_prints_no_bar():
    done = subprocess.run([*RTCTL, "run", "--duration", "2", "--set", "driver.backend=analytic"],
                          capture_output=True, text=True, timeout=300)
    assert done.returncode == 0 and done.stderr == ""
