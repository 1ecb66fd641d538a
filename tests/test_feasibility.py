"""The references' peak speeds that rtctl check holds against a controller's velocity command limit
(rtctl/runtime/feasibility.py), computed without the trajectories' kernels, against those kernels."""
from __future__ import annotations

import math

import numpy as np
import pytest

from rtctl.control.pid import PID
from rtctl.model.trajectory import REF_DQ, REF_WIDTH, PaperJoint, PaperTrajectory, SetpointTrajectory
from rtctl.runtime.config import load_run
from rtctl.runtime.feasibility import peak_speeds, velocity_warnings

from support import CONFIG

T = 0.0025


def sampled_peak(traj_cfg, n, seconds):
    """max |dq_d| over every tick of ``seconds``, as the loop's trajectory (its kernels) gives it."""
    traj, ref = traj_cfg.build(n, T), np.zeros((n, REF_WIDTH))
    peak = np.zeros(n)
    for k in range(int(round(seconds / T)) + 1):
        traj.evaluate(k, ref)
        peak = np.maximum(peak, np.abs(ref[:, REF_DQ]))
    return peak


def test_the_papers_peak_speeds_are_the_loops_own_reference_on_its_ticks():
    paper = PaperTrajectory()
    peaks, exact = peak_speeds(paper, 2, T, 20.0)
    assert exact
    np.testing.assert_allclose(peaks, sampled_peak(paper, 2, 20.0), rtol=1e-12)
    np.testing.assert_allclose(peaks, [1.014, 4.508], atol=1e-3)     # the elbow: 4.5 of alpha's 5 rad/s


def test_a_run_until_stopped_takes_the_start_up_and_one_period_of_the_sine():
    joint = PaperJoint(b=0.2, c=0.5, d=-0.5, omega=0.7)
    paper = PaperTrajectory(joints=(joint,))
    forever, _ = peak_speeds(paper, 1, T, math.inf)
    np.testing.assert_allclose(forever, sampled_peak(paper, 1, 60.0), rtol=1e-9)


def test_a_short_run_takes_its_own_ticks_only():
    paper = PaperTrajectory()
    short, _ = peak_speeds(paper, 2, T, 0.5)
    np.testing.assert_allclose(short, sampled_peak(paper, 2, 0.5), rtol=1e-12)
    assert short[1] < peak_speeds(paper, 2, T, 20.0)[0][1]


def test_a_set_point_asks_no_speed():
    peaks, exact = peak_speeds(SetpointTrajectory(q=(0.5, -0.5)), 2, T, 20.0)
    assert exact and peaks.tolist() == [0.0, 0.0]


def test_a_tables_figure_is_its_fastest_chord_a_lower_bound_of_its_spline():
    traj = load_run(CONFIG / "default.yaml", [f"trajectory={CONFIG / 'trajectories' / 'table_example.yaml'}"])
    table = traj.trajectory.params
    peaks, exact = peak_speeds(table, 2, T, 20.0)
    assert not exact
    np.testing.assert_allclose(peaks, [0.4 / 1.0, 0.6 / 1.0])            # (0, 0) to (1, 0.4); (4, 0.6) to (5, 0)
    assert np.all(peaks <= sampled_peak(table, 2, 20.0))


@pytest.mark.parametrize("name", ["default.yaml", "pelican.yaml", "three_link.yaml", "daemon.yaml"])
def test_the_shipped_runs_ask_no_joint_more_than_its_velocity_command(name):
    from rtctl.runtime import runner
    cfg = load_run(CONFIG / name)
    assert velocity_warnings(cfg, runner.build(cfg).controller) == ()


def test_a_controller_without_a_velocity_command_is_not_checked():
    cfg = load_run(CONFIG / "default.yaml", [f"controller={CONFIG / 'controllers' / 'pid.yaml'}",
                                             "trajectory.joints.1.omega=30"])
    controller = PID(cfg.robot, cfg.controller.params, T)
    assert controller.velocity_limits() is None and velocity_warnings(cfg, controller) == ()
